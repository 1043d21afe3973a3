"""DriverClawCell: the next grasp's image taken on the way out of the drawer (ours' scan_ahead), and
where ours takes its images."""
from types import SimpleNamespace

from claw_cell_node.cell import OUR_MOTION, PAPER_MOTION, TRAVEL_Z, DriverClawCell
from claw_cell_node.packets import vision_error
from claw_cell_node.retrieval import Scan
from vision_node import kinematics as kin


class FakeDriver:
    def __init__(self, log):
        self.log = log

    def _done(self, name, **fields):
        self.log.append(name)
        return SimpleNamespace(t=0.0, **fields)

    def move(self, *a, **k):
        return self._done("move")

    def grasp(self, drawer, x, y, width, path="seq"):
        return self._done("grasp", x=x, y=y, held=3)

    def place(self, path="seq"):
        return self._done("place")

    def return_to_drawer(self, drawer, path="seq"):
        return self._done("return")


def _cell(motion):
    log = []

    def locate(drawer, width, xyz, joints, candidates, avoid):
        log.append(("locate", width, len(avoid)))
        return Scan(10.0 * len(log), 50.0, 1.0, 25.0)
    return DriverClawCell(FakeDriver(log), locate, {"d0": 0}, motion), log


def test_ours_images_the_drawer_after_a_grasp_before_placing_and_uses_it_next():
    cell, log = _cell(OUR_MOTION)
    first = cell.scan("d0", 55.0)
    cell.grasp("d0", first, 55.0)
    cell.place()
    # The arm went to the scan pose and the vision looked at the bed after the grasp, with the
    # grasp's width and its point to avoid, before the claw went to the pan.
    assert log[-3:] == ["move", ("locate", 55.0, 1), "place"]
    n = len(log)
    ahead = cell.scan("d0", 20.0)
    assert len(log) == n and ahead != first  # no new picture: the one taken after the grasp


def test_putting_herbs_back_discards_the_image_taken_before():
    cell, log = _cell(OUR_MOTION)
    cell.grasp("d0", cell.scan("d0", 55.0), 55.0)
    cell.place()
    cell.return_to("d0")
    n = len(log)
    cell.scan("d0", 20.0)
    assert [e for e in log[n:] if isinstance(e, tuple)] == [("locate", 20.0, 1)]


def test_the_paper_motion_scans_only_before_each_grasp():
    cell, log = _cell(PAPER_MOTION)
    cell.grasp("d0", cell.scan("d0", 55.0), 55.0)
    cell.place()
    assert log[-2:] == ["grasp", "place"]
    cell.scan("d0", 55.0)
    assert log[-1] == ("locate", 55.0, 1)


def test_a_failed_image_after_a_grasp_drops_the_image_not_the_grasp():
    """The claw holds the grasp's herbs whatever the vision answers on the way out of the drawer
    (a timeout, or EMPTY once the last pieces are up): the next scan takes its own image."""
    log = []
    answers = iter([Scan(10.0, 50.0, 1.0, 25.0), vision_error("d0", "no answer"), Scan(30.0, 50.0, 1.0, 25.0)])

    def locate(drawer, width, xyz, joints, candidates, avoid):
        log.append("locate")
        answer = next(answers)
        if isinstance(answer, Exception):
            raise answer
        return answer
    cell = DriverClawCell(FakeDriver(log), locate, {"d0": 0}, OUR_MOTION)
    cell.grasp("d0", cell.scan("d0", 55.0), 55.0)
    cell.place()
    assert cell.scan("d0", 20.0) == Scan(30.0, 50.0, 1.0, 25.0)
    assert log == ["move", "locate", "grasp", "move", "locate", "place", "move", "locate"]


def test_ours_scans_from_no_lower_than_the_travel_height_nor_the_papers_scan_pose():
    """The top row's scan pose is above the travel height: lowered to it, the camera would see
    only part of the drawer."""
    slots = {f"d{s}": s for s in range(len(kin.DRAWER_COLUMNS_X) * len(kin.DRAWER_ROWS_FLOOR_Z))}
    poses = {}
    for motion in (PAPER_MOTION, OUR_MOTION):
        def locate(drawer, width, xyz, joints, candidates, avoid, motion=motion):
            poses[motion, drawer] = xyz
            return Scan(70.0, 85.0, 1.0, 25.0)
        cell = DriverClawCell(FakeDriver([]), locate, slots, motion)
        for drawer in slots:
            cell.scan(drawer, 55.0)
    assert any(poses[PAPER_MOTION, d][2] > TRAVEL_Z for d in slots)  # the top row
    for drawer in slots:
        ours, paper = poses[OUR_MOTION, drawer], poses[PAPER_MOTION, drawer]
        assert ours[2] >= TRAVEL_Z and ours[2] >= paper[2] and ours[:2] == paper[:2], drawer
