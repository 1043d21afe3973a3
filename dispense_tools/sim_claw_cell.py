"""The herb-claw cell in one process, and the herb paper's §3.1 grasp-volume experiment on it.

`SimClawCell` is the retrieval loop's `ClawCell` on the simulated claw firmware and stereo camera,
with the grasp finder in the loop: what the claw cell and vision nodes do over ROS, without the
graph, so that the calibration experiment and the benchmarks can run thousands of grasps in
simulated time. `table3` runs the §3.1 experiment (widths 40-115 mm, then each method's widths for
5-15 g) herb by herb; `dispense calibrate`, `make_calibration` and the benchmarks all call it.
"""
import numpy as np

from claw_cell_node import calibration as cal
from claw_cell_node.cell import PAPER_MOTION, Motion, park_point
from claw_cell_node.retrieval import Scan
from dispense_common.errors import FirmwareError
from sim_hardware.camera import StereoCamera
from sim_hardware.claw_firmware import ClawFirmware, default_drawers
from sim_hardware.herbs import CLAW_BREADTH_MM, DRAWER_L_MM, DRAWER_W_MM, HERBS, YI_GUAN_JIAN
from vision_node import kinematics as kin
from vision_node.locate import locate
from vision_node.stereo import Intrinsics

# Herb paper Table 3 (R² per herb: interpolation, least squares, refinement) in YI_GUAN_JIAN order.
PAPER_TABLE3 = ((0.7737, 0.8861, 0.9617), (0.6281, 0.8254, 0.9382), (0.8886, 0.8151, 0.9172),
                (0.5452, 0.8493, 0.9464), (0.8382, 0.8481, 0.9490), (0.8316, 0.9065, 0.9417))
PAPER_METHODS = ("interpolation", "least_squares", "refinement")
CAPTURE_S = 0.2  # assumption: exposure and transfer of the two frames, camera held still
VISION_S = 2.0  # assumption: blur, HSV, ROI scan and stereo on the paper's 2017 PC
TICK_S = 0.05  # host polling period of the in-process firmware


# The drawer of each herb of the cell make_cell builds.
DRAWERS = {d["herb"]: d["id"] for d in default_drawers()}


def grasp_point(x: float, y: float) -> tuple[float, float]:
    """Where SimClawCell sends the claw for a scanned point: inside the drawer (the GRASP command
    carries it to 0.1 mm)."""
    return float(np.clip(x, 0.0, DRAWER_W_MM)), float(np.clip(y, 0.0, DRAWER_L_MM))


