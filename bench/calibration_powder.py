"""Calibration of the powder cell's simulation against the powder paper's own measurements,
with the paper's own algorithms: the constant-speed discharge controller (Fig. 27) for §3.1 and
Tables 6-7, the trapezoid and S-curve profiles for Tables 2-5, the guide and lift positioning
for §3.2-3.3.

    python -m bench.calibration_powder [--smoke]

Bands: weighing error ±30 %, discharge speed ±15 % (the average and each of Table 7's four),
transverse times ±10 % per point. Tables 4 and 5 contradict each other (Table 4's times over
the Table 2/3 distances give ~20.0 cm/s, Table 5 says 23.89 cm/s): the times are calibrated on,
both speeds are reported.
"""
import argparse
import time

import numpy as np

from bench.common import print_table, write_results
from bench.powder import TARGETS_G, run_doses, score
from dispense_common.device import SimBackend
from shelf_weigher_node import motion
from sim_hardware.lift_firmware import LiftFirmware
from sim_hardware.shelf_firmware import ShelfFirmware

POINTS = "BCDEF"
DISTANCE_CM = (19.2, 36.4, 54.7, 71.5, 89.4)  # Table 2 times x Table 3 speeds
TABLE2_S = (1.1, 1.8, 2.4, 3.0, 3.6)  # trapezoid
TABLE3_CM_S = (17.46, 20.20, 22.81, 23.84, 24.84)  # trapezoid
TABLE3_AVG_CM_S = 21.79
TABLE4_S = (1.3, 2.0, 2.6, 3.2, 3.8)  # S-curve
TABLE5_CM_S = (20.64, 22.44, 24.71, 25.43, 26.22)  # S-curve
TABLE5_AVG_CM_S = 23.89
TABLE6_TARGETS_G = (3.0, 5.0, 10.0, 15.0)
TABLE7_G_PER_S = (0.27, 0.22, 0.22, 0.19)  # average 0.22
PAPER_MEAN_ABS_ERROR_G = 0.17  # §3.1
POSITION_MM = 2.0  # §3.2 and §3.3: all within 2 mm
BANDS = {"error": 0.30, "discharge": 0.15, "time": 0.10}


def within(ours: float, paper: float, band: float) -> bool:
    return abs(ours - paper) <= band * abs(paper)


def transverse(profile: str) -> list[dict]:
    """A to each gallipot and back, as §3.4 measured; time of the outward move."""
    fw = ShelfFirmware(0, [dict(tag=p, powder="reference", stock_g=10.0) for p in POINTS], seed=1)
    guide = SimBackend(fw, dt=0.01)
    guide.open()
    guide.request("TELEM", hz=0)
    guide.run("HOME")
    out = []
    for k, point in enumerate(POINTS, start=1):
        reply = guide.run("MOVE", slot=k, profile=profile)
        error_mm = abs(fw.guide.x - fw.guide.switch_true_mm[k])
        out.append({"point": point, "t_s": float(reply["t"]), "error_mm": error_mm,
                    "overshoot": reply["overshoot"] == "1"})
        guide.run("MOVE", slot=0, profile=profile)
    return out


def lift_positioning() -> float:
    """Largest bowl position error over moves between two shelves and back (§3.3)."""
    lift = LiftFirmware([0.0, 350.0], seed=1)
    backend = SimBackend(lift, dt=0.01)
    backend.open()
    backend.run("HOME")
    worst = 0.0
    for shelf in (1, 0, 1, 0):
        backend.run("MOVE", shelf=shelf)
        worst = max(worst, abs(lift.axis.x - lift.axis.switch_true_mm[shelf]))
    return worst


