"""Simulation calibration: the papers' own algorithms on our simulation, beside the papers.

Runs the powder-cell calibration (bench/calibration_powder.py: Tables 2-7 of the powder paper)
and the herb-cell calibration (bench/calibration_herb.py: Tables 3-4 of the herb paper), prints
both beside the papers and writes both sets of figures to bench/results/sim_calibration.json.
Exits 1 if a calibration band fails on the full run (the smoke run is too small for its bands).

    python -m bench.sim_calibration [--smoke]
"""
import argparse

from bench import calibration_herb, calibration_powder
from bench.common import write_results


def failed_bands(figures: dict) -> list[str]:
    """The pass flags that are false: the powder half's <figure>.pass, the herb half's herb.pass.<band>."""
    return sorted(k for k, v in figures.items() if (k.endswith(".pass") or ".pass." in k) and not v)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="a small, fast run for CI")
    args = parser.parse_args(argv)
    figures = calibration_powder.run(args.smoke)
    calibration_powder._table(figures)
    figures.update(calibration_herb.run(args.smoke))
    path = write_results("sim_calibration", figures)
    print(f"\nwrote {path}")
    failed = failed_bands(figures)
    if failed:
        print(f"calibration bands failed{' (smoke run: not counted)' if args.smoke else ''}: {', '.join(failed)}")
    return 1 if failed and not args.smoke else 0


if __name__ == "__main__":
    raise SystemExit(main())
