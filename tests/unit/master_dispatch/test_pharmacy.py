"""Several cells under one master: each prescription goes whole to the least loaded cell that
holds it; a cell taken offline finishes what it began and its other work moves."""
import pytest

from dispense_common import errors
from dispense_common.ledger import Ledger
from master_node.dispatcher import ACCEPTED, DONE, FAILED, REJECTED, DeviceResult, Dispatcher
from master_node.formulary import Formulary

from .pharmacy import pharmacy_data


def granules(pid, medicines=("Chinese Angelica", "Barbary Wolfberry")):
    return {"id": pid, "kind": "granules", "doses": 1, "prescriber": "Dr Lin",
            "items": [{"medicine": m, "amount": 1.0, "unit": "g"} for m in medicines]}


def herbs(pid):
    return {"id": pid, "kind": "raw_herbs", "doses": 2, "prescriber": "Dr Lin",
            "items": [{"medicine": "Chinese Angelica", "amount": 3, "unit": "g"}]}


class Pharmacy:
    def __init__(self, tmp_path):
        self.formulary = Formulary(str(tmp_path / "formulary.sqlite"), data_dir=pharmacy_data(tmp_path))
        self.ledger = Ledger(str(tmp_path / "ledger.sqlite"))
        self.sent, self.statuses, self.records = [], [], []
        self.d = Dispatcher(self.formulary, self.ledger, self.statuses.append, self.records.append,
                            self.sent.append)

    def answer(self, pid=None):
        for goal in [g for g in self.sent if pid is None or g.prescription_id == pid]:
            self.sent.remove(goal)
            self.d.on_result(goal, DeviceResult(errors.OK, measured_g=goal.target_g, device=f"/{goal.queue}"))
        # An operator here takes every full bowl away at once (test_dispatcher.py has the waits).
        for cell, pid in self.d.bowls_waiting().items():
            self.d.exchange_bowl(cell, pid, "tech-7")

    def final(self, pid):
        return [s for s in self.statuses if s.prescription_id == pid][-1]

    def close(self):
        self.formulary.close()
        self.ledger.close()


@pytest.fixture
def pharmacy(tmp_path):
    p = Pharmacy(tmp_path)
    yield p
    p.close()


def test_the_master_knows_every_cell_and_queue(pharmacy):
    assert pharmacy.d.cells() == ["herb", "herb_b", "powder", "powder_b"]
    queues = {b.queue for b in pharmacy.formulary.containers()}
    assert queues == {"shelf_1", "shelf_2", "powder_b/shelf_1", "powder_b/shelf_2", "claw_cell", "herb_b/claw_cell"}


def test_prescriptions_spread_over_the_cells_and_run_at_once(pharmacy):
    for pid in ("RX-1", "RX-2", "RX-3"):
        assert pharmacy.d.submit(granules(pid)).state == ACCEPTED
    cells = {s.prescription_id: s.cell for s in pharmacy.statuses if s.state == ACCEPTED}
    assert cells == {"RX-1": "powder", "RX-2": "powder_b", "RX-3": "powder"}
    # one bowl per cell: both cells weigh at once, RX-3 waits for RX-1's bowl
    assert {g.prescription_id for g in pharmacy.sent} == {"RX-1", "RX-2"}
    assert {g.queue for g in pharmacy.sent if g.prescription_id == "RX-2"} == {"powder_b/shelf_1", "powder_b/shelf_2"}
    pharmacy.answer("RX-1")
    assert {g.prescription_id for g in pharmacy.sent} == {"RX-2", "RX-3"}
    pharmacy.answer()
    pharmacy.answer()
    assert all(pharmacy.final(pid).state == DONE for pid in ("RX-1", "RX-2", "RX-3"))
    b_records = [r for r in pharmacy.records if r.prescription_id == "RX-2"]
    assert all(r.container.startswith("powder_b/") for r in b_records) and len(b_records) == 2