def run(smoke: bool) -> dict:
    wall0 = time.perf_counter()
    sets = 1 if smoke else 5  # independent repeats of the paper's 18-dose test, for its mean
    targets = (3.0, 10.0) if smoke else TARGETS_G
    repeats = 1 if smoke else 3
    f: dict = {"smoke": smoke, "weighing.sets": sets}
    records, sim_s = [], 0.0
    set_errors = []
    for i in range(sets):
        recs, spent = run_doses("paper_algorithm", "reference", targets, repeats, seed=101 + i)
        records += recs
        sim_s += spent
        set_errors.append(score(recs)["mean_abs_error_g"])
    s = score(records)
    f["powder.paper_algorithm.mean_abs_error_g"] = s["mean_abs_error_g"]
    f["powder.paper_algorithm.mean_abs_error_g.per_set_min"] = min(set_errors)
    f["powder.paper_algorithm.mean_abs_error_g.per_set_max"] = max(set_errors)
    f["powder.paper_algorithm.max_abs_error_g"] = s["max_abs_error_g"]
    f["powder.paper_algorithm.mean_error_g"] = s["mean_error_g"]
    f["powder.paper.mean_abs_error_g"] = PAPER_MEAN_ABS_ERROR_G
    f["powder.paper_algorithm.mean_abs_error_g.pass"] = within(s["mean_abs_error_g"], PAPER_MEAN_ABS_ERROR_G,
                                                               BANDS["error"])
    # Tables 6-7: discharge time and speed per target, the speed as Table 7 computes it, from the
    # target (target g / time; bench.powder's discharge_g_per_s divides the true grams instead).
    rate_targets = (3.0, 10.0) if smoke else TABLE6_TARGETS_G
    rates = []
    for target, paper_rate in zip(TABLE6_TARGETS_G, TABLE7_G_PER_S):
        if target not in rate_targets:
            continue
        mine = [r for r in records if r["target_g"] == target]
        rate = float(np.mean([r["target_g"] / r["t_s"] for r in mine]))
        rates.append(rate)
        key = f"powder.paper_algorithm.table7_target_g_per_s.{target:g}g"
        f[key] = rate
        f[f"{key}.paper"] = paper_rate
        f[f"{key}.time_s"] = float(np.mean([r["t_s"] for r in mine]))
        f[f"{key}.pass"] = within(rate, paper_rate, BANDS["discharge"])
    f["powder.paper_algorithm.table7_target_g_per_s"] = float(np.mean(rates))
    f["powder.paper.table7_target_g_per_s"] = 0.22
    f["powder.paper_algorithm.table7_target_g_per_s.pass"] = within(f["powder.paper_algorithm.table7_target_g_per_s"],
                                                                    0.22, BANDS["discharge"])
    # Tables 2-5: transverse times and speeds.
    for profile, name, times, speeds, avg in ((motion.TRAPEZOID, "trapezoid", TABLE2_S, TABLE3_CM_S, TABLE3_AVG_CM_S),
                                              (motion.SCURVE, "s_curve", TABLE4_S, TABLE5_CM_S, TABLE5_AVG_CM_S)):
        moves = transverse(profile)
        for move, d, paper_t in zip(moves, DISTANCE_CM, times):
            key = f"motion.{name}.{move['point']}"
            f[f"{key}.time_s"] = move["t_s"]
            f[f"{key}.time_s.paper"] = paper_t
            f[f"{key}.time_s.pass"] = within(move["t_s"], paper_t, BANDS["time"])
            f[f"{key}.speed_cm_s"] = d / move["t_s"]
            f[f"{key}.speed_cm_s.paper_table"] = speeds[POINTS.index(move["point"])]
        f[f"motion.{name}.avg_speed_cm_s"] = float(np.mean([d / m["t_s"] for m, d in zip(moves, DISTANCE_CM)]))
        f[f"motion.{name}.paper_times_avg_speed_cm_s"] = float(np.mean(np.array(DISTANCE_CM) / np.array(times)))
        f[f"motion.{name}.paper_table_avg_speed_cm_s"] = avg
        f[f"motion.{name}.times.pass"] = all(f[f"motion.{name}.{p}.time_s.pass"] for p in POINTS)
        f[f"motion.{name}.max_position_error_mm"] = max(m["error_mm"] for m in moves)
        f[f"motion.{name}.overshoots"] = sum(m["overshoot"] for m in moves)
        sim_s += sum(m["t_s"] for m in moves)
    f["motion.s_curve.table5_contradiction_cm_s"] = (f["motion.s_curve.paper_table_avg_speed_cm_s"]
                                                     - f["motion.s_curve.paper_times_avg_speed_cm_s"])
    f["motion.position.pass"] = all(f[f"motion.{n}.max_position_error_mm"] <= POSITION_MM for n in ("trapezoid", "s_curve"))
    f["lift.max_position_error_mm"] = lift_positioning()
    f["lift.position.pass"] = f["lift.max_position_error_mm"] <= POSITION_MM
    f["calibration_powder.sim_s"] = sim_s
    f["calibration_powder.wall_s"] = time.perf_counter() - wall0
    return f


