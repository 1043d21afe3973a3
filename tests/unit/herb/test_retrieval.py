"""Fig. 5 loop branches over a scripted cell."""
import pytest

from claw_cell_node import calibration as cal
from claw_cell_node.retrieval import OURS, PAPER, HerbResult, Scan, dispense_herb, fill_packet, prefetch
from dispense_common import errors
from dispense_common.errors import DeviceError, FirmwareError


class ScriptedCell:
    """Grasps yield the scripted grams in turn; REMOVE takes the scripted share of what is asked."""

    def __init__(self, yields, remove_factor=1.0, grasp_error=FirmwareError):
        self.yields = list(yields)
        self.remove_factor = remove_factor
        self.grasp_error = grasp_error  # FirmwareError in process, DeviceError through a driver
        self.pan = 0.0
        self.claw = 0.0
        self.drawer_back = 0.0
        self.packets = {}
        self.log = []
        self.pours_waited = []
        self.t = 0.0

    def now(self):
        return self.t

    def _step(self, name, *args):
        self.log.append((name, *args))
        self.t += 1.0

    def open_drawer(self, drawer):
        self._step("open", drawer)

    def close_drawer(self, drawer):
        self._step("close", drawer)

    def scan(self, drawer, width_mm):
        self._step("scan", round(width_mm, 1))
        return Scan(70.0, 85.0, 1.0, 25.0)

    def grasp(self, drawer, scan, width_mm):
        self._step("grasp", round(width_mm, 1))
        got = self.yields.pop(0)
        if got == 0:
            raise self.grasp_error(errors.GRASP_FAILED)
        self.claw = got

    def place(self):
        self._step("place")
        self.pan, self.claw = self.pan + self.claw, 0.0

    def weigh(self, park_over=None):
        self._step("weigh")
        return round(self.pan, 2)

    def remove(self, grams):
        self._step("remove", round(grams, 2))
        took = min(self.pan, grams * self.remove_factor)
        self.pan -= took
        self.claw = took
        return took > 0

    def pour(self, packet, dose, wait=True):
        self._step("pour", packet)
        self.pours_waited.append(wait)
        self.packets[packet] = self.pan
        self.pan = 0.0

    def return_to(self, drawer):
        self._step("return")
        self.drawer_back += self.claw
        self.claw = 0.0

    def settle_all(self):
        pass  # every step above ends before it returns


MODEL = cal.LeastSquares(5.0, 10.0)  # w = 5 g + 10


def names(cell):
    return [e[0] for e in cell.log]


def test_within_threshold_pours_after_one_grasp():
    cell = ScriptedCell([9.8])
    out = dispense_herb(cell, "d0", 9.0, [0], MODEL, PAPER)
    assert names(cell) == ["open", "scan", "grasp", "place", "weigh", "pour", "close"]
    assert cell.log[2] == ("grasp", 55.0)
    assert out.packets[0].grasps == 1 and out.packets[0].within


def test_too_light_grasps_for_the_missing_grams():
    cell = ScriptedCell([5.0, 3.5])
    out = dispense_herb(cell, "d0", 9.0, [0], MODEL, PAPER)
    assert [e for e in cell.log if e[0] == "grasp"] == [("grasp", 55.0), ("grasp", 30.0)]  # 4 g missing
    assert out.packets[0].grasps == 2 and cell.packets[0] == pytest.approx(8.5)


def test_too_heavy_removes_the_excess_and_carries_it_to_the_next_packet():
    cell = ScriptedCell([12.5, 5.5], remove_factor=1.0)
    out = dispense_herb(cell, "d0", 9.0, [0, 1], MODEL, PAPER)
    assert ("remove", 3.5) in cell.log
    assert cell.packets[0] == pytest.approx(9.0)
    # Packet 1 starts from the 3.5 g the claw took back: place, weigh, then one grasp for 5.5 g.
    second = cell.log[cell.log.index(("pour", 0)) + 1:]
    assert [e[0] for e in second[:3]] == ["place", "weigh", "scan"]
    assert ("grasp", 37.5) in second
    assert out.packets[0].removals == 1 and out.packets[1].grasps == 1
    assert cell.drawer_back == 0.0


def test_last_packet_returns_what_the_claw_holds():
    cell = ScriptedCell([12.5])
    dispense_herb(cell, "d0", 9.0, [0], MODEL, PAPER)
    assert names(cell)[-3:] == ["pour", "return", "close"]
    assert cell.drawer_back == pytest.approx(3.5) and cell.packets[0] == pytest.approx(9.0)


@pytest.mark.parametrize("grasp_error", [FirmwareError, DeviceError])
def test_failed_grasp_counts_and_retries(grasp_error):
    cell = ScriptedCell([0, 9.0], grasp_error=grasp_error)
    out = dispense_herb(cell, "d0", 9.0, [0], MODEL, PAPER)
    assert out.packets[0].grasps == 2 and cell.packets[0] == 9.0