def test_herb_prescriptions_go_to_the_other_herb_cell_too(pharmacy):
    pharmacy.d.submit(herbs("RX-H1"))
    pharmacy.d.submit(herbs("RX-H2"))
    assert {(g.prescription_id, g.queue, g.container) for g in pharmacy.sent} == {
        ("RX-H1", "claw_cell", "drawer_4"), ("RX-H2", "herb_b/claw_cell", "herb_b/drawer_4")}


def test_a_cell_taken_offline_finishes_what_it_began_and_its_other_work_moves(pharmacy):
    for pid in ("RX-1", "RX-2", "RX-3", "RX-4"):
        pharmacy.d.submit(granules(pid))
    assert pharmacy.final("RX-4").cell == "powder_b"  # waiting behind RX-2 for powder_b's bowl
    pharmacy.d.set_cell_online("powder_b", False)
    moved = pharmacy.final("RX-4")
    assert moved.state == ACCEPTED and moved.code == "MOVED" and moved.cell == "powder"
    assert moved.reason == ("moved to cell 'powder': cell 'powder_b' was taken offline; queued on cell 'powder' "
                            "behind RX-1 and 1 more: its bowl takes one prescription at a time")
    planned = pharmacy.ledger.doses("RX-4")
    assert all(not d["container"].startswith("powder_b/") for d in planned)
    assert any("moved to cell 'powder'" in t["note"] for t in pharmacy.ledger.transitions(planned[0]["dose_id"]))
    # a new prescription does not go to the offline cell, however idle
    pharmacy.d.submit(granules("RX-5"))
    assert pharmacy.final("RX-5").cell == "powder"
    for _ in range(5):
        pharmacy.answer()
    assert all(pharmacy.final(pid).state == DONE for pid in ("RX-1", "RX-2", "RX-3", "RX-4", "RX-5"))
    assert {r.container.split("/")[0] for r in pharmacy.records if r.prescription_id == "RX-2"} == {"powder_b"}
    assert {r.container.split("/")[0] for r in pharmacy.records if r.prescription_id == "RX-4"} == {"shelf_1", "shelf_2"}
    pharmacy.d.set_cell_online("powder_b", True)
    pharmacy.d.submit(granules("RX-6"))
    pharmacy.d.submit(granules("RX-7"))
    assert (pharmacy.final("RX-6").cell, pharmacy.final("RX-7").cell) == ("powder", "powder_b")


def test_a_shelf_out_of_service_moves_the_work_not_yet_begun_instead_of_failing_it(pharmacy):
    for pid in ("RX-1", "RX-2", "RX-3", "RX-4"):
        pharmacy.d.submit(granules(pid))
    pharmacy.d.out_of_service("powder_b/shelf_1", "powder_b/shelf_1 is out of service: stall")
    assert pharmacy.final("RX-4").cell == "powder" and pharmacy.final("RX-4").code == "MOVED"
    pharmacy.answer()  # RX-2's dose on powder_b/shelf_1 was in flight and is answered
    for _ in range(4):
        pharmacy.answer()
    assert pharmacy.final("RX-4").state == DONE
    # while the shelf is out, new work goes to the healthy cell
    pharmacy.d.submit(granules("RX-5"))
    assert pharmacy.final("RX-5").cell == "powder"


def test_with_every_cell_that_holds_it_offline_the_prescription_is_rejected_saying_so(pharmacy):
    pharmacy.d.set_cell_online("powder", False)
    pharmacy.d.set_cell_online("powder_b", False)
    update = pharmacy.d.submit(granules("RX-1"))
    assert update.state == REJECTED and "offline" in update.reason and "powder_b" in update.reason


