"""Herb-claw calibration benchmark: the paper's three claw-width methods on the simulated cell.

Table 3: the grasp-volume experiment of herb paper §3.1 per herb (database at 40-115 mm, then
each method's widths for 5-15 g, R² of the results). Table 4: five packets of Yi Guan Jian with
each method's equation and the Fig. 5 loop at +-2 g: average error against the true grams in each
packet, average grasps, and the execution time in simulated device seconds.

    python -m bench.calibration_herb [--smoke]

Table 3's order, measured over seeds 1-16 (the benchmark runs 1-12), each herb on a cell of
its own (table3). Interpolation between single database grasps carries each point's scatter into
every width it gives, and extrapolates the 40-55 mm segment below 40 mm. The paper's line (eq. 2)
regresses the width on the grams, whose own scatter flattens it, so its results spread less than
their targets (chinaberry, seeds 1-8: +0.7 g at 5 g, -1.3 g at 15 g); on wolfberry, whose
grams-width curve bends (sim_hardware/herbs.py, arc_fill), it also misses both ends. The means
are 0.82 / 0.87 / 0.93 (interpolation / least squares / refinement) against the paper's 0.75 /
0.86 / 0.94, and interpolation is lowest on five of the six herbs' means, all but wolfberry, as
in the paper: clearly on lilyturf, glehnia and angelica, barely on rehmannia and chinaberry. It
trails least squares by less than in the paper (0.045 on the mean against 0.104; a seed's
six-herb gap has a standard deviation of 0.15, so the paper's lies 1.6 standard errors from
ours), and single runs vary: interpolation is lowest on 50 of the 96 herb runs, on 1 to 5
herbs of a seed, on 2 to 5 of a pair of seeds (4 on the benchmark's, angelica tying), and the
order of the means holds on 10 of the 16 seeds. The paper's table is one such run.
Interpolation's mean is pulled down by single runs whose database is not monotone (a wider grasp
that took less): between such points eq. 1 asks for absurd widths, as the paper's Fig. 11(b)
shows its results scattered with "no fixed trend". Tried and not kept: grasps 15 % deeper
(sink_mm, 7-9 g at 40 mm), so that more of 5-15 g lies below the database; interpolation was
lowest on 59 of 80 herb runs of the five other herbs against 50 of 80 (seeds 1-16), a difference
of 1.6 standard errors, while refinement fell from 0.92 to 0.91 on them.

Table 4 against Table 3: the paper's own figures need more scatter when dispensing than when
calibrating (refinement's R² of 0.94 is about 0.8 g at 5-15 g, under which +-2 g would take about
1.01 grasps per packet, not 1.30). The calibration grasps meet a raked drawer; the dispensing ones
a drawer as filled and handled, whose packing varies from place to place (sim_hardware/herbs.py,
PACKING_SIGMA): the grams of a fixed-depth grasp follow it, and the densest-ROI scan (§2.4) leans
towards the tighter-packed places. Raked drawers are evenly packed and the packing field draws from
a generator of its own, so Table 3 is unchanged to the last digit; Table 4 went from 1.16 / 1.21 /
1.19 grasps and 979 / 1011 / 990 s to 1.46 / 1.42 / 1.38 grasps and 1098 / 1086 / 1063 s (with the
drawers and turntable as they are now, over twelve experiments and six dispensing seeds, 1.51 /
1.37 / 1.46 grasps and 1129 / 1044 / 1085 s, against the paper's 1.57 / 1.53 / 1.30 and 1238 /
1211 / 1081 s). Tip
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
from claw_cell_node.cell import PAPER_MOTION, Motion
from claw_cell_node.retrieval import PAPER, Strategy, dispense_herb
from dispense_tools.sim_claw_cell import DRAWERS, PAPER_METHODS, PAPER_TABLE3, make_cell, table3
from sim_hardware.herbs import HERBS, YI_GUAN_JIAN

# Herb paper Table 4: average error (g) per herb, average grasps per herb, execution time (s).
PAPER_TABLE4 = {
    "interpolation": ((0.92, 1.12, 1.2, 1.16, 1.08, 1.06), (1.6, 1.6, 1.6, 1.4, 2.0, 1.2), 20 * 60 + 38),
    "least_squares": ((1.5, 1.46, 1.04, 1.0, 1.18, 0.74), (1.8, 1.4, 1.4, 1.4, 1.8, 1.4), 20 * 60 + 11),
    "refinement": ((0.64, 0.9, 0.94, 0.72, 1.14, 0.72), (1.2, 1.2, 1.4, 1.2, 1.6, 1.2), 18 * 60 + 1),
}
PACKETS = 5  # herb paper §3.2: five packets of Yi Guan Jian
TIME_BAND = 0.15  # project target: execution times within +-15 % of Table 4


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
# since: the key hashes every source file of the packages the experiment goes through (of the
# tools, only the in-process cell: the launcher or the CLI changing does not touch it).
CACHE = RESULTS / "cache"
ROOT = pathlib.Path(__file__).resolve().parents[1]
CACHED_SOURCES = ("bench", "claw_cell_node", "dispense_common", "dispense_tools/sim_claw_cell.py", "sim_hardware",
                  "vision_node")


def _code_key(smoke: bool) -> str:
    h = hashlib.sha256(f"smoke={smoke} numpy={np.__version__} opencv={cv2.__version__}".encode())
    for source in (ROOT / name for name in CACHED_SOURCES):
        for path in [source] if source.is_file() else sorted(source.rglob("*.py")):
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
    seeds = (1,) if smoke else tuple(range(1, 13))
    iterations = 1 if smoke else cal.PAPER_ITERATIONS
    out = parallel_map(functools.partial(table3, herbs=herbs, iterations=iterations), seeds), herbs
    CACHE.mkdir(parents=True, exist_ok=True)
    for old in CACHE.glob("calibration_herb-*.pkl"):
        old.unlink(missing_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(pickle.dumps(out))
    tmp.replace(path)
    return out


def truth_r2(experiment: dict) -> dict[str, float]:
    """Each method's R² of one herb's §3.1 experiment on the grams that reached the pan
    (simulation truth), for the retrieval round whose R² on the pan readings the method reports.
    The experiment's `truths` follow its grasps in the order grasp_volume_experiment made them:
    the database, interpolation's and least squares' results, refinement's rounds, ours'."""
    truths = experiment["truths"]

    def on_truth(results, start):
        return cal.r_squared([s.target_g for s in results], truths[start:start + len(results)])

    at = len(experiment["database"])
    out = {}
    for m in ("interpolation", "least_squares"):
        out[m] = on_truth(experiment[f"{m}.results"], at)
        at += len(experiment[f"{m}.results"])
    # Algorithm 1 reports the R² of its last iteration's first round, or of its second when it
    # kept that round's equation.
    rounds, k = experiment["refinement"].rounds, len(experiment["ours.results"])
    last_r1, last_r2 = rounds[-2 * k:-k], rounds[-k:]
    kept = cal.r_squared([s.target_g for s in last_r2], [s.grams for s in last_r2]) == experiment["refinement"].r2
    out["refinement"] = on_truth(last_r2 if kept else last_r1, at + len(rounds) - (k if kept else 2 * k))
    out["ours"] = on_truth(experiment["ours.results"], at + len(rounds))
    return out


def dispensing_seeds(smoke: bool) -> tuple[int, ...]:
    """The dispensing runs' seeds: six, and twelve §3.1 experiments (calibrate), the runs taking
    their calibration from the first six. With three and two, a change that only moved the
    simulation's random draws along (the turntable's timing of a pour) took ours' worst herb in
    bench.herb from 0.48 to 0.51 g and its grasps per packet from 1.80 to 1.86, across the target;
    and Table 3's order of interpolation and least squares flips between samples of a few
    experiments (R² means over experiments 1-2: 0.834 / 0.849, 1-4: 0.833 / 0.824, 1-8: 0.844 /
    0.850, 1-12: 0.788 / 0.857)."""
    return (101,) if smoke else tuple(range(101, 107))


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
    print_table("Table 3: R² of the retrieval results (paper | this simulation; R² from the pan readings, as the "
                "paper's)", ["herb", "interp paper", "interp sim", "LSR paper", "LSR sim", "refine paper", "refine sim",
                             "ours sim"], rows)
    # The same rounds scored on the true grams: the pan reads in 0.1 g steps, and a piece may
    # fall from the claw after the reading.
    on_truth = {h: [truth_r2(e[h]) for e in experiments] for h in herbs}
    rows = []
    for h in herbs:
        for m in (*PAPER_METHODS, "ours"):
            figures[f"herb.{m}.r2_truth.{h}"] = round(_mean([t[m] for t in on_truth[h]]), 4)
        rows.append([HERBS[h].name] + [round(figures[f"herb.{m}.r2_truth.{h}"], 3) for m in (*PAPER_METHODS, "ours")])
    for m in (*PAPER_METHODS, "ours"):
        figures[f"herb.{m}.r2_truth_mean"] = round(_mean([figures[f"herb.{m}.r2_truth.{h}"] for h in herbs]), 4)
    rows.append(["mean"] + [round(figures[f"herb.{m}.r2_truth_mean"], 3) for m in (*PAPER_METHODS, "ours")])
    print_table("Table 3 on the grams that reached the pan (simulation truth), the same retrieval rounds",
                ["herb", "interp sim", "LSR sim", "refine sim", "ours sim"], rows)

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
    figures["calibration_herb.sim_s.table4_runs"] = round(sim_s, 1)
    figures["calibration_herb.wall_s"] = round(time.perf_counter() - wall0, 1)
    print(f"\nherb calibration: simulated device time of the Table 4 runs: {sim_s:.0f} s; "
          f"wall time: {figures['calibration_herb.wall_s']:.1f} s")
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
