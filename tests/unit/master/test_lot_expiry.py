"""Lots' expiry dates: kept by refills, checked when a prescription is accepted and again when
each of its doses is sent, and shown in the inventory."""
import datetime
import shutil
import time

import pytest
import yaml

from dispense_common import errors
from dispense_common.ledger import OUTCOME_FAILED, OUTCOME_OK, Ledger
from master_node import safety
from master_node.dispatcher import FAILED, REJECTED, DeviceResult, Dispatcher
from master_node.formulary import DATA_DIR, Formulary, FormularyError
from master_node.validation import validate

NOON = time.mktime((2026, 12, 24, 12, 0, 0, 0, 0, -1))  # local time, as the pharmacy's date is
DAY_S = 86400.0
# Two granules on shelf 1: Mai Dong (slot 2) waits in that shelf's queue behind Dang Gui (slot 1).
RX = {"id": "RX-1", "kind": "granules", "doses": 3,
      "items": [{"medicine": "MAIDONG", "amount": 1.0, "unit": "g"},
                {"medicine": "DANGGUI", "amount": 1.0, "unit": "g"}]}


class Clock:
    def __init__(self):
        self.now = NOON

    def __call__(self):
        return self.now


@pytest.fixture
def clock():
    return Clock()


@pytest.fixture
def formulary(tmp_path, clock):
    f = Formulary(str(tmp_path / "formulary.sqlite"), clock=clock)
    yield f
    f.close()


def test_a_refill_records_its_lots_expiry_and_a_mixed_container_expires_with_its_earliest_lot(formulary):
    assert formulary.container("shelf_1/slot_1").expires == ""  # the example cell files give none
    formulary.decrement("shelf_1/slot_1", 300.0, "RX-0/0/0/0")
    box = formulary.refill("shelf_1/slot_1", 100.0, "L-2", "op", "2027-06-30")
    assert box.expires == "2027-06-30", "the seeded lot has no recorded date: the new lot's stands"
    box = formulary.refill("shelf_1/slot_1", 50.0, "L-3", "op", "2027-03-31")
    assert (box.lot, box.expires) == ("INITIAL-FILL, L-2, L-3", "2027-03-31")
    assert formulary.refill("shelf_1/slot_1", 50.0, "L-4", "op", "2028-01-31").expires == "2027-03-31"
    assert [r["expires"] for r in formulary.refills("shelf_1/slot_1")] == [
        "2027-06-30", "2027-03-31", "2028-01-31"]


def test_an_emptied_refill_writes_off_what_the_book_held_and_starts_the_lots_afresh(formulary):
    formulary.refill("shelf_1/slot_1", 1e-3, "L-OLD", "op", "2026-12-24", emptied=True)
    before = formulary.container("shelf_1/slot_1")
    box = formulary.refill("shelf_1/slot_1", 480.0, "L-NEW", "op", "2027-12-31", emptied=True)
    assert (box.stock_g, box.lot, box.expires) == (480.0, "L-NEW", "2027-12-31")
    discards = formulary._db.execute(
        "SELECT grams, lot, expires, operator FROM stock_moves WHERE kind = 'discard' ORDER BY id").fetchall()
    assert [tuple(d) for d in discards][-1] == (before.stock_g, "L-OLD", "2026-12-24", "op")


@pytest.mark.parametrize("expires,emptied,message", [
    ("2026-12-23", False, "lot L-9 expired on 2026-12-23; it may not go into the cell"),
    ("", False, "expiry date '' is not a date as YYYY-MM-DD"),
    ("31/12/2027", False, "expiry date '31/12/2027' is not a date"),
    ("2027-12-31", False, "capacity"),  # 100 g on top of a full 500 g gallipot
])
def test_refill_refusals_name_the_container_and_leave_the_stock(formulary, expires, emptied, message):
    with pytest.raises(FormularyError, match=message) as refused:
        formulary.refill("shelf_1/slot_1", 100.0, "L-9", "op", expires, emptied=emptied)
    assert "shelf_1/slot_1" in str(refused.value)
    assert formulary.stock("shelf_1/slot_1") == 500.0 and formulary.container("shelf_1/slot_1").lot == "INITIAL-FILL"


