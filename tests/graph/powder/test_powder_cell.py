"""The powder cell end to end over DDS, every node its own process, on simulated hardware.

Prescriptions in; dose records out; the bowl holds, against the simulation's ground truth,
what the records say; every rejection names its cause and nothing moves for it.
"""
import pytest

from dispense_msgs.msg import PrescriptionStatus
from tests.graph.cell_client import running_cell

pytestmark = pytest.mark.timeout(240)


def granules(pid, items, doses=3):
    return {"id": pid, "prescriber": "Dr Lin", "kind": "granules", "doses": doses,
            "items": [{"medicine": m, "amount": a, "unit": u} for m, a, u in items]}


GOOD = granules("RX-E2E-1", [("Chinese Angelica", 0.8, "g"), ("枸杞子", 1.0, "g"),
                             ("Dried Rehmannia Root", 1.2, "g")])
REJECTIONS = {
    "UNKNOWN_MEDICINE": granules("RX-BAD-1", [("Unicorn Horn", 1.0, "g")]),
    "UNKNOWN_UNIT": granules("RX-BAD-2", [("Chinese Angelica", 1.0, "cups")]),
    "BAD_AMOUNT": granules("RX-BAD-3", [("Chinese Angelica", -1.0, "g")]),
    "ABOVE_HARD_MAX": granules("RX-BAD-4", [("Chinese Angelica", 40.0, "g")]),
    "MALFORMED": granules("RX-BAD-5", [("Chinese Angelica", 1.0, "g")], doses=400),
}


def test_prescription_in_dose_records_out_bowl_matches_truth(tmp_path):
    with running_cell(tmp_path) as (launcher, cell):
        cell.submit(GOOD)
        for order in REJECTIONS.values():
            cell.submit(order)
        cell.submit(GOOD)  # the same id again: a duplicate

        for code, order in REJECTIONS.items():
            status = cell.final(order["id"], 30)
            assert status is not None and status.state == PrescriptionStatus.REJECTED, code
            assert status.code == code, (code, status.code, status.reason)
            named = "doses" if code == "MALFORMED" else order["items"][0]["medicine"]
            assert named in status.reason, (code, status.reason)
        final = cell.final(GOOD["id"], 200)
        assert final is not None and final.state == PrescriptionStatus.DONE, final
        assert "DUPLICATE_PRESCRIPTION" in [s.code for s in cell.statuses[GOOD["id"]]]

        records = cell.records_of(GOOD["id"])
        assert len(records) == 3
        for r in records:
            true_g = cell.truth.get((r.dose_id, "bowl"))
            assert true_g is not None, f"no ground truth for {r.dose_id}"
            assert abs(true_g - r.target_g) <= r.tolerance_g, (r.dose_id, true_g, r.target_g)
            assert r.within_tolerance and r.error_code == 0
        bowl = cell.bowl_of(GOOD["id"])
        assert bowl is not None and bowl.total_g == pytest.approx(sum(r.measured_g for r in records), abs=1e-6)
        bowl_truth = sum(g for (dose, dest), g in cell.truth.items()
                         if dest == "bowl" and dose.startswith(GOOD["id"]))
        assert bowl_truth == pytest.approx(sum(r.target_g for r in records), abs=0.3)
        # Nothing was dispensed for a rejected prescription.
        assert not any(r.prescription_id.startswith("RX-BAD") for r in cell.records.values())
        assert not launcher.check(), "a node died"
