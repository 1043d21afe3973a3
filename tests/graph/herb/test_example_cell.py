"""The whole example cell over DDS, every node its own process, on simulated hardware:
both machines, the diagnostics of every device, a small raw-herb order into packets against
ground truth, and a FHIR MedicationRequest from the HIS intake dispensed as granules."""
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray

from dispense_msgs.msg import PrescriptionStatus
from tests.graph.cell_client import running_cell
from tests.ros_graph import running

pytestmark = pytest.mark.timeout(600)
ROOT = pathlib.Path(__file__).resolve().parents[3]
DEVICES = {"shelf_1/shelf_weigher", "shelf_2/shelf_weigher", "lift/lift", "claw_cell/claw_cell"}

HERBS = {"id": "RX-HERB-E2E", "prescriber": "Dr Lin", "kind": "raw_herbs", "doses": 2, "formula": "test",
         "items": [{"medicine": "Barbary Wolfberry", "amount": 4, "unit": "mace"},
                   {"medicine": "川楝子", "amount": 1.5, "unit": "mace"}]}


def test_example_cell_diagnostics_herbs_and_fhir(tmp_path):
    with running_cell(tmp_path, "config/example_cell.yaml") as (launcher, cell):
        seen = {}
        cell.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda m: seen.update({s.hardware_id.lstrip("/"): s for s in m.status}), 50)
        cell.submit(HERBS)

        inbox = tmp_path / "inbox"
        inbox.mkdir()
        intake = [sys.executable, "-m", "dispense_tools.his_intake", "--ros-args", "-p", f"watch_dir:={inbox}",
                  "-p", "poll_period_s:=0.2"]
        with running(intake, dict(os.environ), lifetime_s=300, cwd=ROOT):
            example = ROOT / "examples" / "fhir" / "gan_cao_granules.medicationrequest.json"
            shutil.copy(example, inbox / "order.json")
            fhir_id = json.loads(example.read_text())["identifier"][0]["value"]
            fhir = cell.final(fhir_id, 300)
        assert fhir is not None and fhir.state == PrescriptionStatus.DONE, fhir

        # The operator's command line drives an order end to end with progress shown.
        order = tmp_path / "order.yaml"
        order.write_text(yaml.safe_dump({"id": "RX-CLI-E2E", "prescriber": "Dr Lin", "kind": "granules",
                                         "doses": 2, "items": [{"medicine": "Radix Glehniae", "amount": 0.6,
                                                                "unit": "g"}]}))
        cli = subprocess.run([sys.executable, "-m", "dispense_tools.cli", "submit", str(order), "--timeout", "30",
                              "--watch"], capture_output=True, text=True, timeout=400, cwd=ROOT,
                             env=dict(os.environ))
        assert cli.returncode == 0, cli.stdout + cli.stderr
        assert "RX-CLI-E2E: DONE" in cli.stdout and "shelf_1" in cli.stdout, cli.stdout

        final = cell.final(HERBS["id"], 400)
        assert final is not None and final.state == PrescriptionStatus.DONE, final
        records = cell.records_of(HERBS["id"])
        assert len(records) == 4  # two herbs x two packets
        for r in records:
            true_g = sum(g for (dose, dest), g in cell.truth.items() if dose == r.dose_id and dest.startswith("packet"))
            assert abs(true_g - r.target_g) <= r.tolerance_g, (r.dose_id, true_g, r.target_g)
            assert r.grasps >= 1 and r.error_code == 0
        # /claw_cell/packets said what each packet held, as the records have it, until the
        # client (a BowlOperator) took the packets off; then it showed empty ones.
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (cell.turntables and not cell.turntables[-1].packets):
            time.sleep(0.2)
        held = cell.packets_of(HERBS["id"])
        assert held is not None and sorted(p.packet_index for p in held.packets) == sorted(
            {r.packet_index for r in records})
        for p in held.packets:
            mine = [r for r in records if r.packet_index == p.packet_index]
            assert sorted(p.dose_ids) == [r.dose_id for r in mine]
            assert sorted(zip(p.dose_ids, p.medicines, p.grams)) == [
                (r.dose_id, r.medicine, r.measured_g) for r in mine]
            assert abs(p.total_g - sum(r.measured_g for r in mine)) < 1e-9
        emptied = cell.turntables[-1]
        assert not emptied.packets and not emptied.prescription_id and emptied.turntable_id != held.turntable_id

        deadline = time.monotonic() + 10
        while not DEVICES <= set(seen) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert DEVICES <= set(seen), f"no diagnostics from {DEVICES - set(seen)}"
        for device in DEVICES:
            keys = {kv.key for kv in seen[device].values}
            assert {"port", "firmware version", "homed", "last error"} <= keys, (device, keys)
            if device != "lift/lift":  # full containers after this small order
                assert {kv.key: kv.value for kv in seen[device].values}["stock low"] == "none", device
        assert not launcher.check(), "a node died"
