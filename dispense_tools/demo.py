"""The demo: the example cell on simulated hardware dispenses Yi Guan Jian twice, as granules
into the mixing bowl and as raw herbs into five packets, with every dose recorded in a bag.

Both prescriptions are signed with a development key made for the demo (runs/dev_keys), and the
master runs with authentication on and trusts only that key. The demo prints one line per dose
(target, the device's own load cell, the simulation's ground truth, the error against truth
and the simulated device seconds), what the bowl and each packet hold, and a summary, then
stops the cell. Exit code 0 only when
every dose is within its tolerance against ground truth and the bag reads back.

    python -m dispense_tools.demo [--rate 30] [--seed 7] [--only granules|raw_herbs]
"""
import argparse
import functools
import pathlib
import sys
import threading
import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from dispense_common.signing import ensure_dev_keys, load_private_key, signed
from dispense_msgs.msg import DoseRecord, Prescription, PrescriptionStatus, SimTruth
from dispense_tools.bag import BagReader
from dispense_tools.bowl_operator import BowlOperator
from dispense_tools.cli import prescription_message as to_message
from dispense_tools.launcher import ROOT, Launcher, LaunchError, cell_with_client, load_cell
from dispense_tools.progress import about_a_copy, has_ended, state_name

LATCHED = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Herb paper Table 2 (mace per packet).
YI_GUAN_JIAN_MACE = [("Dwarf Lilyturf Tuber", 3.0), ("Radix Glehniae", 3.0), ("Barbary Wolfberry", 4.0),
                     ("Chinese Angelica", 3.0), ("Dried Rehmannia Root", 7.0), ("Szechwan Chinaberry", 1.5)]
# The same formula as granule extract, grams per dose; assumption: the usual granule doses
# (master_node/data/policy.yaml: about a fifth of the raw herb per dose, 3 doses a day).
YI_GUAN_JIAN_GRANULES_G = [("Dwarf Lilyturf Tuber", 0.6), ("Radix Glehniae", 0.6), ("Barbary Wolfberry", 0.8),
                           ("Chinese Angelica", 0.6), ("Dried Rehmannia Root", 1.4), ("Szechwan Chinaberry", 0.3)]


def prescriptions(stamp: str) -> dict[str, dict]:
    granules = {"id": f"DEMO-{stamp}-G", "prescriber": "Dr Lin", "source": "demo", "formula": "Yi Guan Jian",
                "kind": "granules", "doses": 9, "notes": "3 days, 3 doses a day",
                "items": [{"medicine": m, "amount": g, "unit": "g"} for m, g in YI_GUAN_JIAN_GRANULES_G]}
    raw = {"id": f"DEMO-{stamp}-H", "prescriber": "Dr Lin", "source": "demo", "formula": "Yi Guan Jian",
           "kind": "raw_herbs", "doses": 5, "notes": "herb paper Table 2",
           "items": [{"medicine": m, "amount": a, "unit": "mace"} for m, a in YI_GUAN_JIAN_MACE]}
    return {"granules": granules, "raw_herbs": raw}


