import os
import pathlib
import signal
import sqlite3
import subprocess
import sys

import pytest

from dispense_common.ledger import (OUTCOME_CANCELLED, OUTCOME_FAILED, OUTCOME_OK,
                                    OUTCOME_OUT_OF_TOLERANCE, DatabaseFileError, DoseRecord, Ledger,
                                    LedgerError)
from master_node.planning import Goal, plan
from master_node.validation import validate
from tests.unit.master.rx_samples import yi_guan_jian

REPO = pathlib.Path(__file__).resolve().parents[3]


def goal(dose_id, target=9.375, container="drawer_1"):
    pid, item, packet, part = dose_id.split("/")
    return {"dose_id": dose_id, "item_index": int(item), "packet_index": int(packet),
            "part": int(part), "medicine_code": "MAIDONG", "container": container,
            "target_g": target, "tolerance_g": 2.0}


def record(dose_id, outcome=OUTCOME_OK, measured=9.4, **kw):
    pid, item, packet, _ = dose_id.split("/")
    return DoseRecord(dose_id=dose_id, prescription_id=pid, item_index=int(item),
                      packet_index=int(packet), medicine="MAIDONG", container="drawer_1",
                      device="/claw_cell", target_g=9.375, measured_g=measured, tolerance_g=2.0,
                      within_tolerance=abs(measured - 9.375) <= 2.0, outcome=outcome, **kw)


@pytest.fixture
def ledger(tmp_path):
    led = Ledger(str(tmp_path / "ledger.db"), clock=lambda: 100.0)
    led.add_prescription("RX-1", {"id": "RX-1"}, state="accepted")
    yield led
    led.close()


def test_database_is_wal_with_full_sync(ledger, tmp_path):
    other = sqlite3.connect(str(tmp_path / "ledger.db"))
    assert other.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    other.close()
    assert ledger._db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL


def test_prescriptions_are_stored_once(ledger):
    assert ledger.knows("RX-1") and not ledger.knows("RX-2")
    assert not ledger.add_prescription("RX-1", {"id": "RX-1", "other": True})
    assert ledger.prescription("RX-1")["received"] == {"id": "RX-1"}
    ledger.set_prescription_state("RX-1", "in_progress")
    assert [p["id"] for p in ledger.prescriptions("in_progress")] == ["RX-1"]
    with pytest.raises(LedgerError):
        ledger.set_prescription_state("RX-1", "half-done")
    with pytest.raises(LedgerError):
        ledger.set_prescription_state("RX-404", "done")


def test_planning_the_same_doses_twice_keeps_one_each(ledger):
    goals = [goal(f"RX-1/0/{p}/0") for p in range(3)]
    assert ledger.add_doses("RX-1", goals) == 3
    assert ledger.add_doses("RX-1", goals + [goal("RX-1/1/0/0")]) == 1
    assert [g["dose_id"] for g in ledger.pending("RX-1")] == [
        "RX-1/0/0/0", "RX-1/0/1/0", "RX-1/0/2/0", "RX-1/1/0/0"]


def test_doses_of_an_unknown_prescription_are_refused(ledger):
    with pytest.raises(LedgerError):
        ledger.add_doses("RX-404", [goal("RX-404/0/0/0")])


def test_dispatch_then_record_closes_the_dose(ledger):
    ledger.add_doses("RX-1", [goal("RX-1/0/0/0")])
    assert ledger.dispatch("RX-1/0/0/0")
    assert not ledger.dispatch("RX-1/0/0/0")  # already sent: must not be sent again
    assert [g["dose_id"] for g in ledger.unresolved()] == ["RX-1/0/0/0"]
    assert ledger.record(record("RX-1/0/0/0"))
    assert ledger.dose_state("RX-1/0/0/0") == "done"
    assert ledger.unresolved() == [] and ledger.pending() == []
    assert [(t["from_state"], t["to_state"]) for t in ledger.transitions("RX-1/0/0/0")] == [
        ("", "planned"), ("planned", "dispatched"), ("dispatched", "done")]


def test_recording_twice_keeps_the_first_record(ledger):
    ledger.add_doses("RX-1", [goal("RX-1/0/0/0")])
    ledger.dispatch("RX-1/0/0/0")
    assert ledger.record(record("RX-1/0/0/0", measured=9.4))
    assert not ledger.record(record("RX-1/0/0/0", measured=12.0))
    (only,) = ledger.records("RX-1")
    assert only.measured_g == 9.4


def test_a_record_the_database_cannot_store_is_an_error_not_a_duplicate(ledger):
    ledger.add_doses("RX-1", [goal("RX-1/0/0/0")])
    ledger.dispatch("RX-1/0/0/0")
    with pytest.raises(sqlite3.IntegrityError):  # SQLite stores NaN as NULL
        ledger.record(record("RX-1/0/0/0", measured=float("nan")))
    assert ledger.dose_state("RX-1/0/0/0") == "dispatched" and ledger.records("RX-1") == []


@pytest.mark.parametrize("outcome,state", [(OUTCOME_OK, "done"), (OUTCOME_OUT_OF_TOLERANCE, "done"),
                                           (OUTCOME_FAILED, "failed"), (OUTCOME_CANCELLED, "failed")])
