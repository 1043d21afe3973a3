"""The ledger's account of one prescription (master_node.account), as `dispense show` prints it."""
import re

from dispense_common import errors
from dispense_common.ledger import OUTCOME_FAILED, OUTCOME_OK
from master_node.dispatcher import DeviceResult
from tests.unit.master_dispatch.test_dispatcher import GRANULES, FakeCell, angelica, answer_all, stores  # noqa: F401


def test_an_account_tells_each_dose_and_where_the_bowl_went(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit({**GRANULES, "doses": 1, "patient": "P-7"})
    filling = d.account("RX-G1")
    assert (filling.state, filling.patient, filling.doses_planned, filling.records) == ("accepted", "P-7", 3, [])
    first = cell.sent.pop(0)
    d.on_result(first, DeviceResult(errors.OK, measured_g=first.target_g + 0.02, device="/shelf_1"))
    assert d.account("RX-G1").bowl == "its bowl on cell 'powder', being filled"
    answer_all(cell, d, errors.STALL, "guide stalled twice")
    failed = d.account("RX-G1")
    assert failed.state == "failed" and "guide stalled twice" in failed.reason
    assert [r.outcome for r in failed.records] == [OUTCOME_OK] + [OUTCOME_FAILED] * (len(failed.records) - 1)
    assert failed.recorded == [d["updated"] for d in ledger.doses("RX-G1")]  # stored in planned order
    assert [(i["medicine"], i["amount"]) for i in failed.received["items"]] == [
        (i["medicine"], i["amount"]) for i in GRANULES["items"]]
    assert re.fullmatch(r"RX-G1 \(patient P-7\): failed; 3 of 3 doses recorded, 3\.78 g weighed, 2 failed; "
                        r"[^;]+: guide stalled twice; [^;]+: guide stalled twice; "
                        r"its bowl waits to be taken off cell 'powder' since "
                        r"\d{4}-\d\d-\d\d \d\d:\d\d", failed.summary()), failed.summary()
    d.exchange_bowl("powder", "RX-G1", "tech-7")
    assert re.search(r"its bowl taken off cell 'powder' by tech-7 at \d{4}-\d\d-\d\d \d\d:\d\d$",
                     d.account("RX-G1").summary())


def test_an_account_of_a_rejected_or_unknown_prescription(stores):
    formulary, ledger = stores
    d = FakeCell().dispatcher(formulary, ledger)
    d.submit({**angelica("RX-R"), "items": [{"medicine": "Unicorn Horn", "amount": 1.0, "unit": "g"}]})
    rejected = d.account("RX-R")
    assert rejected.state == "rejected" and rejected.doses_planned == 0 and rejected.bowl == ""
    assert rejected.summary().startswith("RX-R: rejected: ") and "Unicorn Horn" in rejected.summary()
    assert d.account("RX-NEVER") is None
