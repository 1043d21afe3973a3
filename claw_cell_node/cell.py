"""The retrieval loop's ClawCell over the claw cell's driver (serial or simulated backend) and a
`locate` function (the vision node's service, or the grasp finder in process). Pure: no ROS.

The claw controller has two motion groups, the arm (XYZ platform, joints, claw) and the pan
(weighing, pouring); a command of each may run at once. `_start`/`_finish` run one group's
command in a thread so the loop can overlap them (let the pan settle while the arm travels back
to the drawer), exactly where the loop asks for it.
"""
import threading
from dataclasses import dataclass
from typing import Callable

from claw_cell_node.retrieval import Scan
from dispense_common.errors import CANCELLED, DeviceError
from vision_node import kinematics as kin


@dataclass(frozen=True)
class Motion:
    """How the host drives the mechanism and picks the grasp point; the speeds and the time
    model are the controller's and the same for everyone. Ours: blended moves (all axes of a
    segment at once, the climb out of a drawer first, the claw servo moving with them; see
    docs/serial_protocol.md), scanning from no lower than the travel height (no climb before
    crossing), among the five densest ROIs the one farthest from earlier grasps (untouched bed
    rather than an earlier grasp's crater), the next grasp's image taken on the way out of the
    drawer (see `DriverClawCell.grasp`), and the arm waiting right above that grasp's point while
    the pan settles (`park_point`)."""

    blend: bool = False
    high_scan: bool = False
    roi_candidates: int = 1
    scan_ahead: bool = False


# The carriage height that keeps the claw tips (pointing down) above every drawer rim and the
# pan; the controller travels at it between stations.
CLEARANCE_MM = 20.0  # assumption, as the claw controller's
TRAVEL_Z = float(min(kin.PLATFORM_MAX_MM[2], max(kin.DRAWER_ROWS_FLOOR_Z) + kin.DRAWER_RIM_MM + CLEARANCE_MM
                     - kin.claw_tip(*kin.GRASP_JOINTS)[2]))

PAPER_MOTION = Motion()
OUR_MOTION = Motion(blend=True, high_scan=True, roi_candidates=5, scan_ahead=True)

def park_point(slot: kin.DrawerSlot, ahead: Scan | None, scan_xyz, travel_z: float) -> list[float]:
    """Where the arm waits over a drawer while the pan settles: at the travel height above the
    next grasp's point when its image is already taken, so that the grasp needs no crossing;
    otherwise at the scan pose, where the camera takes that image."""
    if ahead is None:
        return [float(v) for v in scan_xyz]
    w, l = kin.DRAWER_INNER
    tip = slot.to_world((min(max(ahead.x, 0.0), w), min(max(ahead.y, 0.0), l), 0.0))
    x, y, _ = kin.platform_for_tip(tip, kin.GRASP_JOINTS)
    return [float(x), float(y), float(travel_z)]


# locate(drawer, width_mm, platform_xyz, joints, candidates, avoid_xy) -> Scan
Locate = Callable[[str, float, list, list, int, list], Scan]


class _Group:
    """One motion group's command running in its own thread."""

    def __init__(self):
        self.thread: threading.Thread | None = None
        self.result = None
        self.error: BaseException | None = None

    def start(self, fn) -> None:
        def run():
            try:
                self.result = fn()
            except BaseException as exc:  # re-raised in finish(), in the caller's thread
                self.error = exc
        self.result, self.error = None, None
        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def finish(self):
        if self.thread is None:
            return None
        self.thread.join()
        self.thread = None
        if self.error is not None:
            error, self.error = self.error, None
            raise error
        return self.result


