"""Herb-claw benchmark: Yi Guan Jian x 5 packets, the paper's iterative refinement against ours,
scored on the true grams that reached each packet (simulation ground truth, not the pan reading).

Both start from the same grasp-volume experiment (herb paper §3.1) on the same simulated cell and
dispense on identically seeded cells. The paper: refinement equation, Fig. 5 loop at +-2 g,
point-to-point moves. Ours: the adaptive width model (vision covariates, updated every grasp),
the Fig. 5 decisions at +-0.8 g with futile top-ups skipped, blended moves with the claw servo
moving during them, settling and pouring overlapped with the arm (see claw_cell_node/retrieval.py),
the next grasp's image taken on the way out of the drawer so the vision computes while the claw
places (dispense_tools/sim_claw_cell.py), and the arm waiting above that grasp's point while the pan
settles. Those last two (the claw servo moving during the moves, the arm waiting above the point)
took a grasp cycle from about 9.2 to 8.3 simulated s; on dispensing seeds apart from the
benchmark's (201-212, +-0.8 g) ours took 752 s an order instead of 831 s, at 0.385 g against
0.366 g average error and 1.90 against 2.02 grasps per packet (decisions differ with the pan
readings' timing, so the error and grasps moved within the seeds' scatter). A blended move out
of an open drawer crosses its wall before it comes down; that cost about 18 s of the saving.

Each packet ends once its pour has, as a goal of the claw cell node does (its result says what
the packet holds), and the benchmark runs that same sequence (retrieval.dispense_herb). The node
used to start the next packet's grasp only then, where this benchmark let it run beside the pour:
on seeds 101-110 the node's sequence took 14.7 simulated s per claw cycle, this benchmark's 13.0.
Now ours grasps the next packet's first portion while the pan pours (retrieval.prefetch), in the
node as here: 13.3 s per cycle, about 80 s less an order for the node than before and 0.4 s per
cycle more than the benchmark used to count. And after a herb's last packet the arm puts back
what the claw holds and closes the drawer while the pan pours: on seeds 101-112, 776 s an order
before that and 756 s after, at 1.94-1.95 grasps per packet and 0.39-0.40 g average error.
Tried and not kept: the excess the claw took back from a pan sent home while the pan pours, so
that the next packet's first portion is grasped meanwhile, instead of carried to that packet's
pan (Fig. 5): on the same seeds 755.9 s against 755.7 s, at 2.003 against 1.950 grasps and
0.386 against 0.393 g; the put-back discards the image taken ahead, and the grasp then waits.

A threshold sweep gives each side's error-versus-grasps curve; a fit of execution time against
grasps gives the time budget. Beside the per-herb errors, each side's error of whole packets: all
the herbs in a packet together against the packet's dose, which is what the patient gets.

The oracle is a bound, not an algorithm: our loop and motion with a width model that reads the
simulation's own expected grams at the scanned point (`OracleWidth`), so only the chance draw of
which pieces the jaws keep is left. What the oracle cannot reach at a given number of grasps, no
width model of what the cell observes can reach on this simulation. Beside ours' grasps the same
truth is noted (`TruthProbe`, read only), splitting the first grasp's scatter into the state of
the drawer at the grasp point that ours did not predict and the chance draw. Two more figures
say what a width model of what the cell observes can win: ours' error at as many grasps as the
refinement makes (interpolated on ours' sweep), and how much that state at one grasp tells of it
at the next grasp in the same drawer (a correlation; near zero means no history learns it).
Two more bounds tell ours one part of that state each (`PartialOracle`) and run it at ours'
threshold: the packing under the jaws (which no camera sees; the most a model of the grasp history
could learn of it) and what the pieces earlier grasps pushed aside take off a grasp (the most a
model of where the claw closed before could learn). What neither part wins, only the rest of the
state could: which pieces, of what mass, lie in the layer the jaws close on.

Ours' width model has no constant term (claw_cell_node/calibration.py): with one, fitted at the
40-115 mm of §3.1, it expected 0.6-1.0 g too much of a top-up under 30 mm, and light packets were
poured as futile. Without it, on dispensing seeds apart from the benchmark's (201-206), the worst
herb's average error went from 0.62 to 0.37-0.55 g at +-0.6-1.0 g. Tried and not kept (same
seeds, grasps per packet at +-0.6 g against 1.99 then): a Gaussian-process correction over the
grasp points (length 25-60 mm) 1.91-2.10; a looser prior or faster forgetting 1.96-2.18;
calibration grasps at 15-30 mm 1.91-1.96; the model carried over three earlier orders 2.06
(0.36 g against 0.42 g). Each moved the grasps by no more than the seeds' scatter. On seeds
201-204 at +-0.8 g (1.96 grasps as shipped), a Gaussian process on log(grams / model's grams)
over the grasp points (length 35-50 mm) gave 1.88-1.89; with it, grasping next to earlier grasps
(where it has learnt the packing) instead of away from them gave 1.94-2.11, as the rims of earlier
grasps add scatter of their own. By the simulation's truth at ours' grasps there, the packing at
the grasp point accounts for about 40 % of the variance of log(expected / aimed) and the
pieces that earlier grasps pushed aside under the jaws for much of the rest on some herbs.

Also tried and not kept: aiming grasps off-centre, the width sized for k x the missing grams (the
first grasp, or top-ups, apart) and removals asked for remove_gain x the excess. By the
simulation at +-0.8 g on seeds 201-212 (253 first grasps), grams got / grams aimed has median
1.03 on a first grasp with sd of its log 0.21 and little skew; top-ups median 0.94 (sd of log
0.60), removals 0.93. A miss is about as costly either side (a top-up lands within 0.82 g sd, a
removal 1.0 g), so moving where misses land cannot put more cycles inside the threshold:
k 0.88-1.08 and remove_gain 0.8-1.25 moved grasps per packet by at most 0.15 from 1.917 as
shipped (seed scatter about 0.09), none to fewer grasps at as low an error beyond that scatter at
+-0.8, 1.0 or 1.2 g, and k 0.88 stopped one run in 12 with a false EMPTY (three scant grasps). The best on
seeds 201-224 (k 0.94 on top-ups) gave 0.374 g and 1.844 grasps on the benchmark's seeds
against 0.432 g and 1.900 as shipped, within what three seeds scatter.

Nor does a wider choice of grasp region pay: among 12 or 30 near-densest regions instead of 5, or
with 10-20 % less fill accepted (grasp_finder.dense_rois), ours at +-0.8 g on seeds 201-236 made
1.925-1.958 grasps per packet against 1.910 as shipped (paired differences +0.015 to +0.048, each
within its standard error of 0.03-0.05) at 0.379-0.387 g against 0.372 g. The candidates did
spread wider (their centres 243-352 px apart against 224 px).

The §3.1 experiment is the calibration benchmark's, taken from its run when none of the code
it goes through has changed since (bench/calibration_herb.py, calibrate); the wall time then
leaves it out. Every run (side x threshold x seed) builds its own cell from its seed and its own copy of the
calibration's models, so the runs share both cores and the figures are those of a serial run.

    python -m bench.herb [--smoke]
"""
import argparse
import copy
import functools
import math
import time
from dataclasses import replace

