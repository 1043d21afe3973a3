"""Powder dosing accuracy and speed: the paper's constant-speed controller against ours, both on
the simulated cell, scored against ground truth (the true grams each dose put into the bowl).

    python -m bench.powder [--smoke] [--seeds 11,0,1,2]

Each dose is the paper's whole cycle (§3, Fig. 31): guide to the gallipot, extend, tare,
discharge, retract, back to A, extend, pour into the bowl on the lift, retract. The paper's
controller runs as the paper did (100 Hz, HX711 at 10 SPS); ours runs coarse/fine at the HX711's
80 SPS with the in-flight learner starting cold for every powder, and every dose counts.
Effective discharge rate = true grams / DOSE time, the time including fine feeding, the
stable-reading gate and top-ups (simulated seconds). With several --seeds each seed is a whole
run (powder k uses seed + k) and the totals pool all of them; per seed figures are kept apart.

Every dose of ours more than MAX_G off is listed with what the simulation's truth says about it:
how much landed after the controller's last motor step and after it declared the dose done, and
the largest clump that landed from a second before the fine feed stopped. Beside the max the
table prints, per powder, the floor that clumps put under it (clump_floor), and beside the rate
the most any controller could discharge per second on that powder (rate_bound).

The goals (issue #4) are held per powder as well as pooled, since the pooled rate can pass on
one free-flowing powder alone: per powder mean and max |error|, and a discharge rate of at least
twice what the paper's algorithm reaches on that powder in the same run (ours.<powder>.*.pass).

Tried on the reference powder and not kept (seeds 11, 0, 1, 2; as shipped 0.381 g/s, mean 0.018 g,
max 0.099 g): a fine feed at 50 Hz instead of 25, 0.425 g/s at max 0.18 g, and with a 0.10 g
fine margin instead of 0.15, 0.443 g/s at max 0.22 g; a 0.08 g margin alone, 0.413 g/s at max
0.24 g; top-ups only when more than 0.05 g short, 0.384 g/s at max 0.15 g; a learned share of the
coarse in-flight estimate (landing rate x transit overstates it by about 17 % as the stream slows,
so the fine feed spends 4-5 s making up the cut's margin), 0.389 g/s at max 0.099 g but granule's
max 0.11 -> 0.16 g. The fine stream's own in-flight scatter is what the max error pays for speed.
Nor is the estimate at the cut what holds the rate back: with the simulation's own in-flight mass
in its place (a bound for any estimate), 0.399 g/s at max 0.155 g, and with a 100 Hz stage
between coarse and fine switched on that same truth, 0.387-0.396 g/s at max 0.16-0.18 g. The
fine feed's 0.15 g at about 0.045 g/s, the wait for the coarse stream to land and the pipe's
slide after the stop are what each dose pays beyond the one-cut bound. Letting the fine feed
stop while the coarse stream is still landing, when the reading plus what the pipe would still
let through reaches the target (so that a 50 Hz fine stream need not overshoot there): 0.429 g/s
at max 0.22 g on the reference powder, and at 25 Hz granule's max rose to 0.29 g with 1.3
top-ups a dose, since the coarse powder the pipe keeps after such a stop comes out with the top-up.

Also tried and not kept (seeds 11, 0, 1, 2): declaring a dose done at the fine feed's stop when
the fitted reading there is within 0.04 g of the target, the firmware then waiting out the
pipe's slide before its final reading: reference 0.395 g/s at max 0.067 g, granule 0.858 g/s,
fine_extract 0.279 g/s (0.381, 0.832, 0.270 as shipped), and 0.408 g/s on the reference powder
when stops during the coarse stream's landing commit too (granule's max 0.153 g). Most of what
it wins is the wait for the slide, which the dose still spends before its reading is final, so
the cell's cycle gains a fraction of what the counted time does; the rate counted here is meant
to be the cycle's.

Also tried and not kept: a controller with no fine feed. It counts the steps it has made and
predicts what is in flight from a per-dose fit of the landed grams against the steps of one lead
earlier. The fit uses the bed's slow-down curve, learned per powder, and the lead, read off the
bend after each cut. It cuts at the target less a learned spread of that prediction. It then
creeps at 12.5 Hz so the pipe keeps sliding and the cut stream lands in full, and makes up any
shortfall above 0.07 g with a 400 Hz burst of counted steps. It is faster, but its tail is worse
than shipped:
- Reference, seeds 11, 0, 1, 2: 0.444 g/s, mean 0.044 g, max 0.127 g, 3 of 72 doses over 0.10 g.
- Granule, same seeds: 0.979 g/s, mean 0.044 g, max 0.105 g.
- Reference, seeds 0-6 and 11, with the lead from the whole landing curve: 0.465 g/s, mean 0.032 g,
  max 0.133 g, 2 of 144 over. The shipped controller on those 144 doses: 0.382 g/s, mean 0.020 g,
  max 0.193 g, 1 over.
Two things put doses over. A burst's 0.1-0.2 g is fed blind: its stream lands a lead later, but a
wall layer that breaks during it lands at once. And the prediction at the cut scatters 0.06-0.08 g
once learned, where the sim's own in-flight mass scatters about 0.04 g from dose to dose.

Also tried and not kept: the shipped controller with a counted 400 Hz burst in place of the fine
feed's slow make-up once the coarse stream has landed. When the fitted reading was more than a
threshold short, the burst was sized by the coarse run's landed grams per step, for the
shortfall less a reserve and less the fine stream still in flight; the fine feed then went on as
shipped. Reference powder:
- Threshold 0.10 g, reserve 0.05 g: 0.411 g/s at max 0.18 g, 4 of 72 doses over 0.10 g (seeds
  11, 0, 1, 2), and 0.404 g/s at max 0.176 g, 5 over, on seeds 3-6. The shipped controller on
  seeds 3-6: 0.383 g/s at max 0.193 g, 1 over.
- Threshold 0.25 g, reserve 0.10-0.15 g: 0.392-0.400 g/s at max 0.12-0.14 g.
The blind burst's scatter is what the rate costs again.

Also tried and not kept: keeping the pipe sliding after the fine feed's stop (the element creeping
at 2 Hz, so that what is in flight lands in full instead of a random part of it), and with it a
make-up at 100 Hz, stopped by the steps counted in flight times grams per step learned per powder:
- Creep alone, fine feed at 25 Hz: 0.391-0.395 g/s at max 0.150-0.166 g, 3-4 of 72 doses over
  0.10 g (seeds 11, 0, 1, 2); at 50 Hz, 0.436 g/s at max 0.28-0.35 g, 10-11 over.
- The 100 Hz make-up, fine_g 0.15: 0.402-0.409 g/s with 5-10 of 144 doses over (seeds 0-6 and 11);
  fine_g 0.30: none over (max 0.097 g) but 0.368-0.379 g/s at 0.8 top-ups a dose. The shipped
  controller on those 144 doses: 0.382 g/s, 1 over.
The shipped controller learns a lead (the bend after the cut) of 1.9 s on average against the pipe's
1.7 s, so at a cut made on a measured landing rate its in-flight estimate is 0.15 g high (sd 0.14 g
against the sim's truth): a margin it does not name. The make-up's shorter fine phase learned 1.65 s,
unbiased (sd 0.09 g), so the margin had to be named instead, and waiting for a sliding pipe to land
in full (its transit, then the gate) costs about what the faster make-up saves.
"""
import argparse
import inspect
import math
import time