def test_one_cell_weighs_the_whole_prescription(tmp_path):
    """A medicine stocked only in cell B and another only in cell A: no cell can take both."""
    data = pharmacy_data(tmp_path)
    import yaml
    path = data / "powder_cell_b.yaml"
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    doc["gallipots"] = [g for g in doc["gallipots"] if g["medicine"] != "DANGGUI"]
    path.write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")
    a = data / "powder_cell.yaml"
    doc = yaml.safe_load(a.read_text(encoding="utf-8"))
    doc["gallipots"] = [g for g in doc["gallipots"] if g["medicine"] != "GOUQIZI"]
    a.write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")
    formulary, ledger = Formulary(":memory:", data_dir=data), Ledger(str(tmp_path / "l.sqlite"))
    try:
        statuses = []
        d = Dispatcher(formulary, ledger, statuses.append, lambda r: None, lambda g: None)
        update = d.submit(granules("RX-1"))
        assert update.state == REJECTED and "one powder cell weighs the whole prescription" in update.reason
    finally:
        formulary.close()
        ledger.close()


def test_a_moved_prescription_resumes_on_its_new_cell_after_a_restart(tmp_path):
    p = Pharmacy(tmp_path)
    for pid in ("RX-1", "RX-2", "RX-3", "RX-4"):
        p.d.submit(granules(pid))
    p.d.set_cell_online("powder_b", False)
    p.close()
    again = Pharmacy(tmp_path)
    try:
        again.d.resume()
        assert {g.queue for g in again.sent if g.prescription_id == "RX-4"} <= {"shelf_1", "shelf_2"}
        for _ in range(5):
            again.answer()
        assert again.final("RX-4").state == DONE
        assert all(not r.container.startswith("powder_b/") for r in again.ledger.records("RX-4"))
    finally:
        again.close()


def test_work_no_other_cell_can_take_waits_for_its_offline_cell(pharmacy):
    pharmacy.d.submit(granules("RX-1"))
    pharmacy.d.submit(granules("RX-2"))  # powder_b
    pharmacy.d.submit(granules("RX-3"))  # powder, behind RX-1
    pharmacy.d.set_cell_online("powder_b", False)
    pharmacy.d.set_cell_online("powder", False)  # RX-3 has nowhere to go
    waiting = pharmacy.final("RX-3")
    assert waiting.code == "WAITING_FOR_CELL" and "'powder'" in waiting.reason
    pharmacy.answer()  # RX-1 and RX-2 had begun: they finish
    assert pharmacy.sent == [] and pharmacy.final("RX-1").state == DONE and pharmacy.final("RX-2").state == DONE
    pharmacy.d.set_cell_online("powder", True)
    assert {g.prescription_id for g in pharmacy.sent} == {"RX-3"}
    pharmacy.answer()
    assert pharmacy.final("RX-3").state == DONE


def test_work_waiting_for_its_offline_cell_is_not_told_a_queue_place_it_does_not_have(pharmacy):
    for pid in ("RX-1", "RX-2", "RX-3", "RX-4", "RX-5"):  # powder: 1, 3, 5; powder_b: 2, 4
        pharmacy.d.submit(granules(pid))
    assert "behind RX-1 and 1 more" in pharmacy.final("RX-5").reason
    pharmacy.d.set_cell_online("powder_b", False)
    pharmacy.d.set_cell_online("powder", False)
    pharmacy.answer()  # RX-1 and RX-2 finish; the places of RX-3, RX-5 and RX-4 on powder move up
    assert all(pharmacy.final(pid).code == "WAITING_FOR_CELL" for pid in ("RX-3", "RX-4", "RX-5"))
    pharmacy.d.set_cell_online("powder", True)
    assert pharmacy.final("RX-5").reason.endswith("queued on cell 'powder' behind RX-3: its bowl takes one "
                                                  "prescription at a time")


