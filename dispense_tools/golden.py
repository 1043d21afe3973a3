"""Golden runs: record a scenario on the simulated cell into bags/, and run a recorded bag's
prescriptions again on a fresh cell with the same seed (re-dispense), to compare the doses.

A scenario is a cell file, a seed, faults present from the start, and prescriptions. Each
golden bag directory holds the rosbag2 bag and a scenario.yaml saying how it was made, so
that CI can replay it exactly:

    python -m dispense_tools.golden record granule_demo        # writes bags/granule_demo
    python -m dispense_tools.golden replay bags/granule_demo   # re-dispense and compare

A replay prints each dose as recorded and as dispensed again, and exits 1 when they differ: a
dose only one run has, another outcome or error code, or weights apart by more than the dose's
tolerance. The weights cannot agree to the last digit: the load cells' noise runs on the
simulated clock, and when commands arrive on it depends on how the processes are scheduled.
"""
import argparse
import os
import pathlib
import shutil
import sys
import tempfile
import time

import yaml

from dispense_msgs.msg import Prescription
from dispense_tools.bag import BagReader
from dispense_tools.demo import DemoClient, prescriptions, print_rows, to_message
from dispense_tools.launcher import ROOT, Launcher, LaunchError, cell_with_client, load_cell
from dispense_tools.player import extract_prescriptions

BAGS = ROOT / "bags"
RATE = 60.0
RUN_TIMEOUT_S = 600.0  # wall seconds for a scenario's prescriptions to end


class GoldenError(RuntimeError):
    pass


def _rejected_orders() -> list[dict]:
    base = {"prescriber": "Dr Lin", "source": "golden", "kind": "granules", "doses": 3}
    return [
        dict(base, id="GOLD-REJ-1", formula="typo",
             items=[{"medicine": "Chinese Angelca", "amount": 0.6, "unit": "g"}]),
        dict(base, id="GOLD-REJ-2", formula="licorice with seaweed",
             items=[{"medicine": "甘草", "amount": 0.6, "unit": "g"},
                    {"medicine": "海藻", "amount": 0.6, "unit": "g"}]),
    ]


def _empty_gallipot_order() -> list[dict]:
    return [{"id": "GOLD-FAULT-1", "prescriber": "Dr Lin", "source": "golden", "kind": "granules", "doses": 3,
             "formula": "two medicines, one gallipot empty",
             "items": [{"medicine": "Chinese Angelica", "amount": 0.6, "unit": "g"},
                       {"medicine": "Barbary Wolfberry", "amount": 0.8, "unit": "g"}]}]


# name -> cell file, seed, faults (as in config/sim_cell.yaml), prescriptions, what it shows.
SCENARIOS = {
    "granule_demo": {
        "cell": "config/powder_only_cell.yaml", "seed": 7, "faults": [],
        "orders": lambda: [prescriptions("GOLD")["granules"]],
        "about": "Yi Guan Jian as granules, 9 doses, into one bowl (the granule part of make demo)"},
    "rejected": {
        "cell": "config/powder_only_cell.yaml", "seed": 7, "faults": [],
        "orders": _rejected_orders,
        "about": "two prescriptions the master refuses before any motion: a misspelt medicine and "
                 "甘草 with 海藻 (十八反)"},
    "fault_empty_gallipot": {
        "cell": "config/powder_only_cell.yaml", "seed": 7,
        "faults": [{"device": "shelf_1", "kind": "empty", "params": {"slot": 1}}],
        "orders": _empty_gallipot_order,
        "about": "shelf 1 slot 1 (Chinese Angelica) empty from the start: that item fails as out of "
                 "stock, the other is dispensed, the prescription FAILED naming the item"},
    "herb_yi_guan_jian": {
        "cell": "config/example_cell.yaml", "seed": 7, "faults": [],
        "orders": lambda: [prescriptions("GOLD")["raw_herbs"]],
        "about": "Yi Guan Jian as raw herbs, 5 packets (herb paper Table 2), on the herb-claw cell"},
}


def _cell_with_faults(cell_file: pathlib.Path, faults: list, workdir: pathlib.Path) -> dict:
    """The cell file, with its simulation file copied beside it when faults are added."""
    cell = load_cell(cell_file)
    if faults:
        sim_path = cell["_dir"] / cell["sim"]["config"]
        sim = yaml.safe_load(sim_path.read_text())
        for section in ("powder_cell", "herb_cell"):
            if section in sim:
                sim[section]["layout"] = str((sim_path.parent / sim[section]["layout"]).resolve())
        sim["faults"] = faults
        (workdir / "sim_cell.yaml").write_text(yaml.safe_dump(sim, allow_unicode=True))
        cell["sim"]["config"] = str(workdir / "sim_cell.yaml")
    return cell


