"""A cell stopped in the middle of a dose (Ctrl-C or SIGTERM to the launcher, `make sim`) keeps
that dose's record: the device stops the dose and answers with what it weighed, and the master,
stopping too, records it before it exits; the prescription's other doses stay planned for the
next start, not sent to devices that are stopping (which refused them, and each was recorded as
failed). Every node its own process, on simulated hardware: a shelf stopped while it
discharges, a claw cell while herbs lie on its pan; and a shelf that died mid-dose, whose
answer the stopping master does not wait for."""
import contextlib
import os
import signal
import threading
import time

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

from dispense_common.ledger import OUTCOME_CANCELLED, Ledger
from dispense_msgs.action import DispenseFromGallipot, FillPacketWithHerb
from tests.graph.cell_client import running_cell

pytestmark = pytest.mark.timeout(300)

POWDER = {"id": "RX-STOP-1", "prescriber": "Dr Lin", "kind": "granules", "doses": 1,
          "items": [{"medicine": "Chinese Angelica", "amount": 1.5, "unit": "g"},
                    {"medicine": "Dwarf Lilyturf Tuber", "amount": 1.5, "unit": "g"},
                    {"medicine": "Liquorice Root", "amount": 1.0, "unit": "g"}]}
HERB = {"id": "RX-STOP-2", "prescriber": "Dr Lin", "kind": "raw_herbs", "doses": 1, "formula": "test",
        "items": [{"medicine": "Barbary Wolfberry", "amount": 4, "unit": "mace"},
                  {"medicine": "川楝子", "amount": 1.5, "unit": "mace"}]}
CASES = {
    # cell file, order, the device's action, when to stop, what the record says is left
    "shelf discharging": ("config/powder_only_cell.yaml", POWDER, DispenseFromGallipot, "/shelf_1/dispense_from_gallipot",
                          lambda f: f.phase == DispenseFromGallipot.Goal.PHASE_DISCHARGING and f.grams >= 0.4,
                          "left in the spoon"),
    "herbs on the claw cell's pan": ("config/example_cell.yaml", HERB, FillPacketWithHerb, "/claw_cell/fill_packet_with_herb",
                                     lambda f: f.phase == FillPacketWithHerb.Goal.PHASE_WEIGHING
                                     and f.grams >= 1.0 and abs(f.grams - f.target_g) > 2.0,  # another cycle to come
                                     "are on the pan, not in packet"),
}


@contextlib.contextmanager
def cell_mid_dose(tmp_path, case: str):
    """The cell of CASES[case], once its device's feedback says the dose is where the case stops
    it: yields the launcher."""
    cell_file, order, action, server, now, _ = CASES[case]
    reached, seen = threading.Event(), []
    # Paced at 2 sim s per wall s: the stopped granule dose is 1.5 g, a few sim s of discharge,
    # and the stop must land before it ends even on a loaded machine.
    with running_cell(tmp_path, cell_file, rate=2.0) as (launcher, cell):
        cell.create_subscription(action.Impl.FeedbackMessage, f"{server}/_action/feedback",
                                 lambda msg: (seen.append(msg.feedback), reached.set() if now(msg.feedback) else None),
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        cell.submit(order)
        assert reached.wait(180.0), f"the dose never got that far: {seen}"
        yield launcher


def ledger_of(tmp_path, prescription_id: str):
    """(records, doses dispatched without a record, doses still planned) of the prescription."""
    ledger = Ledger(str(tmp_path / "state" / "ledger.sqlite"))
    try:
        return ledger.records(prescription_id), ledger.unresolved(prescription_id), ledger.pending(prescription_id)
    finally:
        ledger.close()


@pytest.mark.parametrize("case", CASES)
def test_a_cell_stopped_mid_dose_records_the_dose_with_what_it_weighed(tmp_path, case):
    order, left = CASES[case][1], CASES[case][5]
    with cell_mid_dose(tmp_path, case) as launcher:
        launcher.stop()

    records, unresolved, planned = ledger_of(tmp_path, order["id"])
    assert len(records) == 1 and not unresolved, (records, unresolved)
    assert len(planned) == len(order["items"]) - 1, planned
    record = records[0]
    assert record.outcome == OUTCOME_CANCELLED and left in record.error_text, record


def test_a_cell_stopped_after_a_shelf_died_mid_dose_does_not_wait_for_its_answer(tmp_path):
    """The master waited its whole stop_timeout_s (70 s) for the answer of a shelf whose process
    had been killed; it now stops once the graph has noticed the shelf gone (DDS's lease, about
    20 s), and the dose stays dispatched for the next start to ask the shelf about."""
    order = CASES["shelf discharging"][1]
    with cell_mid_dose(tmp_path, "shelf discharging") as launcher:
        shelf = dict(launcher.procs)["shelf_1/shelf_weigher"]
        os.killpg(shelf.pid, signal.SIGKILL)
        shelf.wait(timeout=10.0)
        stopping = time.monotonic()
        launcher.stop()
        stop_s = time.monotonic() - stopping

    master_log = (tmp_path / "logs" / "master.log").read_text()
    assert stop_s < 45.0, (stop_s, master_log[-2000:])
    assert "its device has left the graph" in master_log, master_log[-2000:]
    records, unresolved, planned = ledger_of(tmp_path, order["id"])
    assert not records and len(unresolved) == 1, (records, unresolved)
    assert len(planned) == len(order["items"]) - 1, planned