def _table(f: dict) -> None:
    def ok(key):
        return "pass" if f[key] else "FAIL"

    rows = [["mean |error| g (§3.1)", PAPER_MEAN_ABS_ERROR_G, f["powder.paper_algorithm.mean_abs_error_g"], "±30%",
             ok("powder.paper_algorithm.mean_abs_error_g.pass")],
            ["discharge g/s, target / time (Table 7 avg)", 0.22, f["powder.paper_algorithm.table7_target_g_per_s"],
             "±15%", ok("powder.paper_algorithm.table7_target_g_per_s.pass")]]
    for target, paper_rate in zip(TABLE6_TARGETS_G, TABLE7_G_PER_S):
        key = f"powder.paper_algorithm.table7_target_g_per_s.{target:g}g"
        if key in f:
            rows.append([f"  {target:g} g: g/s (time s)", f"{paper_rate} ", f"{f[key]:.3f} ({f[key + '.time_s']:.1f})",
                         "±15%", ok(key + ".pass")])
    print_table("Weighing and discharge, paper's constant-speed controller on the simulation"
                + (" [smoke]" if f["smoke"] else ""), ["figure", "paper", "simulation", "band", ""], rows)
    print(f"  per 18-dose set, mean |error| {f['powder.paper_algorithm.mean_abs_error_g.per_set_min']:.3f}"
          f"..{f['powder.paper_algorithm.mean_abs_error_g.per_set_max']:.3f} g over {f['weighing.sets']} sets")
    for name, times, label in (("trapezoid", TABLE2_S, "Tables 2/3"), ("s_curve", TABLE4_S, "Tables 4/5")):
        rows = [[p, paper_t, f[f"motion.{name}.{p}.time_s"], f[f"motion.{name}.{p}.speed_cm_s"],
                 ok(f"motion.{name}.{p}.time_s.pass")] for p, paper_t in zip(POINTS, times)]
        rows.append(["avg speed", "", "", f[f"motion.{name}.avg_speed_cm_s"], ""])
        print_table(f"Transverse moves A->point, {name} ({label}; times ±10%)",
                    ["point", "paper s", "sim s", "sim cm/s", ""], rows)
        print(f"  paper's table speed {f[f'motion.{name}.paper_table_avg_speed_cm_s']:.2f} cm/s; "
              f"paper's times imply {f[f'motion.{name}.paper_times_avg_speed_cm_s']:.2f} cm/s")
    print(f"  Table 5 (23.89 cm/s) contradicts Table 4's times by "
          f"{f['motion.s_curve.table5_contradiction_cm_s']:+.2f} cm/s; calibrated on the times.")
    print(f"  positioning: guide max {max(f['motion.trapezoid.max_position_error_mm'], f['motion.s_curve.max_position_error_mm']):.2f} mm, "
          f"lift max {f['lift.max_position_error_mm']:.2f} mm (paper: within {POSITION_MM:g} mm)")
    print(f"\npowder calibration: simulated device time {f['calibration_powder.sim_s']:.0f} s; "
          f"wall time {f['calibration_powder.wall_s']:.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="a tiny fast version for CI")
    figures = run(parser.parse_args().smoke)
    _table(figures)
    print(f"wrote {write_results('calibration_powder', figures)}")


if __name__ == "__main__":
    main()