import numpy as np

from bench.calibration_herb import PAPER_TABLE4, _mean, calibrate, dispensing_seeds, mmss, table4
from bench.common import parallel_map, print_table, write_results
from claw_cell_node.calibration import W_MAX_MM, W_MIN_MM, WidthModel, width_on_curve
from claw_cell_node.cell import OUR_MOTION, PAPER_MOTION
from claw_cell_node.retrieval import OURS, PAPER
from dispense_tools.sim_claw_cell import DRAWERS, grasp_point
from sim_hardware.herbs import HERBS, YI_GUAN_JIAN, Drawer

PHARMACIST_ERROR_G = (0.91, 0.91, 0.4, 0.93, 0.44, 0.98)  # herb paper Table 4, manual, average error
PHARMACIST_TIME_S = 9 * 60 + 27  # herb paper Table 4
TARGET_OURS_ERROR_G = 0.5  # project target: average error per herb
PAPER_SWEEP_G = (0.5, 1.0, 1.5, 2.0)
OURS_SWEEP_G = (0.6, 0.8, 1.0, 1.5, 2.0)
ORACLE_SWEEP_G = (0.6, 1.0)

SIDES = {
    # name: (model key in the calibration experiment, loop strategy, host motion)
    "paper_refinement": ("refinement", PAPER, PAPER_MOTION),
    "ours": ("ours", OURS, OUR_MOTION),
    # The paper's equation and decisions with our motion only: what the motion changes alone.
    "paper_with_our_motion": ("refinement", replace(PAPER, overlap=True), OUR_MOTION),
    # Simulation truth in our loop and motion: the bound (see OracleWidth).
    "oracle": ("oracle", OURS, OUR_MOTION),
    # Ours told one part of that truth (see PartialOracle): what learning that part could win at most.
    "ours_knowing_packing": ("packing", OURS, OUR_MOTION),
    "ours_knowing_pushed": ("pushed", OURS, OUR_MOTION),
}
PARTIAL_TRUTHS = {"packing": "the drawer's packing under the jaws",
                  "pushed": "which pieces earlier grasps pushed aside"}