import numpy as np

from bench.common import parallel_map, print_table, write_results
from dispense_common.device import SimBackend
from shelf_weigher_node.discharge import CoarseFine, InflightLearner
from sim_hardware.powder import GEOMETRY, POWDERS
from sim_hardware.powder_cell import PowderCell

TARGETS_G = (3.0, 5.0, 10.0, 15.0, 18.0, 21.0)  # powder paper §3.1
PAPER = {"mean_abs_error_g": 0.17, "discharge_g_per_s": 0.22}  # §3.1 and Table 7
GOALS = {"mean_abs_error_g": 0.05, "max_abs_error_g": 0.10, "discharge_g_per_s": 0.44}
SPEEDUP_GOAL = 2.0  # issue #4: at least twice the paper's effective discharge rate, per powder too
MAX_G = GOALS["max_abs_error_g"]
ALGORITHMS = ("paper_algorithm", "ours")


def clump_floor(powder: str, doses: int) -> dict:
    """What the sim's stated clump parameters (sim_hardware.powder) alone force on the max error.

    The wall layer grows by stick/(1 - stick) g per g that lands and breaks off at a threshold
    drawn from an exponential with mean clump_g; it is invisible to the load cell until it falls,
    and it falls, all at once, only while the element turns. Thresholds being memoryless, the
    layer present at any moment is itself exponential with mean clump_g, and the chance that it
    breaks while the next x g is fed is 1 - exp(-k x / clump_g) whatever the feed rate. A dose
    that is to end within MAX_G of the target must feed the stretch from 2 MAX_G to MAX_G short;
    a layer over 3 MAX_G breaking there overshoots by more than MAX_G. So no controller does
    better, per dose, than p_dose_floor = P(break in that stretch) x P(layer > 3 MAX_G)."""
    p = POWDERS[powder]
    if p.clump_g <= 0:
        return {"clump_mean_g": 0.0, "p_clump_over_max": 0.0, "p_break_per_max_g": 0.0,
                "p_dose_floor": 0.0, "p_run_floor": 0.0}
    k = p.stick_fraction / (1.0 - p.stick_fraction)
    p_break = 1.0 - math.exp(-k * MAX_G / p.clump_g)
    p_dose = p_break * math.exp(-3.0 * MAX_G / p.clump_g)
    return {"clump_mean_g": p.clump_g, "p_clump_over_max": math.exp(-MAX_G / p.clump_g),
            "p_break_per_max_g": p_break, "p_dose_floor": p_dose, "p_run_floor": 1.0 - (1.0 - p_dose) ** doses}