class SimClawCell:
    """The retrieval loop's `ClawCell` on an in-process ClawFirmware, with the stereo camera
    model and the grasp finder in the loop (what the claw cell and vision nodes do over ROS)."""

    def __init__(self, fw: ClawFirmware, camera: StereoCamera, motion: Motion = PAPER_MOTION):
        self.fw = fw
        self.camera = camera
        self.motion = motion
        self.k = Intrinsics.from_dict(camera.k.to_dict())
        self._slots = dict(fw._config)  # drawer id -> slot, the host's own configuration
        self._herbs = {d.id: d.herb for d in fw.world.at_slot.values()}
        self._req = 0
        self._outcomes: dict[int, object] = {}
        self._busy = {"arm": None, "pan": None}
        self.last_target = None  # the grasp finder's last answer, for inspection
        self._grasped: dict[str, list] = {}  # drawer -> where the claw closed since it was opened
        self._ahead: tuple[str, Scan, float] | None = None  # (drawer, scan, sim time vision is done)

    # -- firmware plumbing -------------------------------------------------------------------
    def _tick(self, seconds: float = TICK_S) -> None:
        for ev in self.fw.tick(seconds):
            if ev.kind in ("done", "error") and ev.req_id is not None:
                self._outcomes[ev.req_id] = ev

    def _start(self, group: str, name: str, **args) -> int:
        self._finish(group)
        self._req += 1
        self.fw.handle(self._req, name, {k: str(v) for k, v in args.items()})
        self._busy[group] = self._req
        return self._req

    def _finish(self, group: str) -> dict:
        req = self._busy[group]
        if req is None:
            return {}
        while req not in self._outcomes:
            self._tick()
        self._busy[group] = None
        ev = self._outcomes.pop(req)
        if ev.kind == "error":
            raise FirmwareError(int(ev.fields["code"]), ev.fields.get("text", ""))
        return ev.fields

    def _call(self, group: str, name: str, **args) -> dict:
        self._start(group, name, **args)
        return self._finish(group)

    def _wait(self, seconds: float) -> None:
        end = self.fw.sim_time + seconds
        while self.fw.sim_time < end - 1e-9:
            self._tick(min(TICK_S, end - self.fw.sim_time))

    def _path(self) -> dict:
        return {"path": "blend" if self.motion.blend else "seq"}

    # -- ClawCell ----------------------------------------------------------------------------
    def now(self) -> float:
        return self.fw.sim_time

    def open_drawer(self, drawer: str) -> None:
        self._ahead = None
        self._call("arm", "OPEN", drawer=drawer, **self._path())
        self._grasped[drawer] = []

    def close_drawer(self, drawer: str) -> None:
        self._ahead = None
        self._call("arm", "CLOSE", drawer=drawer, **self._path())

    def _scan_xyz(self, slot: kin.DrawerSlot) -> np.ndarray:
        xyz = kin.platform_for_scan(slot)
        if self.motion.high_scan:
            xyz[2] = max(xyz[2], self.fw._travel_z())
        return xyz

    def _go_scan(self, drawer: str, wait: bool = True, xyz=None) -> None:
        xyz = self._scan_xyz(kin.DrawerSlot(self._slots[drawer])) if xyz is None else xyz
        j = kin.SCAN_JOINTS
        if self.motion.blend:
            self._start("arm", "MOVE", x=xyz[0], y=xyz[1], z=xyz[2], j1=j[0], j2=j[1], j3=j[2], path="blend")
        else:
            self._call("arm", "JOINTS", j1=j[0], j2=j[1], j3=j[2])
            self._start("arm", "MOVE", x=xyz[0], y=xyz[1], z=xyz[2])
        if wait:
            self._finish("arm")

    def scan(self, drawer: str, width_mm: float) -> Scan:
        if self._ahead is not None and self._ahead[0] == drawer:
            _, found, ready = self._ahead
            self._ahead = None
            self._wait(ready - self.fw.sim_time)
            return found
        self._finish("arm")
        scan = self._capture(drawer, width_mm)
        self._wait(VISION_S)
        return scan

    def _capture(self, drawer: str, width_mm: float) -> Scan:
        """Go to the scan pose if not there, take the stereo pair and find the grasp point (the
        vision's compute time is the caller's to account for)."""
        slot = kin.DrawerSlot(self._slots[drawer])
        if not np.allclose(self.fw.world.platform, self._scan_xyz(slot)) or \
                not np.allclose(self.fw.world.joints, kin.SCAN_JOINTS):
            self._go_scan(drawer)
        self._wait(CAPTURE_S)
        scene_slot, scene_drawer = self.fw.world.open_scene()
        frame = self.camera.capture(self.fw.world.platform, self.fw.world.joints, scene_slot, scene_drawer)
        herb = HERBS[self._herbs[drawer]]
        found = locate(frame.left, frame.right, self.k, self.fw.world.platform, self.fw.world.joints, slot.index,
                       width_mm, CLAW_BREADTH_MM, herb.hsv_lo, herb.hsv_hi, self.motion.roi_candidates,
                       self._grasped.get(drawer, []))
        self.last_target = found.target
        return Scan(found.x_mm, found.y_mm, found.target.fill, found.bed_mm)

    def grasp(self, drawer: str, scan: Scan, width_mm: float) -> None:
        """With `scan_ahead`, the claw leaves the drawer by the scan pose and the camera takes the
        next grasp's image there: nothing touches the bed again before that grasp (unless herbs
        are put back, which discards the image), so the vision's compute runs while the claw
        carries its load to the pan, and a grasp for fewer grams takes the middle of the same
        ROI (the ROI is the footprint of the grasp just made)."""
        x, y = grasp_point(scan.x, scan.y)
        self._grasped.setdefault(drawer, []).append((x, y))
        self._call("arm", "GRASP", drawer=drawer, x=f"{x:.1f}", y=f"{y:.1f}", width=f"{width_mm:.1f}",
                   **self._path())
        if self.motion.scan_ahead:
            self._ahead = (drawer, self._capture(drawer, width_mm), self.fw.sim_time + VISION_S)

    def place(self) -> None:
        self._call("arm", "PLACE", **self._path())

    def weigh(self, park_over: str | None = None) -> float:
        self._finish("pan")
        self._start("pan", "WEIGH")
        if park_over is not None:
            slot = kin.DrawerSlot(self._slots[park_over])
            ahead = self._ahead[1] if self._ahead is not None and self._ahead[0] == park_over else None
            self._go_scan(park_over, wait=False,
                          xyz=park_point(slot, ahead, self._scan_xyz(slot), self.fw._travel_z()))
        return float(self._finish("pan")["grams"])

    def remove(self, grams: float) -> bool:
        fields = self._call("arm", "REMOVE", grams=f"{grams:.2f}", **self._path())
        return int(fields.get("held", "0")) > 0

    def pour(self, packet: int, dose: str, wait: bool = True) -> None:
        self._finish("pan")
        self._start("pan", "POUR", packet=packet, dose=dose or "-")
        if wait:
            self._finish("pan")

    def return_to(self, drawer: str) -> None:
        self._ahead = None  # the herbs land on the bed the image showed
        self._call("arm", "RETURN", drawer=drawer, **self._path())

    def settle_all(self) -> None:
        self._finish("arm")
        self._finish("pan")


