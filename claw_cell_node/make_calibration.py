"""Make the claw cell's shipped calibration file: the herb paper's §3.1 grasp-volume experiment
(widths 40-115 mm, then each method's widths for 5-15 g) on the simulated cell, every method's
fitted model per herb, keyed by formulary code.

    python -m claw_cell_node.make_calibration --seed 1 -o config/claw_calibration.json

The file is the starting point only: the claw cell node prefers the fits in the master's
database, which its own grasps refine. `dispense calibrate` runs the same experiment and prints
every method's R²; running it on a real cell's drawers is not built.
"""
import argparse
import json
import pathlib

import yaml

from claw_cell_node.calibration import METHODS
from dispense_tools.sim_claw_cell import table3

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--sim-config", default=str(ROOT / "config" / "sim_cell.yaml"),
                        help="maps formulary codes to the simulated herbs")
    parser.add_argument("-o", "--output", default=str(ROOT / "config" / "claw_calibration.json"))
    args = parser.parse_args(argv)
    herbs = yaml.safe_load(pathlib.Path(args.sim_config).read_text())["herb_cell"]["herbs"]
    experiments = table3(args.seed, list(herbs.values()))
    out = {code: {m: experiments[key][m].to_dict() for m in METHODS} for code, key in herbs.items()}
    pathlib.Path(args.output).write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"wrote {args.output}: {', '.join(f'{c} R² ' + ', '.join(f'{m} {experiments[k][m].r2:.3f}' for m in METHODS) for c, k in herbs.items())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
