"""Herb-claw calibration benchmark: the paper's three claw-width methods on the simulated cell.

Table 3: the grasp-volume experiment of herb paper §3.1 per herb (database at 40-115 mm, then
each method's widths for 5-15 g, R² of the results). Table 4: five packets of Yi Guan Jian with
each method's equation and the Fig. 5 loop at +-2 g: average error against the true grams in each
packet, average grasps, and the execution time in simulated device seconds.

    python -m bench.calibration_herb [--smoke]

Table 3's order, measured over seeds 1-8 (the benchmark runs 1 and 2), each herb on a cell of
its own (table3): the paper's line (eq. 2), fitted to a database that spans 6-29 g at 40-115 mm,
misses a curved grams-width curve at both ends of 5-15 g, while interpolation follows the curve
between its points but carries each point's scatter. The means are 0.85 / 0.86 / 0.92
(interpolation / least squares / refinement) against the paper's 0.75 / 0.86 / 0.94: the order
holds, but interpolation trails least squares by 0.01 where the paper's trails by 0.11, and it is
lowest on 3 herbs of 6 (1 to 5 in single seeds; 4 on seeds 1 and 2; the paper's one run: 5).
The paper's gap lies about 1.4 standard deviations of a seed's gap (0.066) from ours.
Interpolation's mean is pulled down by single runs whose database is not monotone (a wider grasp
that took less): between such points eq. 1 asks for absurd widths, as the paper's Fig. 11(b)
shows its results scattered with "no fixed trend".

Table 4 against Table 3: the paper's own figures need more scatter when dispensing than when
calibrating (refinement's R² of 0.94 is about 0.8 g at 5-15 g, under which +-2 g would take about
1.01 grasps per packet, not 1.30). The calibration grasps meet a raked drawer; the dispensing ones
a drawer as filled and handled, whose packing varies from place to place (sim_hardware/herbs.py,
PACKING_SIGMA): the grams of a fixed-depth grasp follow it, and the densest-ROI scan (§2.4) leans
towards the tighter-packed places. Raked drawers are evenly packed and the packing field draws from
a generator of its own, so Table 3 is unchanged to the last digit; Table 4 went from 1.16 / 1.21 /
1.19 grasps and 979 / 1011 / 990 s to 1.46 / 1.42 / 1.38 grasps and 1098 / 1086 / 1063 s (with the
drawers as they are now, 1.56 / 1.32 / 1.34 grasps and 1141 / 1033 / 1045 s, against the paper's
1.57 / 1.53 / 1.30 and 1238 / 1211 / 1081 s). Tip
depth scattered by the share of pushed-aside pieces under the claw (§3.2, "affected the depth of
retrieval") was tried first: at a plausible size it moved the grasps by less than the seed noise.
"""
import argparse
import copy
import functools
import hashlib
import pathlib
import pickle
import time

import cv2
import numpy as np

from bench.common import RESULTS, parallel_map, print_table, write_results
from claw_cell_node import calibration as cal
from claw_cell_node.cell import OUR_MOTION, PAPER_MOTION, Motion
from claw_cell_node.retrieval import PAPER, Scan, Strategy, dispense_herb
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
# Herb paper Table 4: average error (g) per herb, average grasps per herb, execution time (s).
PAPER_TABLE4 = {
    "interpolation": ((0.92, 1.12, 1.2, 1.16, 1.08, 1.06), (1.6, 1.6, 1.6, 1.4, 2.0, 1.2), 20 * 60 + 38),
    "least_squares": ((1.5, 1.46, 1.04, 1.0, 1.18, 0.74), (1.8, 1.4, 1.4, 1.4, 1.8, 1.4), 20 * 60 + 11),
    "refinement": ((0.64, 0.9, 0.94, 0.72, 1.14, 0.72), (1.2, 1.2, 1.4, 1.2, 1.6, 1.2), 18 * 60 + 1),
}
PAPER_METHODS = ("interpolation", "least_squares", "refinement")
PACKETS = 5  # herb paper §3.2: five packets of Yi Guan Jian
TIME_BAND = 0.15  # project target: execution times within +-15 % of Table 4