class DriverClawCell:
    def __init__(self, driver, locate: Locate, slots: dict[str, int], motion: Motion = PAPER_MOTION,
                 travel_z: float = TRAVEL_Z, cancel: threading.Event | None = None):
        self.driver = driver
        self.locate = locate
        self.slots = slots  # drawer id -> cabinet slot
        self.motion = motion
        self.travel_z = travel_z
        self.cancel = cancel
        self.groups = {"arm": _Group(), "pan": _Group()}
        self.last_scan: Scan | None = None
        self.grasped: dict[str, list] = {}  # drawer -> drawer-frame points where the claw closed
        self._ahead: tuple[str, Scan] | None = None  # the next grasp's scan, taken after the last one

    # -- plumbing -----------------------------------------------------------------------
    def _path(self) -> str:
        return "blend" if self.motion.blend else "seq"

    def _start(self, group: str, fn) -> None:
        """Run fn as the group's next command, once its last one has ended, unless cancelled."""
        self.groups[group].finish()
        self._check_cancel()
        self.groups[group].start(fn)

    def _call(self, group: str, fn):
        self._start(group, fn)
        return self.groups[group].finish()

    def _check_cancel(self) -> None:
        if self.cancel is not None and self.cancel.is_set():
            raise DeviceError(CANCELLED, "cancelled", command="claw cell")

    def settle(self, group: str) -> None:
        self.groups[group].finish()

    def settle_all(self) -> None:
        for group in self.groups.values():
            group.finish()

    def wait_idle(self) -> list[BaseException]:
        """After a failure: wait until no command of any group runs (the arm may still be on its
        way to park while the pan failed, and the controller refuses commands meanwhile); their
        errors are returned, not raised."""
        errors = []
        for group in self.groups.values():
            try:
                group.finish()
            except BaseException as exc:
                errors.append(exc)
        return errors

    def _scan_pose(self, drawer: str):
        xyz = kin.platform_for_scan(kin.DrawerSlot(self.slots[drawer]))
        if self.motion.high_scan:
            xyz[2] = max(xyz[2], self.travel_z)
        return [float(v) for v in xyz], list(kin.SCAN_JOINTS)

    def _go_scan(self, drawer: str, wait: bool = True, xyz=None) -> None:
        scan_xyz, joints = self._scan_pose(drawer)
        xyz = scan_xyz if xyz is None else xyz
        self._start("arm", lambda: self.driver.move(*xyz, joints=tuple(joints), path=self._path()))
        if wait:
            self.groups["arm"].finish()

    # -- ClawCell (claw_cell_node.retrieval) ----------------------------------------------
    def now(self) -> float:
        return self.driver.status().t

    def open_drawer(self, drawer: str) -> None:
        self._ahead = None
        self._call("arm", lambda: self.driver.open_drawer(drawer, path=self._path()))

    def close_drawer(self, drawer: str) -> None:
        self._ahead = None
        self._call("arm", lambda: self.driver.close_drawer(drawer, path=self._path()))

    def leave_drawer(self, drawer: str, put_back: bool) -> None:
        """After a herb's last packet: put back what the claw holds (`put_back`) and close the
        drawer, the arm working while the caller goes on (the pan pouring that packet meanwhile);
        `settle_all` waits for it and raises what it met."""
        self._ahead = None

        def run():
            if put_back:
                self.driver.return_to_drawer(drawer, path=self._path())
            return self.driver.close_drawer(drawer, path=self._path())
        self._start("arm", run)

    def scan(self, drawer: str, width_mm: float) -> Scan:
        if self._ahead is not None and self._ahead[0] == drawer:
            scan, self._ahead = self._ahead[1], None
            return scan
        self._go_scan(drawer)
        xyz, joints = self._scan_pose(drawer)
        self.last_scan = self.locate(drawer, width_mm, xyz, joints, self.motion.roi_candidates,
                                     self.grasped.get(drawer, []))
        return self.last_scan

    def grasp(self, drawer: str, scan: Scan, width_mm: float) -> None:
        w, l = kin.DRAWER_INNER
        x, y = min(max(scan.x, 0.0), w), min(max(scan.y, 0.0), l)
        done = self._call("arm", lambda: self.driver.grasp(drawer, round(x, 1), round(y, 1), round(width_mm, 1),
                                                            path=self._path()))
        self.grasped.setdefault(drawer, []).append((done.x, done.y))
        if self.motion.scan_ahead:
            # The claw leaves the drawer by the scan pose and the vision takes the next grasp's
            # image there: nothing touches the bed again before that grasp (herbs put back discard
            # it), and a grasp for fewer grams takes the middle of the same ROI. The vision service
            # captures and computes in one call, so here the arm waits for it; the in-process cell
            # (dispense_tools/sim_claw_cell.py) lets the compute run while the claw places.
            self._go_scan(drawer)
            xyz, joints = self._scan_pose(drawer)
            try:
                ahead = self.locate(drawer, width_mm, xyz, joints, self.motion.roi_candidates,
                                    self.grasped.get(drawer, []))
            except DeviceError:
                # The grasp has succeeded and the claw holds its herbs: only the image is lost (a
                # vision timeout, or EMPTY once the last pieces are up); the next scan takes its own
                # and reports what the vision says then.
                self._ahead = None
            else:
                self._ahead = (drawer, ahead)
                self.last_scan = ahead

    def place(self) -> None:
        self._call("arm", lambda: self.driver.place(path=self._path()))

    def weigh(self, park_over: str | None = None) -> float:
        self._start("pan", self.driver.weigh)
        if park_over is not None:
            ahead = self._ahead[1] if self._ahead is not None and self._ahead[0] == park_over else None
            xyz = park_point(kin.DrawerSlot(self.slots[park_over]), ahead, self._scan_pose(park_over)[0],
                             self.travel_z)
            self._go_scan(park_over, wait=False, xyz=xyz)
        return float(self.groups["pan"].finish().grams)

    def remove(self, grams: float) -> bool:
        return self._call("arm", lambda: self.driver.remove(round(grams, 2), path=self._path())).held > 0

    def pour(self, packet: int, dose: str, wait: bool = True) -> None:
        self._start("pan", lambda: self.driver.pour(packet, dose or "-"))
        if wait:
            self.groups["pan"].finish()

    def return_to(self, drawer: str) -> None:
        self._ahead = None  # the herbs land on the bed the image showed
        self._call("arm", lambda: self.driver.return_to_drawer(drawer, path=self._path()))