class DemoClient(Node):
    """Submits the prescriptions and collects statuses, dose records and ground truth."""

    def __init__(self, context=None, operator_key=None, operator_id: str = "sim-operator"):
        super().__init__("demo_client", context=context)
        # The simulated cell's technician, who takes each finished bowl away at once.
        self.bowl_operator = BowlOperator(self, operator_id, operator_key, on_answer=self._on_bowl)
        self.lock = threading.Lock()
        self.status: dict[str, PrescriptionStatus] = {}
        self.records: dict[str, DoseRecord] = {}
        self.truth: dict[str, float] = {}
        self.create_subscription(PrescriptionStatus, "/prescription_status", self._on_status, LATCHED)
        self.create_subscription(DoseRecord, "/dose_records", self._on_record, LATCHED)
        self.create_subscription(SimTruth, "/sim/ground_truth", self._on_truth,
                                 QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE))
        self.pub = self.create_publisher(Prescription, "/prescriptions",
                                         QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))

    def _on_status(self, msg):
        if about_a_copy(msg):
            return
        self.bowl_operator.on_status(msg)
        with self.lock:
            previous = self.status.get(msg.prescription_id)
            self.status[msg.prescription_id] = msg
        if previous is None or previous.state != msg.state:
            detail = f": {msg.reason}" if msg.reason and msg.state in (msg.REJECTED, msg.FAILED) else ""
            print(f"  {msg.prescription_id}: {shown_state(msg)}"
                  f" ({msg.done}/{msg.total}){detail}", flush=True)

    @staticmethod
    def _on_bowl(cell, prescription_id, success, message):
        print(f"  {prescription_id}: {message}", flush=True)

    def _on_record(self, msg):
        with self.lock:
            self.records[msg.dose_id] = msg

    def _on_truth(self, msg):
        if msg.destination == "bowl" or msg.destination.startswith("packet"):
            with self.lock:
                self.truth[msg.dose_id] = self.truth.get(msg.dose_id, 0.0) + msg.true_g

    def finished(self, ids) -> bool:
        """Whether each prescription has ended, its dose records all here (progress.has_ended)."""
        with self.lock:
            recorded: dict[str, int] = {}
            for r in self.records.values():
                recorded[r.prescription_id] = recorded.get(r.prescription_id, 0) + 1
            return all(i in self.status and has_ended(self.status[i], recorded.get(i, 0)) for i in ids)


def shown_state(status: PrescriptionStatus) -> str:
    return state_name(status.state).lower().replace("_", " ")


def dose_table(client: DemoClient) -> tuple[list[list], int]:
    rows, bad = [], 0
    for dose_id, r in sorted(client.records.items()):
        true = client.truth.get(dose_id)
        error = (true - r.target_g) if true is not None else float("nan")
        ok = true is not None and abs(error) <= r.tolerance_g + 1e-9 and r.error_code == 0
        bad += not ok
        rows.append([dose_id, r.medicine, f"{r.target_g:.2f}", f"{r.measured_g:.2f}",
                     "-" if true is None else f"{true:.2f}", f"{error:+.2f}", f"±{r.tolerance_g:.2f}",
                     "ok" if ok else "OUT", f"{r.device_time_s:.1f}", r.error_text[:60]])
    return rows, bad


def receptacle_rows(records: dict, truth: dict, kinds: dict) -> list[list]:
    """What each bowl and packet holds: a granule prescription's doses all go into its bowl, a
    raw-herb one's into packet by packet (kinds: prescription id -> granules | raw_herbs)."""
    held: dict[tuple, list] = {}
    for dose_id, r in records.items():
        packet = None if kinds.get(r.prescription_id) == "granules" else r.packet_index
        held.setdefault((r.prescription_id, packet), []).append((r, truth.get(dose_id)))
    return [[pid, "bowl" if packet is None else f"packet {packet}", len(doses),
             f"{sum(r.target_g for r, _ in doses):.2f}", f"{sum(r.measured_g for r, _ in doses):.2f}",
             "-" if any(t is None for _, t in doses) else f"{sum(t for _, t in doses):.2f}"]
            for (pid, packet), doses in sorted(held.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0))]