def rate_bound(powder: str, targets=TARGETS_G,
               gate_s: float = inspect.signature(CoarseFine).parameters["window_s"].default) -> dict:
    """The most any controller can discharge per second on this powder, from the sim's stated
    constants (sim_hardware.powder), as Table 7 averages it over the targets.

    The element turns at the step rate that releases the most grams per second (the motor's
    limit, pockets filling less at speed included) from the dose's start, where coupling has
    loosened the bed, and stops on exactly the target's last gram; that gram lands pipe_s +
    fall_s later, and a reading must then be seen stable for one gate window (CoarseFine's
    default window_s). oracle_g_per_s is that; one_cut_g_per_s is a coarse/fine controller whose
    single cut is exact and whose fine feed adds nothing, but which must watch the coarse stream
    land before its stop and the pipe's slide after it (twice the transit instead of one gate)."""
    p, g = POWDERS[powder], GEOMETRY
    pocket_g = g.element_area_mm2 / 1000.0 * g.swept_mm_per_tooth * p.bulk_density_g_cm3
    hz = max(np.linspace(10.0, g.max_step_hz, 80), key=lambda f: f * g.fill(p, f))
    teeth_per_s = hz / g.steps_per_tooth
    fresh = pocket_g * g.fill(p, hz) * teeth_per_s
    tau = p.slowdown_teeth / teeth_per_s

    def released(t):  # grams released in t s of turning (the slow-down of GallipotBase._draw_tooth)
        return fresh * (p.slowdown_floor * t + (1.0 - p.slowdown_floor) * tau * (1.0 - math.exp(-t / tau)))

    def time_to(m):
        lo, hi = 0.0, 1000.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if released(mid) < m else (lo, mid)
        return hi
    transit = p.pipe_s + g.fall_s
    return {"step_hz": float(hz),
            "oracle_g_per_s": float(np.mean([m / (time_to(m) + transit + gate_s) for m in targets])),
            "one_cut_g_per_s": float(np.mean([m / (time_to(m) + 2.0 * transit) for m in targets]))}