PARTIAL_SIDES = tuple(side for side, (key, _, _) in SIDES.items() if key in PARTIAL_TRUTHS)
BOUNDS = ("oracle", *PARTIAL_SIDES)  # sides that read simulation truth
# The truth costs a pass over every piece of the drawer per width: a coarse grid.
ORACLE_WIDTHS_MM = np.arange(W_MIN_MM, W_MAX_MM + 1.0, 2.5)


def _grasp_point(features) -> tuple[float, float]:
    """Where the firmware closes the claw for a scanned point, to the 0.1 mm GRASP carries."""
    x, y = grasp_point(features["x_mm"], features["y_mm"])
    return round(x, 1), round(y, 1)


class OracleWidth(WidthModel):
    """Uses simulation truth, a bound and not an algorithm: at the scanned point, the width whose
    grams the simulation itself expects there (`Drawer.expected_grasp`, everything but the final
    chance draw). Before the scan (the ROI's size, and the loop's guess of the narrowest grasp's
    grams when it weighs a top-up) our calibrated model stands in, as for ours."""

    method = "oracle"

    def __init__(self, drawer: Drawer, model: WidthModel):
        super().__init__()
        self.drawer = drawer
        self.model = model  # our calibrated model, which stands in before the scan

    def fit(self, samples):
        return self

    def _curve(self, features) -> np.ndarray:
        """Expected grams at ORACLE_WIDTHS_MM at the scanned point, as the drawer is now."""
        point = _grasp_point(features)
        return np.array([self.drawer.expected_grasp(*point, w)[0] for w in ORACLE_WIDTHS_MM])

    def width_for(self, grams, features=None):
        if not features:
            return self.model.width_for(grams)
        return width_on_curve(ORACLE_WIDTHS_MM, self._curve(features), grams)

    def predict(self, width, features=None):
        if not features:
            return self.model.predict(width)
        return float(np.interp(width, ORACLE_WIDTHS_MM, self._curve(features)))

    def params(self):
        return {}


class PartialOracle(OracleWidth):
    """Ours told one part of the simulation's truth at the scanned point, a bound and not an
    algorithm: the oracle with ours' grams curve times what that part does to a grasp there, and
    ours updated with the grams divided by it (so that it learns only what it was not told).
    `truth` "packing": the local bulk density under the jaws (`Drawer.packing_over`), which no
    camera sees and a model of the grasp history could at best learn; "pushed": what the pieces
    earlier grasps pushed aside take off the grasp (`Drawer.expected_grasp` with and without
    them), which a model of where the claw closed before could at best learn."""

    method = "ours"

    def __init__(self, model: WidthModel, drawer: Drawer, truth: str):
        super().__init__(drawer, model)
        self.truth = truth
        self._told = None  # (width, factor) last given for a scanned point

    def _factor(self, point, width) -> float:
        if self.truth == "packing":
            return self.drawer.packing_over(*point, width)
        mean, _ = self.drawer.expected_grasp(*point, width)
        unpushed, _ = self.drawer.expected_grasp(*point, width, pushed=False)
        return mean / unpushed if unpushed > 0 else 1.0

    def _curve(self, features) -> np.ndarray:
        point = _grasp_point(features)
        factors = np.array([self._factor(point, w) for w in ORACLE_WIDTHS_MM])
        return self.model.predict(ORACLE_WIDTHS_MM, features) * factors

    def width_for(self, grams, features=None):
        width = super().width_for(grams, features)
        if features:
            self._told = (width, self._factor(_grasp_point(features), width))
        return width

    def update(self, sample):
        super().update(sample)
        told = self._told is not None and abs(self._told[0] - sample.width_mm) < 0.05
        factor = self._told[1] if told and self._told[1] > 0 else 1.0
        self.model.update(replace(sample, grams=sample.grams / factor))

    def params(self):
        return self.model.params()