def print_rows(header, rows):
    widths = [max([len(str(h))] + [len(str(r[i])) for r in rows]) for i, h in enumerate(header)]
    print("  ".join(str(h).ljust(w) for h, w in zip(header, widths)))
    for row in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=60.0, help="simulated seconds per wall second")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--only", choices=["granules", "raw_herbs"])
    parser.add_argument("--timeout", type=float, default=600.0, help="wall seconds before giving up")
    parser.add_argument("--out", default=str(ROOT / "runs" / "demo"))
    parser.add_argument("--cell", default=str(ROOT / "config" / "example_cell.yaml"), help="cell file")
    args = parser.parse_args(argv)

    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = pathlib.Path(args.out) / stamp
    bag = out / "bag"
    keys = ensure_dev_keys(ROOT / "runs" / "dev_keys", "demo-dev")
    print(f"demo: signing with the development key {keys.private_key} (made for the demo; "
          "not a production key); the master trusts only the demo's keys")
    wanted = prescriptions(stamp)
    if args.only:
        wanted = {args.only: wanted[args.only]}
    key = load_private_key(keys.private_key)
    orders = {kind: signed(d, key, keys.signer_id) for kind, d in wanted.items()}

    try:
        cell = load_cell(args.cell)
    except LaunchError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2
    claw_keys = ensure_dev_keys(ROOT / "runs" / "dev_keys", "claw-cell-dev")  # same trusted folder
    master = {"require_signatures": True, "trusted_keys": str(keys.trusted)}
    claw_cell = {"signing_key": str(claw_keys.private_key), "signer_id": claw_keys.signer_id}
    launcher = Launcher(cell, out / "logs", rate=args.rate, seed=args.seed, bag=str(bag),
                        state_dir=out / "state", extra_params={"master": master, "claw_cell": claw_cell})
    print(f"demo: starting the example cell on simulated hardware at {args.rate:g}x real time "
          f"(seed {args.seed}); logs in {out / 'logs'}")
    wall0 = time.monotonic()
    client, finished, interrupted = None, False, False
    try:
        make_client = functools.partial(DemoClient, operator_key=key, operator_id=keys.signer_id)
        with cell_with_client(launcher, make_client, listeners=2) as client:  # the bag must hold the orders
            for kind, order in orders.items():
                print(f"demo: submitting {order['id']} ({order['formula']}, {kind}, {order['doses']} "
                      f"{'doses' if kind == 'granules' else 'packets'})", flush=True)
                client.pub.publish(to_message(order))
            ids = [o["id"] for o in orders.values()]
            deadline = time.monotonic() + args.timeout
            while not client.finished(ids) and time.monotonic() < deadline:
                if launcher.check():
                    raise LaunchError(f"a cell process exited; see {out / 'logs'}\n{launcher.exit_report()}")
                time.sleep(0.2)
            time.sleep(1.0)  # the last ground-truth messages trail the last record
            finished = client.finished(ids)
    except LaunchError as exc:
        print(f"demo: {exc}", file=sys.stderr)
    except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM or SIGHUP: the cell is stopped by now
        print(f"\ndemo: interrupted ({exc or 'Ctrl-C'}); the cell is stopped; what was dispensed follows",
              file=sys.stderr)
        interrupted = True
    wall = time.monotonic() - wall0
    if client is None:  # the cell did not come up: nothing was dispensed
        print("demo: INTERRUPTED" if interrupted else "demo: FAILED")
        return 130 if interrupted else 1

    rows, bad = dose_table(client)
    print()
    print_rows(["dose", "medicine", "target g", "measured g", "true g", "error g", "tol", "", "sim s", "error"], rows)
    sim_s = sum(r.device_time_s for r in client.records.values())
    print()
    print_rows(["prescription", "holds", "doses", "target g", "measured g", "true g"],
               receptacle_rows(client.records, client.truth, {o["id"]: kind for kind, o in orders.items()}))
    try:
        counts = BagReader(bag).message_counts
        in_bag = counts.get("/dose_records", 0)
        bag_ok = in_bag == len(rows)
        if not bag_ok:
            print(f"demo: the bag holds {in_bag} dose records, the cell published {len(rows)}", file=sys.stderr)
    except (OSError, ValueError) as exc:
        print(f"demo: the bag {bag} does not read back: {exc}", file=sys.stderr)
        counts, bag_ok = {}, False
    print(f"\nsummary: {len(rows)} doses, {len(rows) - bad} within tolerance against ground truth, "
          f"{bad} not; device time {sim_s:.0f} simulated s summed over the doses; wall {wall:.0f} s")
    for pid, st in sorted(client.status.items()):
        print(f"  {pid}: {shown_state(st)} {st.done}/{st.total} {st.reason[:120] if st.state != st.DONE else ''}")
    print(f"bag: {bag} ({sum(counts.values())} messages, {counts.get('/dose_records', 0)} dose records)")
    ok = finished and bad == 0 and bag_ok and len(rows) > 0 and all(
        s.state == s.DONE for s in client.status.values())
    if interrupted:
        print("demo: INTERRUPTED")
        return 130
    print("demo: PASSED" if ok else "demo: FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