def test_outcome_decides_done_or_failed(ledger, outcome, state):
    ledger.add_doses("RX-1", [goal("RX-1/0/0/0")])
    ledger.dispatch("RX-1/0/0/0")
    ledger.record(record("RX-1/0/0/0", outcome=outcome))
    assert ledger.dose_state("RX-1/0/0/0") == state


def test_record_of_an_unplanned_dose_or_unknown_outcome_is_refused(ledger):
    with pytest.raises(LedgerError):
        ledger.record(record("RX-1/9/9/9"))
    ledger.add_doses("RX-1", [goal("RX-1/0/0/0")])
    with pytest.raises(LedgerError):
        ledger.record(record("RX-1/0/0/0", outcome=7))
    with pytest.raises(LedgerError):
        ledger.dispatch("RX-1/8/8/8")


def test_record_keeps_every_field(ledger):
    ledger.add_doses("RX-1", [goal("RX-1/0/0/0")])
    rec = record("RX-1/0/0/0", outcome=OUTCOME_OUT_OF_TOLERANCE, measured=11.9, true_g=11.87,
                 container_tag="DR-1", lot="LOT-3", grasps=2, discharge_time_s=0.0,
                 device_time_s=41.5, start=10.0, end=51.5, error_code=0, error_text="")
    ledger.record(rec)
    assert ledger.records() == [rec]
    ledger.add_doses("RX-1", [goal("RX-1/0/1/0")])
    ledger.record(record("RX-1/0/1/0"))
    assert ledger.records()[1].true_g is None


def test_reserved_grams_count_planned_and_dispatched_doses(ledger):
    ledger.add_doses("RX-1", [goal("RX-1/0/0/0", 10.0), goal("RX-1/0/1/0", 10.0),
                              goal("RX-1/1/0/0", 4.0, container="drawer_2")])
    ledger.dispatch("RX-1/0/0/0")
    ledger.record(record("RX-1/0/1/0"))
    assert ledger.reserved_grams() == {"drawer_1": 10.0, "drawer_2": 4.0}


def test_a_plan_goes_into_the_ledger_and_back(formulary, tmp_path):
    led = Ledger(str(tmp_path / "l.db"))
    result = validate(yi_guan_jian(rx_id="YGJ"), formulary, is_known=led.knows)
    assert led.add_prescription("YGJ", result.prescription.to_dict(), state="accepted")
    goals = plan(result).goals
    assert led.add_doses("YGJ", goals) == 30
    assert [Goal(**g) for g in led.pending("YGJ")] == goals
    assert validate(yi_guan_jian(rx_id="YGJ"), formulary, is_known=led.knows).code == "DUPLICATE_PRESCRIPTION"
    led.close()


_WORKER = """
import sys
from dispense_common.ledger import DoseRecord, Ledger
path, n = sys.argv[1], int(sys.argv[2])
led = Ledger(path)
led.add_prescription("RX-K", {"id": "RX-K"}, state="accepted")
led.add_doses("RX-K", [{"dose_id": f"RX-K/{i}/0/0", "item_index": i, "packet_index": 0,
                        "part": 0, "medicine_code": "MAIDONG", "container": "drawer_1",
                        "target_g": 1.0, "tolerance_g": 0.2} for i in range(n)])
resend = led.unresolved("RX-K")  # as the master resumes: sent again first, under the same dose id
for goal in resend + led.pending("RX-K"):
    if goal not in resend and not led.dispatch(goal["dose_id"]):
        continue
    led.record(DoseRecord(goal["dose_id"], "RX-K", goal["item_index"], 0, "MAIDONG", "drawer_1",
                          "/sim", 1.0, 1.01, 0.2, True, 0))
    print(goal["dose_id"], flush=True)
"""


def _run_worker(path, n, kill_after=None):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", _WORKER, path, str(n)], stdout=subprocess.PIPE,
                            text=True, env=env)
    printed = []
    for line in proc.stdout:
        printed.append(line.strip())
        if kill_after is not None and len(printed) >= kill_after:
            proc.send_signal(signal.SIGKILL)
            break
    proc.stdout.close()
    proc.wait(timeout=30)
    return printed, proc.returncode


def test_resume_after_sigkill_loses_and_duplicates_nothing(tmp_path):
    path, n = str(tmp_path / "ledger.db"), 300
    printed, code = _run_worker(path, n, kill_after=40)
    assert code == -signal.SIGKILL

    led = Ledger(path)
    done = {r.dose_id for r in led.records("RX-K")}
    assert set(printed) <= done  # every dose reported finished is in the ledger
    states = [d["state"] for d in led.doses("RX-K")]
    assert len(states) == n and states.count("done") == len(done)
    unresolved = led.unresolved("RX-K")
    assert len(unresolved) <= 1  # at most the dose in flight when the process died
    led.close()

    _run_worker(path, n)
    led = Ledger(path)
    records = led.records("RX-K")
    assert sorted(r.dose_id for r in records) == sorted(f"RX-K/{i}/0/0" for i in range(n))
    assert {d["state"] for d in led.doses("RX-K")} == {"done"}
    led.close()