def test_ours_skips_a_top_up_smaller_than_the_narrowest_grasp():
    ours = cal.AdaptiveWidth().fit([cal.GraspSample(w, w / 4) for w in range(10, 110, 10)])
    cell = ScriptedCell([8.1])  # 0.9 g short, the narrowest grasp gives about 2 g
    out = dispense_herb(cell, "d0", 9.0, [0], ours, OURS)
    assert out.packets[0].grasps == 1 and not out.packets[0].within
    assert len(out.samples) == 1 and ours.history  # ours learnt from the grasp


def test_paper_strategy_does_not_change_its_equation():
    model = cal.LeastSquares(5.0, 10.0)
    dispense_herb(ScriptedCell([5.0, 4.0]), "d0", 9.0, [0], model, PAPER)
    assert (model.a, model.b) == (5.0, 10.0)


def test_fill_packet_one_goal_at_a_time_like_the_node():
    cell = ScriptedCell([12.5, 5.5])
    out = HerbResult("d0")
    first, carried = fill_packet(cell, "d0", 9.0, 0, MODEL, PAPER, "x", False, out)
    assert carried and first.removals == 1
    second, carried = fill_packet(cell, "d0", 9.0, 1, MODEL, PAPER, "x", carried, out)
    assert not carried and second.grasps == 1 and out.packets == [first, second]
    assert cell.packets == {0: pytest.approx(9.0), 1: pytest.approx(9.0)}


def test_ours_grasps_the_next_packets_portion_while_the_pan_pours():
    cell = ScriptedCell([9.2, 8.9])
    out = HerbResult("d0")
    first, carried = fill_packet(cell, "d0", 9.0, 0, MODEL, OURS, "x", False, out)
    held = prefetch(cell, "d0", 9.0, MODEL, OURS, out)
    assert names(cell)[-3:] == ["pour", "scan", "grasp"] and cell.claw == 8.9 and held.width_mm == 55.0
    n = len(cell.log)
    second, _ = fill_packet(cell, "d0", 9.0, 1, MODEL, OURS, "x", carried, out, prefetched=held)
    # The packet starts by weighing the portion the claw holds: no scan or grasp before it.
    assert names(cell)[n:] == ["place", "weigh", "pour"]
    assert second.grasps == 1 and cell.packets == {0: 9.2, 1: 8.9}


def test_dispense_herb_prefetches_for_ours_only_while_the_claw_is_empty():
    cell = ScriptedCell([12.5, 5.5, 9.0])
    dispense_herb(cell, "d0", 9.0, [0, 1, 2], MODEL, OURS)
    # Packet 0 was heavy: the claw carries 3.5 g to packet 1's pan, so nothing is grasped ahead
    # of it; packet 1 ended with an empty claw, so packet 2's portion is grasped after its pour.
    after_0 = names(cell)[names(cell).index("pour") + 1:]
    assert after_0[:2] == ["place", "weigh"]
    after_1 = cell.log[cell.log.index(("pour", 1)) + 1:]
    assert [e[0] for e in after_1[:4]] == ["scan", "grasp", "place", "weigh"]
    assert cell.packets == {0: pytest.approx(9.0), 1: pytest.approx(9.0), 2: pytest.approx(9.0)}


def test_ours_puts_the_last_excess_back_and_closes_the_drawer_while_the_pan_pours():
    cell = ScriptedCell([9.0, 12.5])
    dispense_herb(cell, "d0", 9.0, [0, 1], MODEL, OURS)
    assert names(cell)[-3:] == ["pour", "return", "close"] and cell.drawer_back == pytest.approx(3.5)
    assert cell.pours_waited == [False, False]
    cell = ScriptedCell([9.0, 12.5])
    dispense_herb(cell, "d0", 9.0, [0, 1], MODEL, PAPER)
    assert names(cell)[-3:] == ["pour", "return", "close"] and cell.pours_waited == [True, True]


def test_the_paper_grasps_nothing_ahead():
    cell = ScriptedCell([9.0])
    assert prefetch(cell, "d0", 9.0, MODEL, PAPER, HerbResult("d0")) is None and cell.log == []


def test_a_prefetched_grasp_that_came_up_empty_is_a_grasp_of_the_packet():
    cell = ScriptedCell([0, 9.0])
    out = HerbResult("d0")
    held = prefetch(cell, "d0", 9.0, MODEL, OURS, out)
    assert not held.held and len(out.samples) == 1  # learnt from: the width brought up nothing
    packet, _ = fill_packet(cell, "d0", 9.0, 0, MODEL, OURS, "x", False, out, prefetched=held)
    assert packet.grasps == 2 and cell.packets == {0: 9.0}