class DoseRig:
    """One shelf with one gallipot above the lift: runs whole dose cycles and scores them."""

    def __init__(self, powder: str, seed: int, algorithm: str):
        self.cell = PowderCell([[dict(tag=powder, powder=powder, stock_g=2000.0)]], [0.0], seed=seed)
        self.shelf = SimBackend(self.cell.shelves[0], dt=0.1)
        self.lift = SimBackend(self.cell.lift, dt=0.1)
        self.powder, self.algorithm = powder, algorithm
        self.learner = InflightLearner()
        self._watch(self.cell.shelves[0].bases[0])
        for device in (self.shelf, self.lift):
            device.open()
            device.request("TELEM", hz=0)
            device.run("HOME")
        self.shelf.request("RATE", sps=10 if algorithm == "paper_algorithm" else 80)

    def _watch(self, base) -> None:
        """Log, for the scoring only, when the truth landed and when the motor last stepped, by
        wrapping this one base's methods; the physics is untouched."""
        self.landed: list[tuple[float, float, float]] = []  # (start, end, grams); clumps start == end
        self.clumps: list[tuple[float, float]] = []
        self.last_step_t = 0.0
        landings, drive = base.landings, base.drive

        def logged_landings(t0, t1):
            pieces, lumps = landings(t0, t1)
            self.landed += pieces + [(lt, lt, g) for lt, g in lumps]
            self.clumps += lumps
            return pieces, lumps

        def logged_drive(t0, dt, step_hz, rng, max_steps=math.inf):
            steps = drive(t0, dt, step_hz, rng, max_steps)
            if steps > 0:
                self.last_step_t = t0 + steps / step_hz
            return steps
        base.landings, base.drive = logged_landings, logged_drive

    def _landed_after(self, t: float) -> float:
        return sum(g if a >= t else g * (b - t) / (b - a) for a, b, g in self.landed if b > t)

    def dose(self, target_g: float, dose_id: str) -> dict:
        s = self.shelf
        s.run("MOVE", slot=1, profile="scurve")
        s.run("EXTEND")
        s.run("TARE")
        t0 = self.cell.shelves[0].sim_time
        self.landed, self.clumps, self.last_step_t = [], [], t0
        if self.algorithm == "paper_algorithm":
            reply = s.run("DOSE", target=target_g, mode="constant", dose=dose_id)
        else:
            reply = s.run("DOSE", target=target_g, mode="coarse_fine", dose=dose_id, **self.learner.params(self.powder))
            self.learner.update(self.powder, reply)
        s.run("RETRACT")
        s.run("MOVE", slot=0, profile="scurve")
        s.run("EXTEND")
        s.run("POUR", dose=dose_id)
        s.run("RETRACT")
        true_g = self.cell.bowl_contents()[dose_id]
        # The last second before the fine feed stopped: a clump landing then ended the dose.
        final_s = float(reply.get("stop_s", reply["t"])) - 1.0
        late = [(t - t0, g) for t, g in self.clumps if t - t0 >= final_s]
        clump_t, clump_g = max(late, key=lambda c: c[1]) if late else (math.nan, 0.0)
        return {"target_g": target_g, "true_g": true_g, "reading_g": float(reply["grams"]),
                "t_s": float(reply["t"]), "topups": int(reply.get("topups", 0)),
                "after_stop_g": self._landed_after(self.last_step_t), "after_done_g": self._landed_after(t0 + float(reply["t"])),
                "last_step_s": self.last_step_t - t0, "clump_g": clump_g, "clump_s": clump_t}

    @property
    def sim_time(self) -> float:
        return self.cell.shelves[0].sim_time + self.cell.lift.sim_time