def test_a_prescription_is_planned_again_only_before_any_dose_left(ledger):
    ledger.add_doses("RX-1", [goal("RX-1/0/0/0"), goal("RX-1/0/1/0")])
    ledger.replan("RX-1", [goal("RX-1/0/0/0", container="b/drawer_1"), goal("RX-1/0/1/0", container="b/drawer_1")],
                  "moved to cell 'herb_b'")
    assert {d["container"] for d in ledger.doses("RX-1")} == {"b/drawer_1"}
    assert ledger.reserved_grams() == {"b/drawer_1": pytest.approx(2 * 9.375)}
    assert ledger.transitions("RX-1/0/0/0")[-1]["note"] == "moved to cell 'herb_b'"
    with pytest.raises(LedgerError):  # not the same doses
        ledger.replan("RX-1", [goal("RX-1/0/0/0")], "moved")
    ledger.dispatch("RX-1/0/0/0")
    with pytest.raises(LedgerError):  # one has gone to a device
        ledger.replan("RX-1", [goal("RX-1/0/0/0"), goal("RX-1/0/1/0")], "moved")


def test_a_rejected_prescription_may_come_again_and_its_rejections_are_kept(ledger):
    assert ledger.add_prescription("RX-2", {"id": "RX-2", "doses": 9}, state="rejected", reason="no stock")
    assert ledger.knows("RX-2") and not ledger.holds("RX-2") and ledger.holds("RX-1")
    assert ledger.add_prescription("RX-2", {"id": "RX-2", "doses": 9}, state="rejected", reason="still none")
    assert ledger.add_prescription("RX-2", {"id": "RX-2", "doses": 7}, state="accepted")
    assert ledger.prescription("RX-2")["state"] == "accepted" and ledger.prescription("RX-2")["received"]["doses"] == 7
    assert not ledger.add_prescription("RX-2", {"id": "RX-2", "doses": 1}, state="rejected", reason="copy")
    assert ledger.prescription("RX-2")["state"] == "accepted"
    assert [(r["reason"], r["received"]["doses"]) for r in ledger.rejections("RX-2")] == [
        ("no stock", 9), ("still none", 9)]


@pytest.mark.parametrize("damage", ["garbage", "truncated", "unreadable folder"])
def test_a_ledger_that_cannot_be_opened_names_its_file(tmp_path, damage):
    """SQLite says 'file is not a database' or 'database disk image is malformed', not which."""
    path = tmp_path / "ledger.sqlite"
    ledger = Ledger(str(path))
    for k in range(200):
        ledger.add_prescription(f"RX-{k}", {"id": f"RX-{k}", "notes": "x" * 200}, state="accepted")
    ledger.close()
    if damage == "garbage":
        path.write_bytes(b"not a ledger" * 1000)
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[:len(path.read_bytes()) // 2])
    else:
        path = tmp_path / "missing" / "ledger.sqlite"
    with pytest.raises(DatabaseFileError, match=f"cannot use the database {path}: .*move it aside"):
        Ledger(str(path))


def test_prescriptions_keep_the_order_they_came_in_whatever_the_clock_says(tmp_path):
    """A restarted master resumes waiting prescriptions in this order; a clock stepped back
    (NTP) put a later one first."""
    now = [1000.0]
    ledger = Ledger(str(tmp_path / "ledger.sqlite"), clock=lambda: now[0])
    for pid, t, state in (("RX-A", 1000.0, "accepted"), ("RX-R", 1200.0, "rejected"), ("RX-B", 2000.0, "accepted"),
                          ("RX-C", 1500.0, "accepted"), ("RX-R", 1600.0, "accepted")):
        now[0] = t
        ledger.add_prescription(pid, {"id": pid}, state=state)
    assert [p["id"] for p in ledger.prescriptions("accepted")] == ["RX-A", "RX-B", "RX-C", "RX-R"]
    assert [r["prescription_id"] for r in ledger.rejections()] == ["RX-R"]
    ledger.close()


def test_the_last_exchange_of_each_cell_is_what_a_starting_master_publishes_again(tmp_path):
    now = [100.0]
    ledger = Ledger(str(tmp_path / "ledger.sqlite"), clock=lambda: now[0])
    for cell, pid, operator in [("powder", "RX-1", "op_wu"), ("herb", "RX-2", "op_li"), ("powder", "RX-3", "op_li")]:
        ledger.bowl_begun(cell, pid)
        ledger.bowl_ready(pid)
        now[0] += 10.0
        assert ledger.bowl_exchanged(cell, pid, operator)
    ledger.bowl_begun("powder", "RX-4")  # on the lift now, not exchanged
    ledger.bowl_ready("RX-4")
    assert ledger.last_exchanges() == [
        {"cell": "herb", "prescription_id": "RX-2", "operator_id": "op_li", "exchanged": 120.0},
        {"cell": "powder", "prescription_id": "RX-3", "operator_id": "op_li", "exchanged": 130.0}]
    assert Ledger(str(tmp_path / "empty.sqlite")).last_exchanges() == []
