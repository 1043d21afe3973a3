"""Run every benchmark of the project and print one summary table.

Each benchmark is its own process (`python -m bench.<name>`), writes bench/results/<name>.json
and prints its own table with the papers' figures beside ours; this script then prints the
headline figures of all of them together, from the files this run wrote (each marked smoke or
full; a benchmark that wrote none shows "not written"). --smoke runs the small versions CI uses.

    python -m bench.run_all [--smoke] [--only name,name]
"""
import argparse
import json
import subprocess
import sys
import time

from bench.common import RESULTS, print_table

BENCHMARKS = ["sim_calibration", "powder", "herb", "recorder", "reliability", "performance"]

# (benchmark, key, label) of the figures the summary shows; a missing key shows as "-".
HEADLINES = [
    ("sim_calibration", "powder.paper_algorithm.mean_abs_error_g", "paper algorithm in sim: powder mean |error| g (paper 0.17)"),
    ("sim_calibration", "powder.paper_algorithm.table7_target_g_per_s",
     "paper algorithm in sim: Table 7 g/s, target g / time (paper 0.22)"),
    ("sim_calibration", "motion.trapezoid.avg_speed_cm_s", "trapezoid avg speed cm/s (paper 21.79)"),
    ("sim_calibration", "motion.s_curve.avg_speed_cm_s", "S-curve avg speed cm/s (paper 23.89 / times imply 20.0)"),
    ("sim_calibration", "herb.refinement.r2_mean", "refinement R² mean (paper 0.942)"),
    ("sim_calibration", "herb.refinement.avg_error_g", "refinement avg error g (paper 0.84)"),
    ("sim_calibration", "herb.refinement.exec_time_s", "refinement exec time sim s (paper 1081)"),
    ("powder", "ours.mean_abs_error_g", "ours powder mean |error| g (target <= 0.05)"),
    ("powder", "ours.max_abs_error_g", "ours powder max |error| g (target <= 0.10)"),
    ("powder", "ours.discharge_g_per_s", "ours discharge g/s, powders pooled (target >= 0.44)"),
    # Pooled figures can pass on one easy powder; the goals hold per powder too.
    ("powder", "ours.reference.speedup_vs_paper_algorithm", "ours / paper alg. g/s, reference powder (target >= 2)"),
    ("powder", "ours.granule.speedup_vs_paper_algorithm", "ours / paper alg. g/s, granule (target >= 2)"),
    ("powder", "ours.fine_extract.speedup_vs_paper_algorithm", "ours / paper alg. g/s, fine_extract (target >= 2)"),
    ("powder", "ours.every_powder.pass", "ours meets mean, max and speed on every powder"),
    ("herb", "ours.avg_error_g", "ours herb avg error g (target <= 0.5)"),
    ("herb", "ours.avg_grasps", "ours herb avg grasps"),
    ("herb", "ours.exec_time_s", "ours herb order sim s (target <= 567)"),
    ("recorder", "small_msgs_per_s", "recorder small msgs/s (target >= 20000)"),
    ("recorder", "publish_to_disk_p99_ms", "dose record publish-to-disk p99 ms"),
    ("reliability", "records_lost", "records lost (must be 0)"),
    ("reliability", "overdoses_passed", "overdoses passed (must be 0)"),
    ("reliability", "duplicated_doses", "duplicated doses (must be 0)"),
    ("performance", "latency_p99_ms", "prescription-to-first-command p99 ms"),
    ("performance", "floor_p99_ms", "rclpy ping-pong floor p99 ms"),
    ("performance", "speedup", "demo sim s / wall s (target >= 30)"),
    ("performance", "speedup.herbs_included", "  the demo above included the herb cell"),
]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--only", help="comma-separated benchmark names")
    args = parser.parse_args(argv)
    names = args.only.split(",") if args.only else BENCHMARKS
    status, written = {}, {}
    for name in names:
        cmd = [sys.executable, "-m", f"bench.{name}"] + (["--smoke"] if args.smoke else [])
        print(f"\n===== bench.{name} {'(smoke)' if args.smoke else ''}", flush=True)
        # Only a file this run wrote is this run's: one an earlier (or smoke) run left is not.
        path = RESULTS / f"{name}.json"
        before = path.stat().st_mtime_ns if path.exists() else None
        start = time.monotonic()
        rc = subprocess.call(cmd)
        status[name] = (rc, time.monotonic() - start)
        fresh = path.exists() and path.stat().st_mtime_ns != before
        written[name] = json.loads(path.read_text()) if fresh else None
    rows = []
    for name, key, label in HEADLINES:
        if name not in names:
            continue
        figures = written[name]
        if figures is None:
            rows.append([label, "not written", ""])
        else:
            rows.append([label, figures.get(key, "-"), "smoke" if figures.get("smoke") else "full"])
    print_table("Summary (sim s = simulated device seconds; wall s = elapsed on this machine)",
                ["figure", "value", "run"], rows)
    print_table("Benchmarks run", ["benchmark", "exit", "wall s"],
                [[n, rc, round(t, 1)] for n, (rc, t) in status.items()])
    return 0 if all(rc == 0 for rc, _ in status.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