def run_doses(algorithm: str, powder: str, targets, repeats: int, seed: int):
    """The paper's protocol (§3.1): each target `repeats` times in a row; returns records and
    the simulated seconds the cell spent."""
    rig = DoseRig(powder, seed, algorithm)
    records = []
    for target in targets:
        for r in range(repeats):
            records.append(dict(rig.dose(target, f"{powder}-{target:g}-{r}"), powder=powder))
    return records, rig.sim_time


def _run_doses(args):
    return run_doses(*args)


def score(records) -> dict:
    """Mean/max absolute error against the truth, and the discharge rate as Table 7 computes
    it: per target the mean of grams / time, then the mean over targets."""
    errors = np.array([r["true_g"] - r["target_g"] for r in records])
    by_target: dict = {}
    for r in records:
        by_target.setdefault(r["target_g"], []).append(r["true_g"] / r["t_s"])
    return {"mean_abs_error_g": float(np.mean(np.abs(errors))), "max_abs_error_g": float(np.max(np.abs(errors))),
            "mean_error_g": float(np.mean(errors)),
            "discharge_g_per_s": float(np.mean([np.mean(v) for v in by_target.values()])),
            "doses": len(records), "mean_topups": float(np.mean([r["topups"] for r in records]))}


def run(smoke: bool, seeds=(11,)) -> dict:
    powders = ("reference",) if smoke else tuple(POWDERS)
    targets = (3.0, 10.0) if smoke else TARGETS_G
    repeats = 1 if smoke else 3
    figures: dict = {"smoke": smoke, "repeats": repeats, "targets_g": ",".join(f"{t:g}" for t in targets),
                     "powders": ",".join(powders), "seeds": ",".join(str(s) for s in seeds)}
    wall0, sim_s = time.perf_counter(), 0.0
    runs = [(algorithm, powder, targets, repeats, seed + i)
            for algorithm in ALGORITHMS for seed in seeds for i, powder in enumerate(powders)]
    done = iter(parallel_map(_run_doses, runs))
    results = {}
    for algorithm in ALGORITHMS:
        everything = []
        by_powder: dict = {p: [] for p in powders}
        for seed in seeds:
            for powder in powders:
                records, spent = next(done)
                records = [dict(r, seed=seed) for r in records]
                sim_s += spent
                everything += records
                by_powder[powder] += records
                if len(seeds) > 1:
                    for key, value in score(records).items():
                        figures[f"{algorithm}.seed{seed}.{powder}.{key}"] = value
        for powder, records in by_powder.items():
            for key, value in score(records).items():
                figures[f"{algorithm}.{powder}.{key}"] = value
        results[algorithm] = score(everything)
        for key, value in results[algorithm].items():
            figures[f"{algorithm}.{key}"] = value
        if algorithm == "ours":
            ours_by_powder = by_powder
    over = [r for records in ours_by_powder.values() for r in records if abs(r["true_g"] - r["target_g"]) > MAX_G]
    for i, r in enumerate(over):
        figures[f"ours.over_max.{i}"] = (
            f"{r['powder']} {r['target_g']:g} g seed {r['seed']}: {r['true_g'] - r['target_g']:+.3f} g; "
            f"{r['after_stop_g']:.3f} g landed after the last motor step, {r['after_done_g']:.3f} g after 'done'; "
            + (f"a {r['clump_g']:.3f} g clump landed {r['clump_s'] - r['last_step_s']:+.2f} s from the last step"
               if r["clump_g"] > 0 else "no clump at the end") + f"; {r['topups']} top-ups")
    for powder, records in ours_by_powder.items():
        for key, value in clump_floor(powder, len(records)).items():
            figures[f"ours.{powder}.clump.{key}"] = value
        figures[f"ours.{powder}.clump.late_over_max_doses"] = sum(r["clump_g"] > MAX_G for r in records)
        figures[f"ours.{powder}.over_max_doses"] = sum(abs(r["true_g"] - r["target_g"]) > MAX_G for r in records)
    for key, goal in GOALS.items():
        ours = results["ours"][key]
        figures[f"ours.{key}.goal"] = goal
        figures[f"ours.{key}.pass"] = bool(ours >= goal if key == "discharge_g_per_s" else ours <= goal)
    figures["ours.discharge_speedup_vs_paper_algorithm"] = (results["ours"]["discharge_g_per_s"]
                                                            / results["paper_algorithm"]["discharge_g_per_s"])
    # The pooled figures can pass on one easy powder alone, so each powder is held to the goals
    # too; its speed goal is SPEEDUP_GOAL x the paper's algorithm on that powder in this run.
    for powder in powders:
        paper_g_per_s = figures[f"paper_algorithm.{powder}.discharge_g_per_s"]
        speed_goal = SPEEDUP_GOAL * paper_g_per_s
        ours_g_per_s = figures[f"ours.{powder}.discharge_g_per_s"]
        figures[f"ours.{powder}.speedup_vs_paper_algorithm"] = ours_g_per_s / paper_g_per_s
        figures[f"ours.{powder}.discharge_g_per_s.goal"] = speed_goal
        figures[f"ours.{powder}.discharge_g_per_s.pass"] = bool(ours_g_per_s >= speed_goal)
        for key in ("mean_abs_error_g", "max_abs_error_g"):
            figures[f"ours.{powder}.{key}.goal"] = GOALS[key]
            figures[f"ours.{powder}.{key}.pass"] = bool(figures[f"ours.{powder}.{key}"] <= GOALS[key])
        for key, value in rate_bound(powder, targets).items():
            figures[f"ours.{powder}.discharge_g_per_s.bound.{key}"] = value
        figures[f"ours.{powder}.pass"] = all(figures[f"ours.{powder}.{key}.pass"] for key in GOALS)
    figures["ours.every_powder.pass"] = all(figures[f"ours.{powder}.pass"] for powder in powders)
    figures["sim_s"] = sim_s
    figures["wall_s"] = time.perf_counter() - wall0
    return figures