def run(cell_file: str, seed: int, faults: list, orders: list, workdir: pathlib.Path,
        bag: pathlib.Path | None = None, rate: float = RATE, timeout_s: float = RUN_TIMEOUT_S) -> DemoClient:
    """Run orders (dicts or Prescription messages) on a fresh simulated cell; the client holds
    what came back; GoldenError when they do not all end within timeout_s. Uses the caller's
    ROS_DOMAIN_ID."""
    workdir.mkdir(parents=True, exist_ok=True)
    cell = _cell_with_faults(ROOT / cell_file, faults, workdir)
    launcher = Launcher(cell, workdir / "logs", rate=rate, seed=seed, bag=str(bag) if bag else None,
                        state_dir=workdir / "state", extra_params={"master": {"require_signatures": False}})
    with cell_with_client(launcher, DemoClient, 2 if bag else 1) as client:
        ids = []
        for order in orders:
            msg = order if isinstance(order, Prescription) else to_message(order)
            ids.append(msg.id)
            client.pub.publish(msg)
        deadline = time.monotonic() + timeout_s
        while not client.finished(ids) and time.monotonic() < deadline:
            if launcher.check():
                raise GoldenError(f"a cell process exited; logs in {workdir / 'logs'}\n"
                                  f"{launcher.exit_report()}")
            time.sleep(0.2)
        unfinished = [i for i in ids if not client.finished([i])]
        if unfinished:
            raise GoldenError(f"{', '.join(unfinished)} did not end within {timeout_s:g} s")
        time.sleep(1.0)  # the last ground truth, which trails the last record, reaches the recorder
    return client


def record(name: str, timeout_s: float = RUN_TIMEOUT_S) -> pathlib.Path:
    """Record a scenario into bags/<name>, replacing the bag there only once its run has ended."""
    scenario = SCENARIOS[name]
    target = BAGS / name
    with tempfile.TemporaryDirectory(prefix=f"golden-{name}-") as tmp:
        bag = pathlib.Path(tmp) / name
        try:
            client = run(scenario["cell"], scenario["seed"], scenario["faults"], scenario["orders"](),
                         pathlib.Path(tmp) / "run", bag=bag, timeout_s=timeout_s)
        except GoldenError as exc:
            raise GoldenError(f"{name}: {exc}; {target} is left as it was") from None
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(bag, target)
    (target / "scenario.yaml").write_text(yaml.safe_dump(
        {"scenario": name, "about": scenario["about"], "cell": scenario["cell"], "seed": scenario["seed"],
         "rate": RATE, "faults": scenario["faults"]}, allow_unicode=True, sort_keys=False))
    print(f"golden: wrote {target} ({len(client.records)} dose records, "
          f"{sum(p.stat().st_size for p in target.iterdir()) / 1e6:.2f} MB)")
    return target


def replay(bag_dir: pathlib.Path, workdir: pathlib.Path) -> DemoClient:
    """Re-dispense a golden bag's prescriptions on a fresh cell made as its scenario says."""
    scenario = yaml.safe_load((bag_dir / "scenario.yaml").read_text())
    orders = extract_prescriptions(bag_dir)
    return run(scenario["cell"], scenario["seed"], scenario["faults"], orders, workdir,
               rate=scenario.get("rate", RATE))


def recorded_doses(bag_dir: pathlib.Path) -> dict:
    """dose id -> DoseRecord of a bag (a latched record seen again replaces itself)."""
    return {m.message.dose_id: m.message
            for m in BagReader(bag_dir).messages(["/dose_records"], deserialize=True)}


def compare(recorded: dict, replayed: dict) -> tuple[list[list[str]], int]:
    """Rows of each dose, recorded beside dispensed again, and how many of them differ."""
    rows, differ = [], 0
    for dose_id in sorted(recorded.keys() | replayed.keys()):
        old, new = recorded.get(dose_id), replayed.get(dose_id)
        if old is None or new is None:
            verdict = "only recorded" if new is None else "only replayed"
        elif (new.outcome, new.error_code) != (old.outcome, old.error_code):
            verdict = f"outcome {old.outcome}/{old.error_code} -> {new.outcome}/{new.error_code}"
        elif abs(new.measured_g - old.measured_g) > old.tolerance_g:
            verdict = f"apart by more than ±{old.tolerance_g:.2f} g"
        else:
            verdict = "same"
        differ += verdict != "same"
        either = old or new
        rows.append([dose_id, either.medicine, f"{either.target_g:.2f}",
                     "-" if old is None else f"{old.measured_g:.2f}", "-" if new is None else f"{new.measured_g:.2f}",
                     verdict])
    return rows, differ


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="record scenarios into bags/")
    rec.add_argument("names", nargs="*", default=list(SCENARIOS), help=", ".join(SCENARIOS))
    rep = sub.add_parser("replay", help="re-dispense a bag's prescriptions and compare the doses; "
                         "exit 1 when they differ")
    rep.add_argument("bag")
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    try:
        if args.command == "record":
            unknown = [n for n in args.names if n not in SCENARIOS]
            if unknown:
                print(f"golden: unknown scenario {', '.join(unknown)}; have {', '.join(SCENARIOS)}", file=sys.stderr)
                return 2
            for name in args.names:
                record(name)
            return 0
        bag = pathlib.Path(args.bag)
        if not (bag / "scenario.yaml").is_file():
            print(f"golden: {bag} is no golden bag (no scenario.yaml)", file=sys.stderr)
            return 2
        recorded = recorded_doses(bag)
        with tempfile.TemporaryDirectory(prefix="golden-replay-") as tmp:
            client = replay(bag, pathlib.Path(tmp))
    except (GoldenError, LaunchError) as exc:
        print(f"golden: {exc}", file=sys.stderr)
        return 1
    rows, differ = compare(recorded, client.records)
    print_rows(["dose", "medicine", "target g", "recorded g", "replayed g", "compared"], rows)
    print(f"golden: {len(rows) - differ} of {len(rows)} doses as recorded" + (f", {differ} differ" if differ else ""))
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