class TruthProbe(WidthModel):
    """Ours as it is, with the simulation's truth noted beside each of its grasps (read only):
    for every grasp, (grams aimed at, grams that reached the pan, the simulation's expected grams
    at that width and point, the spread of the chance draw about them)."""

    method = "ours"

    def __init__(self, model: WidthModel, drawer: Drawer, world):
        super().__init__()
        self.model = model
        self.drawer = drawer
        self.world = world  # the claw firmware's ClawWorld: what each PLACE put on the pan
        self.noted: list[tuple[float, float, float, float]] = []
        self._pending = None  # the truth at the width last given for a scanned point, and PLACEs until then

    def fit(self, samples):
        return self

    def width_for(self, grams, features=None):
        width = self.model.width_for(grams, features)
        if features:
            self._pending = (self.drawer.expected_grasp(*_grasp_point(features), round(width, 1)),
                             self.world.placed[0])
        return width

    def predict(self, width, features=None):
        return self.model.predict(width, features)

    def update(self, sample):
        (mean, draw), places = self._pending
        n, grams = self.world.placed
        self.noted.append((sample.target_g, grams if n > places else 0.0, mean, draw))  # no PLACE: came up empty
        self.model.update(sample)

    def params(self):
        return self.model.params()


def _dispense_job(job, herbs, packets) -> dict:
    """One dispensing run for `parallel_map`: (side's model key, strategy, motion, the calibration's
    models, seed) -> each herb's |errors| and grasps per packet, the run's simulated time, and for
    ours the truth noted beside every grasp. The run builds its own cell from its seed and refines
    its own copy of the models, so it is the same run wherever and in whatever order it runs."""
    key, strategy, motion, calibrated, seed = job
    calibrated = copy.deepcopy(calibrated)
    models: dict = {}

    def width_models(cell):
        for h in herbs:
            drawer = cell.fw.drawer(DRAWERS[h])
            models[h] = (OracleWidth(drawer, calibrated[h]) if key == "oracle" else
                         PartialOracle(calibrated[h], drawer, key) if key in PARTIAL_TRUTHS else
                         TruthProbe(calibrated[h], drawer, cell.fw.world) if key == "ours" else calibrated[h])
        return models

    res = table4(width_models, seed, strategy, motion, herbs, packets)
    return {"err": {h: np.abs(res[h]["errors"]).tolist() for h in herbs},
            "packet_err": [sum(res[h]["errors"][p] for h in herbs) for p in range(packets)],
            "cycles": {h: res[h]["cycles"] for h in herbs}, "exec_time_s": res["exec_time_s"],
            "noted": {h: models[h].noted for h in herbs if isinstance(models[h], TruthProbe)}}


def _dispense_all(experiments, herbs, seeds, packets, configs: dict) -> dict:
    """Every config {name: (model key, strategy, motion)} on every seed, the runs on all cores;
    returns {name: that config's figures over the seeds}."""
    jobs = [(key, strategy, motion, {h: experiments[i % len(experiments)][h]
                                     ["ours" if key == "oracle" or key in PARTIAL_TRUTHS else key]
                                     for h in herbs}, seed)
            for key, strategy, motion in configs.values() for i, seed in enumerate(seeds)]
    runs = iter(parallel_map(functools.partial(_dispense_job, herbs=herbs, packets=packets), jobs))
    dose = {k: g for k, _, g in YI_GUAN_JIAN}
    out = {}
    for name in configs:
        done = [next(runs) for _ in seeds]
        err = {h: [e for r in done for e in r["err"][h]] for h in herbs}
        cycles = {h: [c for r in done for c in r["cycles"][h]] for h in herbs}
        times = [r["exec_time_s"] for r in done]
        # A packet's first grasp, made for the whole dose (nothing carried onto the pan before it).
        first = {h: [n for r in done for n in r["noted"].get(h, []) if n[0] == dose[h]] for h in herbs}
        # Every grasp in the order it was made, one list per drawer opening (run and herb).
        sequences = [r["noted"][h] for r in done for h in herbs if r["noted"].get(h)]
        packet_err = np.abs([e for r in done for e in r["packet_err"]])
        out[name] = {"err": err, "cycles": cycles, "times": times, "first": first, "sequences": sequences,
                     "packet_mean_error_g": float(np.mean(packet_err)), "packet_max_error_g": float(np.max(packet_err)),
                     "avg_error_g": _mean([_mean(err[h]) for h in herbs]),
                     "max_error_g": max(max(err[h]) for h in herbs),
                     "avg_grasps": _mean([_mean(cycles[h]) for h in herbs]),
                     "exec_time_s": _mean(times)}
    return out


