"""Shared helpers for the benchmarks: one table format, flat JSON results, and runs spread
over the machine's cores."""
import json
import multiprocessing
import os
import pathlib

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def write_results(name: str, figures: dict) -> pathlib.Path:
    """Write a flat JSON object (dotted keys, numbers or strings) to bench/results/<name>.json."""
    flat = {}
    for key, value in figures.items():
        if isinstance(value, dict):
            raise ValueError(f"{name}: nested value under {key!r}; use dotted keys")
        flat[key] = value
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(flat, indent=2, sort_keys=True) + "\n")
    return path


def print_table(title: str, header: list[str], rows: list[list]) -> None:
    """Print rows as an aligned plain-text table."""
    cells = [[str(c) if not isinstance(c, float) else f"{c:.3f}" for c in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(header)]
    print(f"\n{title}")
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)))
    print("  ".join("-" * w for w in widths))
    for row in cells:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)))


def parallel_map(fn, args: list) -> list:
    """[fn(a) for a in args], one process per core. For the simulation-only benchmarks: each run
    builds its own simulated cell from its own seed, so the figures are those of a serial run."""
    workers = min(len(args), os.cpu_count() or 1)
    if workers <= 1:
        return [fn(a) for a in args]
    with multiprocessing.get_context("fork").Pool(workers) as pool:
        return pool.map(fn, args, chunksize=1)