def _table(figures: dict) -> None:
    rows = []
    for key, label in (("mean_abs_error_g", "mean |error| g"), ("max_abs_error_g", "max |error| g"),
                       ("mean_error_g", "mean error g"), ("discharge_g_per_s", "discharge g/s"),
                       ("mean_topups", "top-ups per dose")):
        paper = PAPER.get(key, "")
        goal = GOALS.get(key, "")
        rows.append([label, paper, figures[f"paper_algorithm.{key}"], figures[f"ours.{key}"], goal,
                     "" if not goal else ("pass" if figures[f"ours.{key}.pass"] else "FAIL")])
    print_table("Powder dosing against ground truth (bowl), all powders" + (" [smoke]" if figures["smoke"] else ""),
                ["metric", "paper", "paper alg. in sim", "ours", "goal", ""], rows)
    powders = figures["powders"].split(",")
    rows = [[p, figures[f"paper_algorithm.{p}.mean_abs_error_g"], figures[f"ours.{p}.mean_abs_error_g"],
             figures[f"ours.{p}.max_abs_error_g"], figures[f"paper_algorithm.{p}.discharge_g_per_s"],
             figures[f"ours.{p}.discharge_g_per_s"], figures[f"ours.{p}.over_max_doses"],
             figures[f"ours.{p}.clump.late_over_max_doses"], f"{100 * figures[f'ours.{p}.clump.p_dose_floor']:.1f} %"]
            for p in powders]
    print_table("Per powder", ["powder", "paper alg |err|", "ours |err|", "ours max", "paper alg g/s", "ours g/s",
                               f"ours > {MAX_G:g} g", f"end clump > {MAX_G:g} g", "clump floor per dose"], rows)

    def verdict(p, key):
        return "pass" if figures[f"ours.{p}.{key}.pass"] else "FAIL"
    rows = [[p, figures[f"ours.{p}.mean_abs_error_g"], verdict(p, "mean_abs_error_g"),
             figures[f"ours.{p}.max_abs_error_g"], verdict(p, "max_abs_error_g"),
             figures[f"ours.{p}.discharge_g_per_s"], figures[f"ours.{p}.discharge_g_per_s.goal"],
             f"{figures[f'ours.{p}.speedup_vs_paper_algorithm']:.2f}x", verdict(p, "discharge_g_per_s"),
             figures[f"ours.{p}.discharge_g_per_s.bound.one_cut_g_per_s"],
             figures[f"ours.{p}.discharge_g_per_s.bound.oracle_g_per_s"]]
            for p in powders]
    print_table(f"Goals per powder (mean <= {GOALS['mean_abs_error_g']:g} g, max <= {MAX_G:g} g, "
                f"g/s >= {SPEEDUP_GOAL:g}x the paper's algorithm on the same powder)",
                ["powder", "ours |err|", "", "ours max", "", "ours g/s", "goal g/s", "vs paper alg", "",
                 "bound: one exact cut", "bound: oracle"], rows)
    for p in powders:
        goal = figures[f"ours.{p}.discharge_g_per_s.goal"]
        oracle = figures[f"ours.{p}.discharge_g_per_s.bound.oracle_g_per_s"]
        if goal > oracle:
            print(f"\n{p}: the speed goal {goal:.3f} g/s is above what any controller can reach on it, "
                  f"{oracle:.3f} g/s (full speed from the start, an exact stop, the last gram's transit and one "
                  f"gate window; see rate_bound).")
    over = [figures[k] for k in sorted((k for k in figures if k.startswith("ours.over_max.")),
                                       key=lambda k: int(k.rsplit(".", 1)[1]))]
    if over:
        print(f"\nOurs' doses off by more than {MAX_G:g} g (simulation truth):")
        for line in over:
            print(f"  {line}")
    for p in powders:
        c = {k: figures[f"ours.{p}.clump.{k}"] for k in ("clump_mean_g", "p_clump_over_max", "p_break_per_max_g",
                                                        "p_dose_floor", "p_run_floor")}
        if c["p_run_floor"] < 0.25:
            continue
        n = figures[f"ours.{p}.doses"]
        print(f"\n{p}: a max of {MAX_G:g} g is out of reach of any controller. Its clumps average "
              f"{c['clump_mean_g']:.2f} g ({100 * c['p_clump_over_max']:.0f} % over {MAX_G:g} g); the wall layer is "
              f"unseen until it falls, whole, while the element turns, with {100 * c['p_break_per_max_g']:.0f} % "
              f"chance in any {MAX_G:g} g fed. Even a controller that knew the layer would miss by more than "
              f"{MAX_G:g} g in {100 * c['p_dose_floor']:.1f} % of doses, i.e. in {100 * c['p_run_floor']:.0f} % of "
              f"runs of {n} doses (see clump_floor).")
    seeds = figures["seeds"].split(",")
    if len(seeds) > 1:
        rows = [[s, p] + [figures[f"{a}.seed{s}.{p}.{k}"] for a in ALGORITHMS
                          for k in ("mean_abs_error_g", "max_abs_error_g", "discharge_g_per_s")]
                for s in seeds for p in powders]
        print_table("Per seed and powder", ["seed", "powder", "paper |err|", "paper max", "paper g/s",
                                            "ours |err|", "ours max", "ours g/s"], rows)
    print(f"\nsimulated device time {figures['sim_s']:.0f} s; wall time {figures['wall_s']:.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="a tiny fast version for CI")
    # Four seeds: a max over 72 doses per powder says more about a rare overshoot than over 18.
    parser.add_argument("--seeds", default="11,0,1,2", help="comma-separated base seeds, one whole run each")
    args = parser.parse_args()
    seeds = (11,) if args.smoke else tuple(int(s) for s in args.seeds.split(","))
    figures = run(args.smoke, seeds)
    _table(figures)
    print(f"wrote {write_results('powder', figures)}")


if __name__ == "__main__":
    main()