CAL_PACKET = 0  # turntable holder the calibration grasps are poured into before going back


def make_cell(seed: int, motion: Motion = PAPER_MOTION, unevenness: float = 0.3) -> SimClawCell:
    """A freshly filled, homed cell with Yi Guan Jian's six drawers."""
    fw = ClawFirmware(default_drawers(), seed=seed, unevenness=unevenness)
    cell = SimClawCell(fw, StereoCamera(np.random.default_rng(seed + 1000)), motion)
    cell._call("arm", "HOME")
    return cell


def calibration_retrieve(cell: SimClawCell, drawer: str, truths: list):
    """`retrieve(model, target)` for the §3.1 experiment: scan, grasp with the model's width,
    weigh; then the herbs go back into the drawer and the drawer is raked level, so every grasp
    of the experiment meets an evenly filled drawer (what eq. 2 assumes, §2.3)."""
    def retrieve(model, target):
        scan = cell.scan(drawer, model.width_for(target))
        width = model.width_for(target, {"fill": scan.fill, "bed_mm": scan.bed_mm})
        try:
            cell.grasp(drawer, scan, width)
            cell.place()
            grams = cell.weigh()
        except FirmwareError as exc:
            if exc.code != 33:
                raise
            grams = 0.0
        cell.pour(CAL_PACKET, "calibration")
        truths.append(next(t["true_g"] for t in cell.fw.truth() if t["destination"] == f"packet:{CAL_PACKET}"))
        cell.fw.inject("tip_back", drawer=drawer, packet=CAL_PACKET)
        cell.fw.inject("level", drawer=drawer)
        return cal.GraspSample(width, grams, target, scan.fill, scan.bed_mm)
    return retrieve


def herb_seed(seed: int, index: int) -> int:
    """The seed of herb `index`'s cell in run `seed`, independent of every other herb's."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def table3(seed: int, herbs=None, iterations: int = cal.PAPER_ITERATIONS) -> dict:
    """The grasp-volume experiment for each herb: {herb: experiment dict}. Each herb is done on a
    freshly filled cell of its own: on a shared cell the draws of one herb's grasps would follow
    from every grasp made before them, ours' included, so a change to ours would change the
    paper's methods' figures on the herbs after it."""
    out = {}
    for index, (key, _, _) in enumerate(YI_GUAN_JIAN):
        if herbs is not None and key not in herbs:
            continue
        cell = make_cell(herb_seed(seed, index))
        drawer = DRAWERS[key]
        cell.open_drawer(drawer)
        truths: list = []
        out[key] = cal.grasp_volume_experiment(calibration_retrieve(cell, drawer, truths), iterations=iterations,
                                               before_run=lambda d=drawer: cell.fw.inject("level", drawer=d))
        out[key]["truths"] = truths
        cell.close_drawer(drawer)
    return out