CAPTURE_S = 0.2  # assumption: exposure and transfer of the two frames, camera held still
VISION_S = 2.0  # assumption: blur, HSV, ROI scan and stereo on the paper's 2017 PC
PAPER_SCAN_HEIGHT_MM = kin.SCAN_HEIGHT_MM  # camera height above the drawer floor for the paper's scan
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
        self._just_grasped: tuple[str, float] | None = None  # (drawer, width) of a grasp not yet placed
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

    def _go_scan(self, drawer: str, wait: bool = True) -> None:
        xyz = self._scan_xyz(kin.DrawerSlot(self._slots[drawer]))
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
        x, y = grasp_point(scan.x, scan.y)
        self._grasped.setdefault(drawer, []).append((x, y))
        self._call("arm", "GRASP", drawer=drawer, x=f"{x:.1f}", y=f"{y:.1f}", width=f"{width_mm:.1f}",
                   **self._path())
        self._just_grasped = (drawer, width_mm)

    def place(self) -> None:
        """With `scan_ahead`, the claw leaves the drawer by the scan pose and the camera takes the
        next grasp's image there: nothing touches the bed again before that grasp (unless herbs
        are put back, which discards the image), so the vision's compute runs while the claw
        carries its load to the pan, and a grasp for fewer grams takes the middle of the same
        ROI (the ROI is the footprint of the grasp just made)."""
        if self.motion.scan_ahead and self._just_grasped is not None:
            drawer, width = self._just_grasped
            self._ahead = (drawer, self._capture(drawer, width), self.fw.sim_time + VISION_S)
        self._just_grasped = None
        self._call("arm", "PLACE", **self._path())

    def weigh(self, park_over: str | None = None) -> float:
        self._finish("pan")
        self._start("pan", "WEIGH")
        if park_over is not None:
            self._go_scan(park_over, wait=False)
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


CAL_PACKET = 63  # turntable holder the calibration grasps are poured into before going back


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


def table4(models, seed: int, strategy: Strategy = PAPER, motion: Motion = PAPER_MOTION,
           herbs=None, packets: int = PACKETS) -> dict:
    """Yi Guan Jian x `packets` on a freshly filled cell with one width model per herb (`models`:
    {herb: model}, or a function of the cell giving them, for models that read the simulation).
    Returns {herb: {"errors": [true - target per packet], "cycles": [...], "result": HerbResult},
    "exec_time_s": simulated seconds from the first drawer opening to the last pour}."""
    cell = make_cell(seed, motion)
    if callable(models):
        models = models(cell)
    t0 = cell.now()
    out: dict = {}
    for key, _, grams in YI_GUAN_JIAN:
        if herbs is not None and key not in herbs:
            continue
        result = dispense_herb(cell, DRAWERS[key], grams, list(range(packets)), models[key], strategy, dose=key)
        out[key] = {"result": result, "target_g": grams}
    cell.settle_all()
    out["exec_time_s"] = cell.now() - t0
    poured: dict = {}
    for t in cell.fw.truth():
        if t["destination"].startswith("packet:"):
            poured.setdefault(t["dose"], {})[int(t["destination"].split(":")[1])] = t["true_g"]
    for key, entry in out.items():
        if key == "exec_time_s":
            continue
        entry["errors"] = [poured[key][p] - entry["target_g"] for p in range(packets)]
        entry["cycles"] = [p.cycles for p in entry["result"].packets]
    return out


def _table4_job(job, herbs, packets) -> dict:
    """One Table 4 run for `parallel_map`: (width models, seed) -> table4's answer. The run
    refines its own copy of the models, as every run starts from the calibration's."""
    models, seed = job
    return table4(copy.deepcopy(models), seed, herbs=herbs, packets=packets)


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def mmss(seconds: float) -> str:
    return f"{int(seconds // 60)} min {seconds % 60:02.0f} s"


# The experiment is seeded and gives the same result however its runs are spread over the cores,
# so the herb benchmark takes what this one computed when none of the code it runs has changed
# since: the key hashes every source file of the packages the experiment goes through.
CACHE = RESULTS / "cache"
ROOT = pathlib.Path(__file__).resolve().parents[1]
CACHED_SOURCES = ("bench", "claw_cell_node", "dispense_common", "sim_hardware", "vision_node")


