"""One bowl per prescription, over DDS: a powder cell's next granule prescription waits until an
operator confirms, with `dispense exchange-bowl`, that the last one's bowl was taken off the lift;
the lift then shows a clean bowl, and `dispense show` tells, from the master's ledger, who took it
(and `dispense trace-lot` finds the dose by its lot)."""
import os
import re
import subprocess
import time

import pytest

from dispense_msgs.msg import PrescriptionStatus
from tests.graph.cell_client import running_cell
from tests.graph.powder.test_powder_cell import granules
from tests.ros_graph import dispense_cli

pytestmark = pytest.mark.timeout(240)

FIRST = granules("RX-BOWL-1", [("Chinese Angelica", 0.8, "g")], doses=1)
SECOND = granules("RX-BOWL-2", [("Chinese Angelica", 0.6, "g")], doses=1)


def dispense(*args: str) -> subprocess.CompletedProcess:
    return dispense_cli(dict(os.environ), *args)


def test_the_next_prescription_waits_for_the_bowl_to_be_taken_away(tmp_path):
    with running_cell(tmp_path, bowl_operator=False) as (launcher, cell):
        cell.submit(FIRST)
        cell.submit(SECOND)
        done = cell.final(FIRST["id"], 150)
        assert done is not None and done.state == PrescriptionStatus.DONE, done
        assert "bowl ready" in done.reason and "exchange_bowl powder RX-BOWL-1" in done.reason
        deadline = time.monotonic() + 30
        while "WAITING_FOR_BOWL" not in [s.code for s in cell.statuses.get(SECOND["id"], [])]:
            assert time.monotonic() < deadline, cell.statuses.get(SECOND["id"])
            time.sleep(0.1)
        time.sleep(3.0)  # at 60x: three simulated minutes in which nothing of RX-BOWL-2 may move
        assert not cell.records_of(SECOND["id"]) and cell.bowl.prescription_id == FIRST["id"]

        wrong = dispense("exchange-bowl", "powder", SECOND["id"], "--operator", "tech-7")
        assert wrong.returncode == 1
        assert "holds 'RX-BOWL-1', not 'RX-BOWL-2'" in wrong.stderr, wrong.stderr
        right = dispense("exchange-bowl", "powder", FIRST["id"], "--operator", "tech-7")
        assert right.returncode == 0, right.stderr
        assert "bowl of RX-BOWL-1 taken off cell 'powder'" in right.stdout
        [record] = cell.records_of(FIRST["id"])
        shown = dispense("show", FIRST["id"])
        assert shown.returncode == 0, shown.stderr
        prescribed, _, _, table, summary = shown.stdout.splitlines()
        assert prescribed == "as prescribed by Dr Lin: granules, 1 dose: Chinese Angelica 0.8 g", prescribed
        assert table.split()[:2] == [record.dose_id, record.medicine.split()[0]], shown.stdout
        assert f"{record.measured_g:.2f}" in table and "OK" in table.split()
        # When the ledger stored it, by the master's clock, not the devices' simulated one.
        recorded = time.strptime(re.search(r"\d{4}-\d\d-\d\d \d\d:\d\d", table).group(), "%Y-%m-%d %H:%M")
        assert abs(time.time() - time.mktime(recorded)) < 600, table
        assert summary.startswith(f"RX-BOWL-1: done; 1 of 1 doses recorded, {record.measured_g:.2f} g weighed; "
                                  "its bowl taken off cell 'powder' by tech-7 at "), summary
        traced = dispense("trace-lot", record.lot)  # the example cell's first fill
        assert traced.returncode == 0, traced.stderr
        [row] = [line for line in traced.stdout.splitlines() if FIRST["id"] in line]
        recorded = time.strptime(" ".join(row.split()[:2]), "%Y-%m-%d %H:%M")
        assert abs(time.time() - time.mktime(recorded)) < 600, traced.stdout
        unknown = dispense("show", "RX-NEVER")
        assert unknown.returncode == 1 and "the ledger holds no prescription 'RX-NEVER'" in unknown.stderr

        second = cell.final(SECOND["id"], 150)
        assert second is not None and second.state == PrescriptionStatus.DONE, second
        assert cell.bowl.prescription_id == SECOND["id"]
        # Between the two, /lift/bowl showed the clean bowl the operator put on, which took RX-BOWL-2.
        shown = [(b.prescription_id, b.total_g) for b in cell.bowls if b.bowl_id == cell.bowl.bowl_id]
        assert shown[0] == ("", 0.0) and shown[-1][0] == SECOND["id"], shown
        assert all(b.bowl_id != cell.bowl.bowl_id for b in cell.bowls if b.prescription_id == FIRST["id"])
        assert [r.measured_g for r in cell.records_of(SECOND["id"])] == pytest.approx([cell.bowl.total_g])
        assert not launcher.check(), "a node died"