def test_a_packet_that_needs_no_grasp_sends_the_prefetched_portion_home():
    ours = cal.AdaptiveWidth().fit([cal.GraspSample(w, w / 4) for w in range(10, 110, 10)])
    cell = ScriptedCell([2.5])
    out = HerbResult("d0")
    held = prefetch(cell, "d0", 9.0, ours, OURS, out)
    # A target under what the narrowest grasp brings: ours pours nothing rather than overshoot.
    packet, _ = fill_packet(cell, "d0", 0.9, 0, ours, OURS, "x", False, out, prefetched=held)
    assert names(cell)[-2:] == ["return", "pour"] and cell.drawer_back == 2.5 and packet.grasps == 1


def test_the_claw_cannot_carry_herbs_back_and_hold_a_new_portion():
    cell = ScriptedCell([9.0])
    held = prefetch(cell, "d0", 9.0, MODEL, OURS, HerbResult("d0"))
    with pytest.raises(ValueError):
        fill_packet(cell, "d0", 9.0, 0, MODEL, OURS, "x", True, HerbResult("d0"), prefetched=held)


def test_the_model_sees_the_scanned_grasp_point():
    seen = []

    class Noting(cal.LeastSquares):
        def width_for(self, grams, features=None):
            seen.append(features)
            return super().width_for(grams, features)
    dispense_herb(ScriptedCell([9.0]), "d0", 9.0, [0], Noting(5.0, 10.0), PAPER)
    assert seen == [None, {"fill": 1.0, "bed_mm": 25.0, "x_mm": 70.0, "y_mm": 85.0}]


def test_herbs_the_scale_cannot_see_taken_back_still_go_home():
    """Scoops of fragments the pan's 0.1 g step hides: the controller says the claw holds them,
    so they go back to the drawer before the next scoop (the controller refuses one with a
    loaded claw) and after the last packet, none carried off with the claw."""
    class TinyScoops(ScriptedCell):
        def weigh(self, park_over=None):
            self._step("weigh")
            return round(self.pan, 1)

        def remove(self, grams):
            assert self.claw == 0, "the claw already holds herbs"
            self._step("remove", round(grams, 2))
            self.pan, self.claw = self.pan - 0.04, 0.04
            return True
    cell = TinyScoops([11.5])
    out = dispense_herb(cell, "d0", 9.0, [0], MODEL, PAPER)
    assert out.packets[0].removals > 1 and cell.claw == 0.0
    assert cell.packets[0] + cell.drawer_back == pytest.approx(11.5)


def test_a_device_error_mid_herb_still_closes_the_drawer_and_is_what_is_raised():
    cell = ScriptedCell([12.5])  # too heavy: the REMOVE stalls

    def stalled_remove(grams):
        raise DeviceError(errors.STALL, "stall")
    cell.remove = stalled_remove
    closes = []

    def close_refused(drawer):  # the arm is still jammed
        closes.append(drawer)
        raise DeviceError(errors.BUSY, "busy")
    cell.close_drawer = close_refused
    with pytest.raises(DeviceError) as raised:
        dispense_herb(cell, "d0", 9.0, [0, 1], MODEL, PAPER)
    assert raised.value.code == errors.STALL  # not the close's error
    assert closes == ["d0"]


def test_grasps_that_bring_up_next_to_nothing_end_the_packet_as_an_empty_drawer():
    """A drawer running out: each grasp brings up a few pieces (or none) of the grams asked."""
    cell = ScriptedCell([0.4, 0, 0.3])
    out = HerbResult("d0")
    with pytest.raises(DeviceError) as raised:
        fill_packet(cell, "d0", 9.0, 0, MODEL, PAPER, "x", False, out)
    assert raised.value.code == errors.EMPTY and "d0 yields next to nothing" in str(raised.value)
    assert "pour" not in names(cell)  # not poured short as if dispensed
    (packet,) = out.packets  # what it had come to, for the record
    assert packet.grasps == 3 and packet.reading_g == pytest.approx(0.7)


def test_a_scant_grasp_between_good_ones_is_no_empty_drawer():
    cell = ScriptedCell([1.0, 0, 3.0, 0.5, 1.0, 3.0])
    out = dispense_herb(cell, "d0", 9.0, [0], MODEL, PAPER)
    assert out.packets[0].grasps == 6 and cell.packets[0] == pytest.approx(8.5)


def test_a_failure_mid_packet_leaves_the_grasps_made_and_the_last_reading():
    cell = ScriptedCell([5.0, 3.5])
    scans = cell.scan

    def second_scan_fails(drawer, width_mm):
        if len([e for e in cell.log if e[0] == "scan"]) == 1:
            raise DeviceError(54, "vision: no answer")
        return scans(drawer, width_mm)
    cell.scan = second_scan_fails
    out = HerbResult("d0")
    with pytest.raises(DeviceError):
        fill_packet(cell, "d0", 9.0, 0, MODEL, PAPER, "x", False, out)
    assert (out.packets[0].grasps, out.packets[0].reading_g) == (1, 5.0)
