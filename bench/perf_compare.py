"""One small prescription on a freshly started simulated cell, for comparing speed-up factors.

Two granule doses (one per shelf, so both shelves and the shared lift take part) on a cell
started with a given rate and seed; returns every dose's load-cell and true grams and the
prescription's simulated and wall time, so that the same seed at two rates can be compared (they
can differ by some hundredths of a gram: docs/architecture.md, Determinism).

    python -m bench.perf_compare --rate 1 --seed 7 --run-dir runs/x --out runs/x/small.json
"""
import argparse
import json
import pathlib
import sys
import time

from bench.perf_graph import running
from bench.perf_stats import FrameIndex, read_frame_log
from dispense_tools.launcher import ROOT, load_cell

SMALL_DOSE_G = 0.3  # assumption: a small granule dose (validation's floor is 0.01 g)
# Slot 1 of each shelf (master_node/data/powder_cell.yaml): the shortest guide moves.
SMALL_ITEMS = ("DANGGUI", "SHENGDIHUANG")
PRESCRIPTION_ID = "SMALL-1"


def small_order() -> dict:
    return {"id": PRESCRIPTION_ID, "prescriber": "Dr Lin", "source": "bench", "formula": "rate check",
            "kind": "granules", "doses": 1, "notes": "",
            "items": [{"medicine": m, "amount": SMALL_DOSE_G, "unit": "g"} for m in SMALL_ITEMS]}


def run_small(run_dir: pathlib.Path, rate: float, seed: int, timeout_s: float) -> dict:
    cell = load_cell(ROOT / "config" / "powder_only_cell.yaml")
    with running(cell, run_dir, rate, seed) as (launcher, client):
        if not client.wait_ready([1, 2]):
            raise RuntimeError(f"cell at rate {rate:g} did not come up; see {run_dir / 'logs'}")
        sent = client.publish(small_order())
        finished = client.wait_final([PRESCRIPTION_ID], timeout_s, launcher)
        done_ns = client.final_ns.get(PRESCRIPTION_ID, time.monotonic_ns())
        time.sleep(1.0)  # the last ground truth trails the last record
        records = client.records_of(PRESCRIPTION_ID)
        truth = dict(client.truth)
    frames = FrameIndex(read_frame_log(run_dir / "frames.tsv"))
    doses = {r.dose_id: {"measured_g": r.measured_g, "true_g": truth.get((r.dose_id, "bowl")),
                         "error_code": r.error_code, "device_time_s": r.device_time_s} for r in records}
    return {"rate": rate, "seed": seed, "finished": finished, "doses": doses,
            "sim_s": frames.sim_at(done_ns) - frames.sim_at(sent), "wall_s": (done_ns - sent) / 1e9}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, required=True)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--run-dir", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--timeout", type=float, default=400.0, help="wall seconds for the prescription")
    args = parser.parse_args(argv)
    try:
        result = run_small(pathlib.Path(args.run_dir), args.rate, args.seed, args.timeout)
    except RuntimeError as exc:
        result = {"rate": args.rate, "seed": args.seed, "finished": False, "error": str(exc), "doses": {}}
    pathlib.Path(args.out).write_text(json.dumps(result, indent=2))
    return 0 if result["finished"] else 1


if __name__ == "__main__":
    sys.exit(main())