def test_a_moved_prescription_queues_behind_what_its_new_cell_already_has(pharmacy):
    """Moved at the back of the new cell's queues and of its order of arrival, so the bowl
    never waits for a prescription stuck behind another in a shelf's queue."""
    for pid in ("RX-1", "RX-2", "RX-3", "RX-4", "RX-5"):  # powder: 1, 3, 5; powder_b: 2, 4
        pharmacy.d.submit(granules(pid))
    pharmacy.d.set_cell_online("powder_b", False)
    assert pharmacy.final("RX-4").cell == "powder"
    for _ in range(6):
        pharmacy.answer()
    assert all(pharmacy.final(pid).state == DONE for pid in ("RX-1", "RX-2", "RX-3", "RX-4", "RX-5"))
    starts = {}
    for r in pharmacy.records:
        starts.setdefault(r.prescription_id, len(starts))
    assert starts["RX-5"] < starts["RX-4"]


def test_a_herb_cell_taken_offline_hands_its_waiting_herb_work_to_the_other(pharmacy):
    for pid in ("RX-H1", "RX-H2", "RX-H3", "RX-H4"):  # herb: 1, 3; herb_b: 2, 4
        pharmacy.d.submit(herbs(pid))
    assert pharmacy.final("RX-H4").cell == "herb_b"
    pharmacy.d.set_cell_online("herb_b", False)
    moved = pharmacy.final("RX-H4")
    assert moved.code == "MOVED" and moved.cell == "herb" and "offline" in moved.reason
    for _ in range(6):
        pharmacy.answer()
    assert all(pharmacy.final(pid).state == DONE for pid in ("RX-H1", "RX-H2", "RX-H3", "RX-H4"))
    assert {r.device for r in pharmacy.records if r.prescription_id == "RX-H2"} == {"/herb_b/claw_cell"}
    assert {r.device for r in pharmacy.records if r.prescription_id == "RX-H4"} == {"/claw_cell"}


def test_after_a_restart_the_prescription_a_cell_has_begun_keeps_its_bowl(tmp_path):
    """RX-3 moves to powder_b behind RX-4, which was received after it; RX-4 begins there and
    the master restarts with RX-4's doses in flight and both still "accepted". The order
    received alone would give RX-3 the bowl that holds RX-4's powders."""
    p = Pharmacy(tmp_path)
    for pid in ("RX-1", "RX-2", "RX-3", "RX-4"):
        p.d.submit(granules(pid))
    p.d.set_cell_online("powder", False)
    assert p.final("RX-3").code == "MOVED" and p.final("RX-3").cell == "powder_b"
    p.answer("RX-2")
    assert {g.prescription_id for g in p.sent if g.queue.startswith("powder_b/")} == {"RX-4"}
    in_flight = sorted(g.dose_id for g in p.sent if g.prescription_id == "RX-4")
    p.close()
    again = Pharmacy(tmp_path)
    try:
        again.d.resume()
        assert sorted(g.dose_id for g in again.sent if g.queue.startswith("powder_b/")) == in_flight
        again.answer("RX-4")
        assert {g.prescription_id for g in again.sent if g.queue.startswith("powder_b/")} == {"RX-3"}
        again.answer()
        assert again.final("RX-3").state == DONE and again.final("RX-4").state == DONE
    finally:
        again.close()


def test_a_prescription_sent_before_a_restart_is_not_moved_when_its_shelf_is_out_at_resume(tmp_path):
    """Its doses are queued again after the restart, but a shelf may have weighed them: it has
    begun, so it is not re-planned elsewhere (the ledger refuses to re-plan dispatched doses,
    and the master crashed at every start while the shelf stayed out)."""
    p = Pharmacy(tmp_path)
    p.d.submit(granules("RX-1"))
    p.close()
    again = Pharmacy(tmp_path)
    try:
        again.d.out_of_service("shelf_1", "shelf_1 is out of service: stall")
        again.d.resume()
        lost = again.ledger.records("RX-1")
        assert [r.container for r in lost] == ["shelf_1/slot_1"] and "unknown" in lost[0].error_text
        assert [g.queue for g in again.sent] == ["shelf_2"]
        again.answer()
        assert again.final("RX-1").state == FAILED
    finally:
        again.close()