def _code_key(smoke: bool) -> str:
    h = hashlib.sha256(f"smoke={smoke} numpy={np.__version__} opencv={cv2.__version__}".encode())
    for package in CACHED_SOURCES:
        for path in sorted((ROOT / package).rglob("*.py")):
            h.update(path.relative_to(ROOT).as_posix().encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:20]


def calibrate(smoke: bool) -> tuple[list[dict], tuple[str, ...]]:
    """The §3.1 experiment for the benchmark's herbs and seeds: (experiments, herbs)."""
    path = CACHE / f"calibration_herb-{_code_key(smoke)}.pkl"
    if path.exists():
        print(f"calibration: the §3.1 experiment as an earlier run of the same code computed it ({path.name})")
        return pickle.loads(path.read_bytes())
    herbs = ("barbary_wolfberry",) if smoke else tuple(k for k, _, _ in YI_GUAN_JIAN)
    seeds = (1,) if smoke else (1, 2)
    iterations = 1 if smoke else cal.PAPER_ITERATIONS
    out = parallel_map(functools.partial(table3, herbs=herbs, iterations=iterations), seeds), herbs
    CACHE.mkdir(parents=True, exist_ok=True)
    for old in CACHE.glob("calibration_herb-*.pkl"):
        old.unlink(missing_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(pickle.dumps(out))
    tmp.replace(path)
    return out


def dispensing_seeds(smoke: bool) -> tuple[int, ...]:
    return (101,) if smoke else (101, 102, 103)


def run(smoke: bool = False) -> dict:
    """Table 3 and Table 4 on the simulation; prints both beside the paper's; returns flat figures."""
    wall0 = time.perf_counter()
    experiments, herbs = calibrate(smoke)
    packets = 2 if smoke else PACKETS
    seeds4 = dispensing_seeds(smoke)
    figures: dict = {"smoke": int(smoke), "table3.runs": len(experiments), "table4.runs": len(seeds4)}
    order = [k for k, _, _ in YI_GUAN_JIAN]

    rows = []
    for h in herbs:
        paper = PAPER_TABLE3[order.index(h)]
        row = [HERBS[h].name]
        for j, m in enumerate(PAPER_METHODS):
            ours_sim = _mean([e[h][m].r2 for e in experiments])
            figures[f"herb.{m}.r2.{h}"] = round(ours_sim, 4)
            row += [paper[j], round(ours_sim, 3)]
        row.append(round(_mean([e[h]["ours"].r2 for e in experiments]), 3))
        rows.append(row)
    for j, m in enumerate(PAPER_METHODS):
        figures[f"herb.{m}.r2_mean"] = round(_mean([figures[f"herb.{m}.r2.{h}"] for h in herbs]), 4)
        figures[f"herb.{m}.r2_paper_mean"] = round(_mean([PAPER_TABLE3[order.index(h)][j] for h in herbs]), 4)
    figures["herb.ours.r2_mean"] = round(_mean([e[h]["ours"].r2 for e in experiments for h in herbs]), 4)
    rows.append(["mean"] + [v for m in PAPER_METHODS for v in (figures[f"herb.{m}.r2_paper_mean"],
                                                               round(figures[f"herb.{m}.r2_mean"], 3))]
                + [round(figures["herb.ours.r2_mean"], 3)])
    print_table("Table 3: R² of the retrieval results (paper | this simulation; R² from the pan readings)",
                ["herb", "interp paper", "interp sim", "LSR paper", "LSR sim", "refine paper", "refine sim",
                 "ours sim"], rows)

    sim_s = 0.0
    t4 = {}
    jobs = [({h: experiments[i % len(experiments)][h][m] for h in herbs}, seed)
            for m in PAPER_METHODS for i, seed in enumerate(seeds4)]
    runs = iter(parallel_map(functools.partial(_table4_job, herbs=herbs, packets=packets), jobs))
    for m in PAPER_METHODS:
        err = {h: [] for h in herbs}
        cycles = {h: [] for h in herbs}
        times = []
        for _ in seeds4:
            res = next(runs)
            times.append(res["exec_time_s"])
            for h in herbs:
                err[h] += np.abs(res[h]["errors"]).tolist()
                cycles[h] += res[h]["cycles"]
        sim_s += sum(times)
        t4[m] = (err, cycles, times)
        figures[f"herb.{m}.avg_error_g"] = round(_mean([_mean(err[h]) for h in herbs]), 3)
        figures[f"herb.{m}.max_error_g"] = round(max(max(err[h]) for h in herbs), 3)
        figures[f"herb.{m}.avg_grasps"] = round(_mean([_mean(cycles[h]) for h in herbs]), 3)
        figures[f"herb.{m}.exec_time_s"] = round(_mean(times), 1)
        paper_err, paper_grasps, paper_time = PAPER_TABLE4[m]
        figures[f"herb.{m}.paper_avg_error_g"] = round(_mean([paper_err[order.index(h)] for h in herbs]), 3)
        figures[f"herb.{m}.paper_avg_grasps"] = round(_mean([paper_grasps[order.index(h)] for h in herbs]), 3)
        figures[f"herb.{m}.paper_exec_time_s"] = paper_time
        for h in herbs:
            figures[f"herb.{m}.avg_error_g.{h}"] = round(_mean(err[h]), 3)
            figures[f"herb.{m}.avg_grasps.{h}"] = round(_mean(cycles[h]), 3)
    for m in PAPER_METHODS:
        err, cycles, times = t4[m]
        paper_err, paper_grasps, paper_time = PAPER_TABLE4[m]
        rows = [[HERBS[h].name, paper_err[order.index(h)], round(_mean(err[h]), 2), paper_grasps[order.index(h)],
                 round(_mean(cycles[h]), 2)] for h in herbs]
        rows.append(["mean", round(_mean([paper_err[order.index(h)] for h in herbs]), 2),
                     figures[f"herb.{m}.avg_error_g"],
                     round(_mean([paper_grasps[order.index(h)] for h in herbs]), 2), figures[f"herb.{m}.avg_grasps"]])
        print_table(f"Table 4, {m}: {packets} packets, +-2 g, error = true grams in the packet - target "
                    f"(exec time paper {mmss(paper_time)}, sim {mmss(_mean(times))} device time)",
                    ["herb", "avg err paper", "avg err sim", "grasps paper", "grasps sim"], rows)

    # Pass/fail against the project's bands (meaningful on the full run; the smoke run is one herb).
    r2 = {m: figures[f"herb.{m}.r2_mean"] for m in PAPER_METHODS}
    figures["herb.pass.r2_order"] = int(r2["refinement"] > r2["least_squares"] > r2["interpolation"])
    figures["herb.pass.lsr_r2_above_0.8"] = int(r2["least_squares"] > 0.8)
    figures["herb.pass.refinement_r2_above_0.9"] = int(r2["refinement"] > 0.9)
    below = sum(figures.get(f"herb.interpolation.r2.{h}", 0) < figures.get(f"herb.least_squares.r2.{h}", 0)
                for h in herbs)
    figures["herb.interpolation_below_lsr_herbs"] = int(below)
    figures["herb.pass.avg_error_about_1g"] = int(all(0.5 <= figures[f"herb.{m}.avg_error_g"] <= 1.5
                                                      for m in PAPER_METHODS))
    figures["herb.pass.grasps_1.2_to_2"] = int(all(1.2 <= figures[f"herb.{m}.avg_grasps"] <= 2.0
                                                   for m in PAPER_METHODS))
    for m in PAPER_METHODS:
        paper_time = PAPER_TABLE4[m][2]
        figures[f"herb.pass.{m}.exec_time_15pct"] = int(
            abs(figures[f"herb.{m}.exec_time_s"] - paper_time) <= TIME_BAND * paper_time)
    figures["sim_time_s.table4_runs"] = round(sim_s, 1)
    figures["wall_time_s"] = round(time.perf_counter() - wall0, 1)
    print(f"\nsimulated device time of the Table 4 runs: {sim_s:.0f} s; wall time: {figures['wall_time_s']:.1f} s")
    return figures


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="one herb, one refinement iteration, two packets")
    args = parser.parse_args(argv)
    figures = run(args.smoke)
    path = write_results("calibration_herb", figures)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
