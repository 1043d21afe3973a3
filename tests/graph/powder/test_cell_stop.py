"""A cell stopped in the middle of a dose (Ctrl-C or SIGTERM to the launcher, `make sim`) keeps
that dose's record: the shelf stops the dose and answers with what it weighed before the master
stops, and the master records it. Every node its own process, on simulated hardware."""
import threading

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

from dispense_common.ledger import OUTCOME_CANCELLED, Ledger
from dispense_msgs.action import DispenseFromGallipot
from tests.graph.cell_client import running_cell
from tests.graph.powder.test_powder_cell import granules

pytestmark = pytest.mark.timeout(240)
Feedback = DispenseFromGallipot.Impl.FeedbackMessage


def test_a_cell_stopped_mid_dose_records_the_dose_with_what_the_spoon_holds(tmp_path):
    discharging = threading.Event()
    with running_cell(tmp_path, rate=5.0) as (launcher, cell):
        def on_feedback(msg):
            if msg.feedback.phase == DispenseFromGallipot.Goal.PHASE_DISCHARGING and msg.feedback.grams >= 0.4:
                discharging.set()
        cell.create_subscription(Feedback, "/shelf_1/dispense_from_gallipot/_action/feedback", on_feedback,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        cell.submit(granules("RX-STOP-1", [("Chinese Angelica", 1.5, "g")], doses=1))
        assert discharging.wait(120.0), f"the dose never began discharging: {cell.statuses}"
        launcher.stop()

    ledger = Ledger(str(tmp_path / "state" / "ledger.sqlite"))
    try:
        records = ledger.records("RX-STOP-1")
        unresolved = ledger.unresolved("RX-STOP-1")
    finally:
        ledger.close()
    assert len(records) == 1 and not unresolved, (records, unresolved)
    record = records[0]
    assert record.outcome == OUTCOME_CANCELLED and record.measured_g == 0.0, record
    assert "left in the spoon" in record.error_text, record.error_text