def test_a_cell_file_may_give_a_lots_expiry_date(tmp_path):
    data = tmp_path / "data"
    shutil.copytree(DATA_DIR, data)
    path = data / "powder_cell.yaml"
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    doc["gallipots"][0]["expires"] = datetime.date(2027, 5, 1)  # as YAML reads an unquoted date
    doc["gallipots"][1]["expires"] = "May 2027"
    path.write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")
    with pytest.raises(FormularyError, match="shelf_1/slot_2: expiry date 'May 2027' is not a date"):
        Formulary(":memory:", data_dir=data)
    del doc["gallipots"][1]["expires"]
    path.write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")
    assert Formulary(":memory:", data_dir=data).container("shelf_1/slot_1").expires == "2027-05-01"


def test_a_database_from_before_expiry_dates_is_migrated_with_none_known(tmp_path, clock):
    path = str(tmp_path / "formulary.sqlite")
    f = Formulary(path, clock=clock)
    f.decrement("shelf_1/slot_1", 100.0, "RX-1/0/0/0")
    f._db.execute("ALTER TABLE containers DROP COLUMN expires")
    f._db.execute("ALTER TABLE stock_moves DROP COLUMN expires")
    f.close()
    f = Formulary(path, clock=clock)
    assert f.stock("shelf_1/slot_1") == 400.0 and f.container("shelf_1/slot_1").expires == ""
    assert f.refill("shelf_1/slot_1", 50.0, "L-2", "op", "2027-01-31").expires == "2027-01-31"
    f.close()


def test_an_expired_lot_is_refused_by_name_and_a_near_one_warned_of(formulary, clock):
    formulary.refill("shelf_1/slot_1", 400.0, "L-7", "op", "2027-01-05", emptied=True)
    accepted = validate(RX, formulary)
    assert accepted.accepted
    assert ("shelf_1/slot_1 (GP-S1-1) holds lot L-7, which expires on 2027-01-05, in 12 days: replace the lot "
            "before then") in accepted.warnings
    clock.now += 11 * DAY_S
    assert "expires on 2027-01-05, tomorrow" in " ".join(validate(RX, formulary).warnings)
    clock.now += 2 * DAY_S
    rejected = validate(RX, formulary)
    assert not rejected.accepted and rejected.code == safety.EXPIRED and rejected.item == "DANGGUI"
    assert rejected.reason == ('item 2 "DANGGUI" (當歸 Chinese Angelica): shelf_1/slot_1 (GP-S1-1) holds lot L-7, '
                               "which expired on 2027-01-05: empty it and refill it from an unexpired lot "
                               "(dispense refill ... --emptied)")


def test_a_lot_past_its_date_when_its_dose_is_sent_is_not_dispensed_and_the_item_fails(tmp_path, formulary, clock):
    formulary.refill("shelf_1/slot_2", 400.0, "L-7", "op", "2026-12-24", emptied=True)
    sent, statuses, records = [], [], []
    ledger = Ledger(str(tmp_path / "ledger.sqlite"))
    d = Dispatcher(formulary, ledger, statuses.append, records.append, sent.append)
    assert d.submit(RX).state != REJECTED
    [first] = sent
    assert first.medicine_code == "DANGGUI", "Mai Dong waits behind it on shelf 1"
    clock.now += DAY_S  # the first dose took the shelf past midnight
    sent.clear()
    d.on_result(first, DeviceResult(errors.OK, "", measured_g=first.target_g, device="/shelf_1"))
    assert sent == [], "nothing is sent from the expired gallipot"
    assert [r.outcome for r in records] == [OUTCOME_OK, OUTCOME_FAILED]
    expired = records[1]
    assert expired.error_code == errors.EXPIRED and expired.measured_g == 0.0
    assert expired.error_text == ("not dispensed: shelf_1/slot_2 (GP-S1-2) holds lot L-7, which expired on "
                                  "2026-12-24; empty it and refill it from an unexpired lot")
    assert statuses[-1].state == FAILED and "expired on 2026-12-24" in statuses[-1].reason
    assert formulary.stock("shelf_1/slot_2") == 400.0
    ledger.close()