def test_a_cell_offline_at_start_up_finishes_what_it_began_and_its_other_work_moves(tmp_path):
    p = Pharmacy(tmp_path)
    for pid in ("RX-1", "RX-2", "RX-3"):  # RX-1 begins on powder, RX-3 waits behind it
        p.d.submit(granules(pid))
    p.close()
    again = Pharmacy(tmp_path)
    try:
        again.d.set_cell_online("powder", False)  # as the master applies offline_cells, before resume
        again.d.resume()
        assert again.final("RX-3").code == "MOVED" and again.final("RX-3").cell == "powder_b"
        assert {g.prescription_id for g in again.sent} == {"RX-1", "RX-2"}
        for _ in range(3):
            again.answer()
        assert all(again.final(pid).state == DONE for pid in ("RX-1", "RX-2", "RX-3"))
    finally:
        again.close()


def test_a_prescription_is_not_moved_to_a_cell_whose_shelf_is_out_too(pharmacy):
    pharmacy.d.out_of_service("shelf_1", "shelf_1 is out of service: stall")
    pharmacy.d.out_of_service("powder_b/shelf_1", "powder_b/shelf_1 is out of service: stall")
    pharmacy.d.submit(granules("RX-1"))
    assert [g.queue for g in pharmacy.sent] == ["shelf_2"], "nothing goes to a shelf out of service"
    assert not any(s.code == "MOVED" for s in pharmacy.statuses)
    failed = pharmacy.ledger.records("RX-1")
    assert len(failed) == 1 and "not dispensed" in failed[0].error_text and "stall" in failed[0].error_text


def test_a_prescription_rejected_while_no_cell_could_take_it_is_taken_when_sent_again(pharmacy):
    pharmacy.d.set_cell_online("powder", False)
    pharmacy.d.set_cell_online("powder_b", False)
    refused = pharmacy.d.submit(granules("RX-9"))
    assert refused.state == REJECTED and "send it again" in refused.reason
    pharmacy.d.set_cell_online("powder", True)
    again = pharmacy.d.submit(granules("RX-9"))
    assert again.state == ACCEPTED, again.reason
    assert pharmacy.d.submit(granules("RX-9")).code == "DUPLICATE_PRESCRIPTION"  # now it is a copy
    pharmacy.answer()
    assert pharmacy.final("RX-9").state == DONE
    assert [r["reason"] for r in pharmacy.ledger.rejections("RX-9")] == [refused.reason]


def test_a_new_prescription_goes_to_the_cell_with_a_clean_bowl_before_one_whose_bowl_waits(tmp_path):
    p = Pharmacy(tmp_path)
    try:
        p.d.submit(granules("RX-1"))
        for goal in list(p.sent):  # RX-1 done on cell powder; nobody has taken its bowl yet
            p.sent.remove(goal)
            p.d.on_result(goal, DeviceResult(errors.OK, measured_g=goal.target_g, device=f"/{goal.queue}"))
        assert p.d.bowls_waiting() == {"powder": "RX-1"}
        p.d.submit(granules("RX-2"))
        assert p.final("RX-2").cell == "powder_b" and {g.prescription_id for g in p.sent} == {"RX-2"}
    finally:
        p.close()


def test_a_restarted_master_tells_again_which_prescriptions_moved(tmp_path):
    p = Pharmacy(tmp_path)
    for pid in ("RX-1", "RX-2", "RX-3", "RX-4"):  # powder: 1, 3; powder_b: 2, 4
        p.d.submit(granules(pid))
    p.d.set_cell_online("powder_b", False)
    before = {s.prescription_id: s for s in p.statuses}
    assert before["RX-4"].code == "MOVED" and before["RX-3"].reason, "the fixture needs a move and a warning"
    p.close()
    again = Pharmacy(tmp_path)
    try:
        again.d.resume()
        assert {s.prescription_id: s for s in again.statuses} == before
    finally:
        again.close()