def run(smoke: bool = False) -> dict:
    wall0 = time.perf_counter()
    experiments, herbs = calibrate(smoke)
    seeds = dispensing_seeds(smoke)
    packets = 2 if smoke else 5
    order = [k for k, _, _ in YI_GUAN_JIAN]
    figures: dict = {"smoke": int(smoke), "runs": len(seeds), "packets": packets, "herbs": len(herbs)}

    sweeps = {side: (thresholds[1:2] if smoke else thresholds) for side, thresholds in
              (("paper_refinement", PAPER_SWEEP_G), ("ours", OURS_SWEEP_G), ("oracle", ORACLE_SWEEP_G))}
    sweeps.update({side: (OURS.threshold_g,) for side in PARTIAL_SIDES})
    sides = ("paper_refinement", "ours", "paper_with_our_motion")
    # A side's own threshold is also a point of its sweep: run once, the same run.
    configs = {}
    for side, thresholds in [(s, (SIDES[s][1].threshold_g,)) for s in sides] + list(sweeps.items()):
        key, strategy, motion = SIDES[side]
        configs.update({(side, thr): (key, replace(strategy, threshold_g=thr), motion) for thr in thresholds})
    results = _dispense_all(experiments, herbs, seeds, packets, configs)
    sim_s = sum(sum(r["times"]) for r in results.values())

    for side in sides:
        r = results[side] = results[(side, SIDES[side][1].threshold_g)]
        for name in ("avg_error_g", "max_error_g", "avg_grasps", "exec_time_s"):
            figures[f"{side}.{name}"] = round(r[name], 3)
        for h in herbs:
            figures[f"{side}.avg_error_g.{h}"] = round(_mean(r["err"][h]), 3)
            figures[f"{side}.avg_grasps.{h}"] = round(_mean(r["cycles"][h]), 3)
    paper_err, paper_grasps, paper_time = PAPER_TABLE4["refinement"]
    rows = [[HERBS[h].name, PHARMACIST_ERROR_G[order.index(h)], paper_err[order.index(h)],
             round(_mean(results["paper_refinement"]["err"][h]), 2), round(_mean(results["ours"]["err"][h]), 2),
             paper_grasps[order.index(h)], round(_mean(results["paper_refinement"]["cycles"][h]), 2),
             round(_mean(results["ours"]["cycles"][h]), 2)] for h in herbs]
    rows.append(["mean", round(_mean([PHARMACIST_ERROR_G[order.index(h)] for h in herbs]), 2),
                 round(_mean([paper_err[order.index(h)] for h in herbs]), 2),
                 round(results["paper_refinement"]["avg_error_g"], 2), round(results["ours"]["avg_error_g"], 2),
                 round(_mean([paper_grasps[order.index(h)] for h in herbs]), 2),
                 round(results["paper_refinement"]["avg_grasps"], 2), round(results["ours"]["avg_grasps"], 2)])
    print_table(f"Yi Guan Jian x {packets}: average |true grams - target| and grasps per packet "
                f"({len(seeds)} seeded runs)",
                ["herb", "pharmacist", "paper refine (paper)", "paper refine (sim)", "ours (sim)",
                 "grasps (paper)", "grasps refine (sim)", "grasps ours (sim)"], rows)
    print_table("Execution time of the order, simulated device seconds",
                ["", "pharmacist (paper)", "refinement (paper)", "refinement (sim)", "paper + our motion (sim)",
                 "ours (sim)"],
                [["time", mmss(PHARMACIST_TIME_S), mmss(paper_time), mmss(results["paper_refinement"]["exec_time_s"]),
                  mmss(results["paper_with_our_motion"]["exec_time_s"]), mmss(results["ours"]["exec_time_s"])]])

    # What the patient gets: a packet's grams of all the herbs together against the packet's dose.
    packet_dose = sum(g for k, _, g in YI_GUAN_JIAN if k in herbs)
    rows = []
    for side in sides:
        r = results[side]
        figures[f"{side}.packet.mean_abs_error_g"] = round(r["packet_mean_error_g"], 3)
        figures[f"{side}.packet.max_abs_error_g"] = round(r["packet_max_error_g"], 3)
        figures[f"{side}.packet.max_abs_error_pct"] = round(100 * r["packet_max_error_g"] / packet_dose, 2)
        rows.append([side, round(r["packet_mean_error_g"], 2), round(r["packet_max_error_g"], 2),
                     f"{100 * r['packet_max_error_g'] / packet_dose:.1f} %"])
    print_table(f"Whole packets ({packet_dose:.2f} g of {len(herbs)} herb{'s' * (len(herbs) != 1)} each): "
                f"|true grams - dose|, "
                f"{len(seeds)} runs x {packets} packets", ["side", "mean g", "max g", "max of dose"], rows)

    # What the first grasp's scatter is made of: the simulation's state at the grasp point, which
    # ours did not predict, and the chance draw of which pieces the jaws keep, which nothing can.
    rows = []
    first = results["ours"]["first"]
    for h in (*herbs, "all"):
        noted = np.array([n for k in herbs for n in first[k]] if h == "all" else first[h]).reshape(-1, 4)
        aim, got, mean, draw = noted.T
        parts = {"rms_error_g": np.sqrt(np.mean((got - aim) ** 2)), "state_g": np.sqrt(np.mean((mean - aim) ** 2)),
                 "draw_g": np.sqrt(np.mean(draw ** 2))}
        for name, value in parts.items():
            figures[f"ours.first_grasp.{name}.{h}"] = round(float(value), 3)
        rows.append([HERBS[h].name if h in HERBS else h, len(aim), *(round(float(v), 2) for v in parts.values()),
                     round(float(parts["draw_g"] ** 2 / parts["rms_error_g"] ** 2), 2)])
    print_table("Ours' first grasp of each packet: rms of (grams - dose) and its parts, from simulation truth "
                "at each grasp", ["herb", "grasps", "rms error g", "sim state ours missed g", "chance draw g",
                                  "draw share of variance"], rows)

    # Is that state learnable from the grasps before it? Its share of each grasp (log of the
    # simulation's expected grams over the grams aimed at), next grasp against last, in a drawer.
    pairs = []
    for seq in results["ours"]["sequences"]:
        state = [math.log(mean / aim) if aim >= 1.0 and mean > 0 else None for aim, _, mean, _ in seq]
        pairs += [(a, b) for a, b in zip(state, state[1:]) if a is not None and b is not None]
    if len(pairs) > 2:
        corr = float(np.corrcoef(np.array(pairs).T)[0, 1])
        figures["ours.state_g.next_grasp_correlation"] = round(corr, 3)
        figures["ours.state_g.next_grasp_pairs"] = len(pairs)
        print(f"\nThe state ours missed, one grasp against the next in the same drawer: correlation {corr:.2f} "
              f"over {len(pairs)} pairs (what the cell learns from a grasp says that much about the next).")

    # Error against grasps: each side's threshold sweep, the bound's beside them.
    curve_rows = []
    fit = {}
    for side, thresholds in sweeps.items():
        points = []
        for thr in thresholds:
            r = results[(side, thr)]
            worst_herb = max(_mean(r["err"][h]) for h in herbs)
            points.append((thr, r["avg_error_g"], r["avg_grasps"], r["exec_time_s"], worst_herb))
            tag = f"{side}.thr_{thr:g}" if side in BOUNDS else f"sweep.{side}.thr_{thr:g}"
            figures[f"{tag}.avg_error_g"] = round(r["avg_error_g"], 3)
            figures[f"{tag}.worst_herb_error_g"] = round(worst_herb, 3)
            figures[f"{tag}.avg_grasps"] = round(r["avg_grasps"], 3)
            figures[f"{tag}.exec_time_s"] = round(r["exec_time_s"], 1)
            curve_rows.append([side + (" (simulation truth)" if side in BOUNDS else ""), thr,
                               round(r["avg_error_g"], 3), round(worst_herb, 3), round(r["avg_grasps"], 3),
                               mmss(r["exec_time_s"])])
        fit[side] = points
    # Ours' error where its sweep makes as many grasps as the paper's refinement at its own +-2 g.
    budget = figures["paper_refinement.avg_grasps"]
    curve = sorted((p[2], p[1]) for p in fit["ours"])
    if len(curve) > 1 and curve[0][0] <= budget <= curve[-1][0]:
        at = float(np.interp(budget, *zip(*curve)))
        figures["ours.error_at_paper_grasps_g"] = round(at, 3)
        curve_rows.append([f"ours at the refinement's {budget:.3f} grasps (interpolated)", "", round(at, 3), "",
                           round(budget, 3), ""])
    print_table("Error versus grasps (threshold sweep; the oracles read simulation truth: bounds, not algorithms)",
                ["side", "threshold g", "avg error g", "worst herb g", "avg grasps", "sim time"], curve_rows)
    # The target (every herb <= 0.5 g within the paper's grasps) is reachable on this simulation
    # only if the oracle reaches it, and by a model of what the cell observes only as far as the
    # state ours missed above is observable.
    reach = [p for p in fit["oracle"] if p[4] <= TARGET_OURS_ERROR_G and p[2] <= budget]
    figures["oracle.pass.target_reachable"] = int(bool(reach))
    print("oracle (simulation truth, a bound): " + (
        f"every herb <= {TARGET_OURS_ERROR_G} g within {budget:.3f} grasps at threshold {reach[-1][0]:g} g "
        f"({reach[-1][1]:.3f} g avg, {reach[-1][2]:.3f} grasps, {mmss(reach[-1][3])})" if reach else
        f"no threshold reaches every herb <= {TARGET_OURS_ERROR_G} g within {budget:.3f} grasps: the target "
        f"is out of reach on this simulation"))

    # What a model could win by learning one part of that state: ours told it, at ours' threshold.
    for side in PARTIAL_SIDES:
        _, avg_error, grasps, _, worst = fit[side][0]
        print(f"ours told {PARTIAL_TRUTHS[SIDES[side][0]]} (simulation truth, a bound): {avg_error:.3f} g avg, "
              f"worst herb {worst:.3f} g, {grasps:.3f} grasps per packet, against ours' {figures['ours.avg_grasps']:.3f}")

    # Time budget: exec time ~ fixed + per-grasp x (grasps per packet x herb-packets), fitted on ours' sweep
    # (ours' own threshold is one of its points, the same run).
    herb_packets = len(herbs) * packets
    pts = fit["ours"]
    g = np.array([p[2] for p in pts]) * herb_packets
    t = np.array([p[3] for p in pts])
    if np.ptp(g) > 0:
        per_grasp, fixed = np.polyfit(g, t, 1)
        one_grasp = fixed + per_grasp * herb_packets
        figures["time_budget.ours.fixed_s"] = round(float(fixed), 1)
        figures["time_budget.ours.per_grasp_s"] = round(float(per_grasp), 2)
        figures["time_budget.ours.one_grasp_per_packet_s"] = round(float(one_grasp), 1)
        print(f"\nTime budget of our motion (fit over the sweep): {fixed:.0f} s fixed (drawers, travel, pours not "
              f"hidden) + {per_grasp:.1f} s per grasp cycle; one grasp per herb-packet would take {mmss(one_grasp)} "
              f"against the pharmacist's {mmss(PHARMACIST_TIME_S)}.")
    scale = herb_packets / 30  # the paper's order is 30 herb-packets
    figures["ours.pass.error_le_0.5g_each_herb"] = int(all(figures[f"ours.avg_error_g.{h}"] <= TARGET_OURS_ERROR_G
                                                          for h in herbs))
    figures["ours.pass.grasps_le_paper_refinement"] = int(figures["ours.avg_grasps"]
                                                          <= figures["paper_refinement.avg_grasps"])
    figures["ours.pass.time_le_pharmacist"] = int(figures["ours.exec_time_s"] <= PHARMACIST_TIME_S * scale)
    figures["ours.pass.beats_paper_error"] = int(figures["ours.avg_error_g"] < figures["paper_refinement.avg_error_g"])
    figures["paper.refinement.exec_time_s"] = paper_time
    figures["pharmacist.exec_time_s"] = PHARMACIST_TIME_S
    figures["sim_time_s.all_runs"] = round(sim_s, 1)
    figures["wall_time_s"] = round(time.perf_counter() - wall0, 1)
    print(f"\nsimulated device time of all dispensing runs: {sim_s:.0f} s; wall time: {figures['wall_time_s']:.1f} s")
    return figures


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="one herb, two packets, one sweep point")
    args = parser.parse_args(argv)
    figures = run(args.smoke)
    print(f"wrote {write_results('herb', figures)}")


if __name__ == "__main__":
    main()
