"""The master's order book over fake devices: queues, records, statuses, stock, resume."""
import pytest

from dispense_common import errors
from dispense_common.ledger import OUTCOME_FAILED, OUTCOME_OK, Ledger
from master_node.dispatcher import DONE, FAILED, IN_PROGRESS, REJECTED, DeviceResult, Dispatcher
from master_node.formulary import Formulary, FormularyError
from master_node.node import lot_summary, record_msg

GRANULES = {"id": "RX-G1", "kind": "granules", "doses": 9, "prescriber": "Dr Lin",
            "items": [{"medicine": "Chinese Angelica", "amount": 1.0, "unit": "g"},
                      {"medicine": "Barbary Wolfberry", "amount": 1.2, "unit": "g"},
                      {"medicine": "Dried Rehmannia Root", "amount": 1.5, "unit": "g"}]}


class FakeCell:
    """Collects what the dispatcher sends and answers on request."""

    def __init__(self):
        self.sent, self.statuses, self.records = [], [], []

    def dispatcher(self, formulary, ledger):
        return Dispatcher(formulary, ledger, self.statuses.append, self.records.append,
                          self.sent.append)


@pytest.fixture
def stores(tmp_path):
    formulary = Formulary(str(tmp_path / "formulary.sqlite"))
    ledger = Ledger(str(tmp_path / "ledger.sqlite"))
    yield formulary, ledger
    formulary.close()
    ledger.close()


def answer_all(cell, dispatcher, error_code=errors.OK, error_msg=""):
    while cell.sent:
        goal = cell.sent.pop(0)
        dispatcher.on_result(goal, DeviceResult(error_code, error_msg, measured_g=goal.target_g + 0.03,
                                                device=f"/{goal.queue}"))


def test_granules_run_on_each_shelf_in_parallel_and_finish(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(GRANULES)
    assert {g.queue for g in cell.sent} == {"shelf_1", "shelf_2"}, "both shelves start at once"
    stock_before = formulary.stock("shelf_1/slot_1")
    answer_all(cell, d)
    assert [s.state for s in cell.statuses][-1] == DONE
    assert IN_PROGRESS in [s.state for s in cell.statuses]
    assert len(cell.records) == 3 and all(r.outcome == OUTCOME_OK for r in cell.records)
    assert formulary.stock("shelf_1/slot_1") == pytest.approx(stock_before - 9.03)
    assert len(ledger.records("RX-G1")) == 3


def test_rejection_names_the_item_and_is_kept(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    bad = dict(GRANULES, id="RX-BAD", items=[{"medicine": "Unicorn Horn", "amount": 1, "unit": "g"}])
    update = d.submit(bad)
    assert update.state == REJECTED and "Unicorn Horn" in update.reason
    assert cell.sent == []
    assert ledger.prescription("RX-BAD")["state"] == "rejected"
    assert d.submit(GRANULES).state != REJECTED
    assert d.submit(GRANULES).code == "DUPLICATE_PRESCRIPTION"


def test_empty_gallipot_fails_the_item_and_zeroes_its_stock(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(GRANULES)
    angelica = next(g for g in cell.sent if g.medicine_code == "DANGGUI")
    cell.sent.remove(angelica)
    d.on_result(angelica, DeviceResult(errors.EMPTY, "shelf_1 slot 1: no weight gain in 20 s",
                                       measured_g=0.0, device="/shelf_1"))
    answer_all(cell, d)
    final = cell.statuses[-1]
    assert final.state == FAILED and "no weight gain" in final.reason
    assert formulary.stock(angelica.container) == 0
    failed = [r for r in cell.records if r.outcome == OUTCOME_FAILED]
    assert [r.dose_id for r in failed] == [angelica.dose_id]


def test_resume_after_restart_resends_unfinished_doses_once(stores, tmp_path):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(GRANULES)
    first = cell.sent.pop(0)
    d.on_result(first, DeviceResult(errors.OK, measured_g=first.target_g, device="/x"))
    in_flight = {g.dose_id for g in cell.sent}

    restarted = FakeCell()
    d2 = restarted.dispatcher(formulary, ledger)  # a new master on the same ledger
    assert d2.resume() == 2  # the dose in flight and the one queued behind the first
    resent = []
    while restarted.sent:
        goal = restarted.sent.pop(0)
        resent.append(goal.dose_id)
        d2.on_result(goal, DeviceResult(errors.OK, measured_g=goal.target_g + 0.03, device=f"/{goal.queue}"))
    assert len(resent) == len(set(resent)) == 2  # each unfinished dose once
    assert in_flight <= set(resent) and first.dose_id not in resent
    assert len(ledger.records("RX-G1")) == 3
    assert restarted.statuses[-1].state == DONE


def test_a_dose_sent_before_a_restart_is_not_called_undispensed_when_its_device_is_out_of_service(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(GRANULES)
    sent_to_shelf_2 = next(g for g in cell.sent if g.queue == "shelf_2")
    planned_for_shelf_2 = {g["dose_id"] for g in ledger.pending("RX-G1") if g["queue"] == "shelf_2"}
    assert planned_for_shelf_2, "the fixture needs a second dose waiting on shelf 2"

    restarted = FakeCell()
    d2 = restarted.dispatcher(formulary, ledger)
    d2.out_of_service("shelf_2", "shelf_2 is out of service: the spoon reads +2.48 g")
    d2.resume()
    records = {r.dose_id: r for r in restarted.records}
    begun = records[sent_to_shelf_2.dose_id]  # the shelf may have begun it, or poured it
    assert begun.error_code == errors.DISCONNECTED and "check the bowl" in begun.error_text
    assert "spoon reads" in begun.error_text
    for dose_id in planned_for_shelf_2:  # no device ever had these
        assert records[dose_id].error_code == errors.DEVICE_FAULT
        assert records[dose_id].error_text.startswith("not dispensed: ")


def test_granule_prescriptions_take_the_one_bowl_in_turn(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    second = {**GRANULES, "id": "RX-G2", "doses": 1}
    d.submit({**GRANULES, "doses": 1})
    d.submit(second)
    # Shelf 1 has two doses of RX-G1, shelf 2 one: when shelf 2 is done, it waits for the bowl.
    first_round = [g.prescription_id for g in cell.sent]
    assert first_round == ["RX-G1", "RX-G1"]
    shelf_2 = next(g for g in cell.sent if g.queue == "shelf_2")
    cell.sent.remove(shelf_2)
    d.on_result(shelf_2, DeviceResult(errors.OK, measured_g=shelf_2.target_g, device="/shelf_2"))
    assert not any(g.prescription_id == "RX-G2" for g in cell.sent), "RX-G2 poured into RX-G1's bowl"
    while any(g.prescription_id == "RX-G1" for g in cell.sent):
        goal = next(g for g in cell.sent if g.prescription_id == "RX-G1")
        cell.sent.remove(goal)
        d.on_result(goal, DeviceResult(errors.OK, measured_g=goal.target_g, device=f"/{goal.queue}"))
    done = [s for s in cell.statuses if s.prescription_id == "RX-G1"][-1]
    assert done.state == DONE and "bowl ready" in done.reason and "exchange_bowl powder RX-G1" in done.reason
    assert not cell.sent, "RX-G2 began before RX-G1's bowl was taken away"
    waiting = [s for s in cell.statuses if s.prescription_id == "RX-G2"][-1]
    assert waiting.code == "WAITING_FOR_BOWL" and "RX-G1" in waiting.reason
    d.exchange_bowl("powder", "RX-G1", "tech-7")
    assert {g.prescription_id for g in cell.sent} == {"RX-G2"} and len(cell.sent) == 2
    answer_all(cell, d)
    assert [s.state for s in cell.statuses if s.prescription_id == "RX-G2"][-1] == DONE
    assert d.bowls_waiting() == {"powder": "RX-G2"}


def test_a_queued_prescription_is_told_its_place_and_is_in_progress_once_its_first_dose_is_sent(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    for pid in ("RX-G1", "RX-G2", "RX-G3"):
        d.submit({**GRANULES, "id": pid, "doses": 1})

    def told(pid):
        return latest(cell.statuses)[pid]
    sent = told("RX-G1")
    assert (sent.state, sent.done, sent.cell) == (IN_PROGRESS, 0, "powder"), "dispensed, yet said accepted"
    # After its acceptance's warnings (the doses are above the usual), which stay.
    assert told("RX-G2").reason.endswith("usual 1 g (ChP 2020, 地黄 monograph (生地黄; 鲜地黄 is 12-30 g)); "
                                         "queued on cell 'powder' behind RX-G1: its bowl takes one prescription at a time")
    assert "; queued on cell 'powder' behind RX-G1 and 1 more: " in told("RX-G3").reason
    told_so_far = len(cell.statuses)
    one = cell.sent.pop(0)
    d.on_result(one, DeviceResult(errors.OK, measured_g=one.target_g, device=f"/{one.queue}"))
    assert [s.prescription_id for s in cell.statuses[told_so_far:]] == ["RX-G1"], "places told again unchanged"
    answer_all(cell, d)
    assert told("RX-G2").code == "WAITING_FOR_BOWL"
    assert "; queued on cell 'powder' behind RX-G2: " in told("RX-G3").reason
    d.exchange_bowl("powder", "RX-G1", "tech-7")
    # Until its first dose is recorded it would still say it waits for the bowl just exchanged.
    assert (told("RX-G2").state, told("RX-G2").reason) == (IN_PROGRESS, "")


def finish_one(cell, d, prescription):
    d.submit(prescription)
    answer_all(cell, d)


def test_a_bowl_exchange_names_the_bowl_that_waits_when_it_is_not_that_one(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    with pytest.raises(ValueError, match="no bowl waits to be taken off cell 'powder'"):
        d.exchange_bowl("powder", "RX-G1", "tech-7")
    finish_one(cell, d, {**GRANULES, "doses": 1})
    with pytest.raises(ValueError, match="the bowl on cell 'powder' holds 'RX-G1', not 'RX-G0'"):
        d.exchange_bowl("powder", "RX-G0", "tech-7")
    with pytest.raises(ValueError, match="no bowl waits to be taken off cell 'herbs'.*powder: RX-G1"):
        d.exchange_bowl("herbs", "RX-G1", "tech-7")
    assert d.exchange_bowl("powder", "RX-G1", "tech-7").startswith("bowl of RX-G1 taken off")
    with pytest.raises(ValueError, match="no bowl waits"):
        d.exchange_bowl("powder", "RX-G1", "tech-7")
    [bowl] = ledger.bowls()
    assert (bowl["cell"], bowl["prescription_id"], bowl["operator_id"]) == ("powder", "RX-G1", "tech-7")
    assert bowl["exchanged"] >= bowl["ready"]


def test_a_full_bowl_still_waits_after_a_restart(stores):
    formulary, ledger = stores
    cell = FakeCell()
    finish_one(cell, cell.dispatcher(formulary, ledger), {**GRANULES, "doses": 1})
    restarted = FakeCell()
    d = restarted.dispatcher(formulary, ledger)
    d.resume()
    d.submit({**GRANULES, "id": "RX-G2", "doses": 1})
    assert not restarted.sent, "the restarted master forgot RX-G1's bowl on the lift"
    d.exchange_bowl("powder", "RX-G1", "tech-7")
    assert {g.prescription_id for g in restarted.sent} == {"RX-G2"}


def test_a_failed_prescription_leaves_its_bowl_to_be_taken_away_too(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit({**GRANULES, "doses": 1})
    answer_all(cell, d, errors.STALL, "guide stalled")
    failed = cell.statuses[-1]
    assert failed.state == FAILED and "guide stalled" in failed.reason and "bowl ready" in failed.reason
    assert d.bowls_waiting() == {"powder": "RX-G1"}


def test_raw_herb_prescriptions_take_the_turntable_s_packets_in_turn(stores):
    """The next order's packets go into the same holders: two patients' herbs in one packet."""
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    herbs = {"id": "RX-H1", "kind": "raw_herbs", "doses": 2, "prescriber": "Dr Lin",
             "items": [{"medicine": "Chinese Angelica", "amount": 9.0, "unit": "g"}]}
    finish_one(cell, d, herbs)
    done = cell.statuses[-1]
    assert done.state == DONE and done.reason.startswith("packets ready: take its packets off the turntable")
    assert "exchange_bowl herb RX-H1" in done.reason and d.bowls_waiting() == {"herb": "RX-H1"}
    d.submit({**herbs, "id": "RX-H2"})
    assert not cell.sent, "RX-H2 went into RX-H1's packets"
    waiting = cell.statuses[-1]
    assert (waiting.code, waiting.item, waiting.cell) == ("WAITING_FOR_PACKETS", "RX-H1", "herb")
    assert "packets of RX-H1 to be taken off the turntable of cell 'herb'" in waiting.reason
    with pytest.raises(ValueError, match="the packets on cell 'herb' hold 'RX-H1', not 'RX-H2'"):
        d.exchange_bowl("herb", "RX-H2", "tech-7")
    assert d.exchange_bowl("herb", "RX-H1", "tech-7") == \
        "packets of RX-H1 taken off cell 'herb'; empty packets are on the turntable"
    assert {g.prescription_id for g in cell.sent} == {"RX-H2"}
    answer_all(cell, d)
    assert d.bowls_waiting() == {"herb": "RX-H2"}


def test_a_herb_order_and_a_granule_order_do_not_wait_for_each_other(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    finish_one(cell, d, {"id": "RX-H1", "kind": "raw_herbs", "doses": 1, "prescriber": "Dr Lin",
                         "items": [{"medicine": "Chinese Angelica", "amount": 9.0, "unit": "g"}]})
    d.submit({**GRANULES, "doses": 1})
    assert {g.prescription_id for g in cell.sent} == {"RX-G1"}, "the powder cell waited for the herb cell's packets"


def test_a_cell_without_confirmation_needs_no_exchange(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = Dispatcher(formulary, ledger, cell.statuses.append, cell.records.append, cell.sent.append,
                   confirm_bowl_exchange=False)
    finish_one(cell, d, {**GRANULES, "doses": 1})
    d.submit({**GRANULES, "id": "RX-G2", "doses": 1})
    assert {g.prescription_id for g in cell.sent} == {"RX-G2"}
    assert d.bowls_waiting() == {} and "bowl" not in cell.statuses[-1].reason


def test_doses_for_a_device_out_of_service_fail_naming_it_instead_of_waiting(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.out_of_service("shelf_1", "shelf_1 is out of service: activation failed: motor stalled")
    d.submit({**GRANULES, "doses": 1})
    assert {g.queue for g in cell.sent} == {"shelf_2"}, "nothing is sent to the shelf that cannot serve"
    failed = [r for r in cell.records if r.error_code == errors.DEVICE_FAULT]
    assert failed and all("motor stalled" in r.error_text and r.outcome == OUTCOME_FAILED for r in failed)
    answer_all(cell, d)
    final = cell.statuses[-1]
    assert final.state == FAILED and "motor stalled" in final.reason
    assert len(ledger.records("RX-G1")) == 3  # every planned dose is on record
    d.out_of_service("shelf_1", None)  # back in service: the next order is served in full
    d.exchange_bowl("powder", "RX-G1", "tech-7")
    d.submit({**GRANULES, "id": "RX-G3", "doses": 1})
    assert "shelf_1" in {g.queue for g in cell.sent}
    answer_all(cell, d)
    assert cell.statuses[-1].state == DONE


def test_a_dose_recorded_but_not_yet_off_the_stock_is_taken_off_once_on_restart(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(GRANULES)
    first = cell.sent.pop(0)
    before = formulary.stock(first.container)

    def power_cut(*args):
        raise RuntimeError("the master stopped here")
    formulary.decrement, decrement = power_cut, formulary.decrement
    with pytest.raises(RuntimeError):
        d.on_result(first, DeviceResult(errors.OK, measured_g=first.target_g, device="/x"))
    formulary.decrement = decrement
    assert formulary.stock(first.container) == before  # recorded in the ledger, not off the stock

    for _ in range(2):  # a restart takes it off; a second one takes nothing more
        FakeCell().dispatcher(formulary, ledger).resume()
        assert formulary.stock(first.container) == pytest.approx(before - first.target_g)


def test_a_container_found_empty_just_before_a_restart_is_empty_after_it(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(GRANULES)
    first = cell.sent.pop(0)

    def power_cut(*args):
        raise RuntimeError("the master stopped here")
    formulary.decrement, decrement = power_cut, formulary.decrement
    with pytest.raises(RuntimeError):
        d.on_result(first, DeviceResult(errors.EMPTY, "no weight gain", measured_g=0.0, device="/x"))
    formulary.decrement = decrement
    assert formulary.stock(first.container) > 0  # recorded empty in the ledger, not on the book
    FakeCell().dispatcher(formulary, ledger).resume()
    assert formulary.stock(first.container) == 0
    formulary.refill(first.container, 100.0, "LOT-2", "tech-7", "2099-12-31")
    FakeCell().dispatcher(formulary, ledger).resume()
    assert formulary.stock(first.container) == 100.0, "a restart emptied a container refilled since"


def test_a_container_found_empty_twice_and_refilled_keeps_its_refill_after_a_restart(stores):
    """The second dose found the book at 0 g already: no stock move of its own, so a restart
    replayed it over the refill."""
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(angelica("RX-A"))
    d.submit(angelica("RX-B"))
    container = cell.sent[0].container
    while cell.sent:
        goal = cell.sent.pop(0)
        d.on_result(goal, DeviceResult(errors.EMPTY, "no weight gain", measured_g=0.0, device=f"/{goal.queue}"))
        for cell_name, pid in d.bowls_waiting().items():
            d.exchange_bowl(cell_name, pid, "tech-7")
    assert formulary.stock(container) == 0
    formulary.refill(container, 100.0, "LOT-2", "tech-7", "2099-12-31")
    FakeCell().dispatcher(formulary, ledger).resume()
    assert formulary.stock(container) == 100.0


def test_a_container_being_dispensed_from_is_not_refilled_and_its_dose_keeps_its_lot(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    box = formulary.container("shelf_1/slot_1")
    formulary.decrement(box.id, 100.0, "make room")
    d.submit(GRANULES)
    in_flight = next(g for g in cell.sent if g.container == box.id)
    with pytest.raises(FormularyError, match=f"{box.id} is being dispensed from.*{in_flight.dose_id}"):
        d.refill(box.id, 50.0, "LOT-NEW", "op_wu", "2099-12-31")
    assert formulary.container(box.id).lot == box.lot and formulary.refills(box.id) == []
    # nor counted: the count could see the dose's grams gone, and its record take them off again
    with pytest.raises(FormularyError, match=f"{box.id} is being dispensed from.*; count it once"):
        d.count_stock(box.id, 350.0, "op_wu", "stock take")
    assert formulary.stock(box.id) == box.stock_g - 100.0  # as before the count
    # a gallipot no device is at can be refilled meanwhile
    idle = next(c.id for c in formulary.containers() if c.shelf is not None
                and c.id not in {g.container for g in cell.sent})
    formulary.decrement(idle, 1.0, "make room too")
    assert d.refill(idle, 0.5, "LOT-B", "op_wu", "2099-12-31").lot.endswith(", LOT-B")
    cell.sent.remove(in_flight)
    d.on_result(in_flight, DeviceResult(errors.OK, measured_g=in_flight.target_g, device="/shelf_1"))
    assert ledger.records("RX-G1")[0].lot == box.lot
    assert d.refill(box.id, 50.0, "LOT-NEW", "op_wu", "2099-12-31").lot == f"{box.lot}, LOT-NEW"


def test_a_weight_the_device_could_not_give_fails_the_dose_on_record(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(dict(GRANULES, doses=1))
    stock = formulary.stock("shelf_1/slot_1")
    first = next(g for g in cell.sent if g.container == "shelf_1/slot_1")
    cell.sent.remove(first)
    d.on_result(first, DeviceResult(errors.OK, measured_g=float("nan"), discharge_time_s=float("inf"),
                                    device="/shelf_1"))
    (record,) = [r for r in cell.records if r.dose_id == first.dose_id]
    assert record.outcome == OUTCOME_FAILED and record.error_code == errors.LOADCELL_FAULT
    assert "nan" in record.error_text and "check the bowl" in record.error_text
    assert record.measured_g == 0.0 and record.discharge_time_s == 0.0
    assert ledger.records("RX-G1")[0].dose_id == first.dose_id
    assert formulary.stock("shelf_1/slot_1") == stock
    answer_all(cell, d)
    assert cell.statuses[-1].state == FAILED and d.idle()


def angelica(pid, *more):
    return {**GRANULES, "id": pid, "doses": 1,
            "items": [{"medicine": m, "amount": 0.8, "unit": "g"} for m in ("Chinese Angelica", *more)]}


def test_a_prescription_that_failed_before_reaching_a_shelf_does_not_take_the_bowl_being_filled(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(angelica("RX-A", "Dwarf Lilyturf Tuber"))  # both items on shelf_1, one after the other
    d.submit({**angelica("RX-B"), "items": [{"medicine": "Barbary Wolfberry", "amount": 0.8, "unit": "g"}]})
    first = cell.sent.pop(0)
    d.out_of_service("shelf_2", "shelf_2 is out of service: spoon reads +2.5 g")  # RX-B fails unsent
    d.on_result(first, DeviceResult(errors.OK, measured_g=first.target_g, device="/shelf_1"))
    failed = [s for s in cell.statuses if s.prescription_id == "RX-B"][-1]
    assert failed.state == FAILED and "bowl ready" not in failed.reason
    assert d.bowls_waiting() == {}, "RX-B, of which no bowl holds anything, took RX-A's bowl"
    assert [g.prescription_id for g in cell.sent] == ["RX-A"], "RX-A's second dose goes on into its own bowl"
    answer_all(cell, d)
    assert d.bowls_waiting() == {"powder": "RX-A"}


def test_a_bowl_whose_last_dose_was_recorded_just_before_a_restart_still_waits(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(angelica("RX-A"))
    last = cell.sent.pop(0)
    # The master stops right after the record is committed, before the prescription's final status.
    ledger.record(d._record(last, DeviceResult(errors.OK, measured_g=last.target_g, device="/shelf_1")))
    restarted = FakeCell()
    d = restarted.dispatcher(formulary, ledger)
    d.resume()
    done = restarted.statuses[-1]
    assert done.state == DONE and done.cell == "powder" and "exchange_bowl powder RX-A" in done.reason
    d.submit(angelica("RX-B"))
    assert not restarted.sent
    waiting = restarted.statuses[-1]
    assert (waiting.code, waiting.item) == ("WAITING_FOR_BOWL", "RX-A")


def test_with_confirmation_off_bowls_left_waiting_in_the_ledger_do_not_stop_the_cell(stores):
    formulary, ledger = stores
    cell = FakeCell()
    finish_one(cell, cell.dispatcher(formulary, ledger), angelica("RX-A"))
    plain = FakeCell()
    d = Dispatcher(formulary, ledger, plain.statuses.append, plain.records.append, plain.sent.append,
                   confirm_bowl_exchange=False)
    d.submit(angelica("RX-B"))
    assert [g.prescription_id for g in plain.sent] == ["RX-B"]


@pytest.mark.parametrize("fails_at", ["begin", "commit"])
def test_a_prescription_the_ledger_cannot_record_is_refused_and_forgotten(stores, tmp_path, fails_at):
    """Another program holding the ledger (an sqlite3 shell, a backup) made the master raise
    out of its callback and exit, and the prescription was lost."""
    import sqlite3

    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    if fails_at == "begin":
        ledger._db.execute("PRAGMA busy_timeout = 50")
        other = sqlite3.connect(str(tmp_path / "ledger.sqlite"), isolation_level=None)
        other.execute("BEGIN IMMEDIATE")
    else:  # the last write of the one commit fails, after the order book has planned and marked it
        real = ledger.dispatch

        def full_disk(dose_id):
            real(dose_id)
            raise sqlite3.OperationalError("database or disk is full")
        ledger.dispatch = full_disk
    refused = d.submit(GRANULES)
    assert (refused.prescription_id, refused.state, refused.code) == ("RX-G1", REJECTED, "LEDGER_UNAVAILABLE")
    assert "send it again" in refused.reason and cell.statuses == [refused]
    assert not cell.sent and not ledger.knows("RX-G1") and d.idle()
    if fails_at == "begin":
        other.execute("ROLLBACK")
    else:
        ledger.dispatch = real
    accepted = d.submit(GRANULES)
    assert accepted.state != REJECTED and {g.queue for g in cell.sent} == {"shelf_1", "shelf_2"}
    answer_all(cell, d)
    assert cell.statuses[-1].state == DONE and len(ledger.records("RX-G1")) == 3


def test_a_prescription_refused_for_the_ledger_is_told_it_waits_for_the_bowl_when_sent_again(stores):
    import contextlib
    import sqlite3

    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    finish_one(cell, d, angelica("RX-A"))  # its bowl waits to be taken away
    real_atomic = ledger.atomic

    @contextlib.contextmanager
    def full_disk_at_commit():
        with real_atomic():
            yield
            raise sqlite3.OperationalError("database or disk is full")
    ledger.atomic = full_disk_at_commit
    assert d.submit(angelica("RX-B")).code == "LEDGER_UNAVAILABLE"
    ledger.atomic = real_atomic
    d.submit(angelica("RX-B"))
    assert [s.code for s in cell.statuses if s.prescription_id == "RX-B"][-1] == "WAITING_FOR_BOWL"


def latest(statuses) -> dict:
    """Each prescription's last status, as a latched topic's late subscriber ends up with it."""
    return {s.prescription_id: s for s in statuses}


def test_a_restarted_master_tells_again_whose_bowl_and_packets_wait_and_who_waits_for_them(stores):
    """The statuses the old master published went with its process: nobody was told that a
    bowl waits, or why the cell's next prescription does not begin."""
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    finish_one(cell, d, angelica("RX-0"))
    d.exchange_bowl("powder", "RX-0", "tech-7")  # taken away: nothing of it waits any more
    finish_one(cell, d, angelica("RX-A"))  # its bowl waits
    d.submit(angelica("RX-B"))  # waits for RX-A's bowl
    d.submit(angelica("RX-C"))  # behind RX-B
    d.submit({"id": "RX-H", "kind": "raw_herbs", "doses": 1, "prescriber": "Dr Lin",
              "items": [{"medicine": "Chinese Angelica", "amount": 9.0, "unit": "g"}]})
    answer_all(cell, d, errors.STALL, "claw stalled")  # RX-H fails; its packets wait all the same
    before = latest(cell.statuses)
    assert (before["RX-B"].code, before["RX-H"].state) == ("WAITING_FOR_BOWL", FAILED)
    kept = ledger.prescriptions(), ledger.bowls()

    restarted = FakeCell()
    restarted.dispatcher(formulary, ledger).resume()
    assert latest(restarted.statuses) == {pid: before[pid] for pid in ("RX-A", "RX-B", "RX-C", "RX-H")}
    assert not restarted.sent
    assert (ledger.prescriptions(), ledger.bowls()) == kept, "telling again is not a change of state"


def test_a_restarted_master_tells_again_how_far_each_prescription_is(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(GRANULES)
    first = cell.sent.pop(0)
    d.on_result(first, DeviceResult(errors.OK, measured_g=first.target_g, device=f"/{first.queue}"))
    d.submit({**GRANULES, "id": "RX-G2", "doses": 1})  # accepted with warnings, queued behind RX-G1
    before = latest(cell.statuses)
    assert (before["RX-G1"].state, before["RX-G1"].done) == (IN_PROGRESS, 1) and before["RX-G2"].reason
    kept = ledger.prescriptions()

    restarted = FakeCell()
    restarted.dispatcher(formulary, ledger).resume()
    assert latest(restarted.statuses) == before
    assert ledger.prescriptions() == kept, "telling again is not a change of state"


def test_a_failed_prescription_whose_bowl_waits_is_told_again_in_the_words_it_was_told(stores):
    """Its failures as they came (not in planned order), and not the later doses of a failed item
    that the master recorded failed without sending them."""
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit({**GRANULES, "doses": 1})
    while cell.sent:  # shelf 2 fails first, though shelf 1 has the first item
        goal = max(cell.sent, key=lambda g: g.queue)
        cell.sent.remove(goal)
        d.on_result(goal, DeviceResult(errors.STALL, f"{goal.queue} stalled", device=f"/{goal.queue}"))
    d.submit({"id": "RX-H", "kind": "raw_herbs", "doses": 3, "prescriber": "Dr Lin",
              "items": [{"medicine": "Chinese Angelica", "amount": 9.0, "unit": "g"}]})
    answer_all(cell, d, errors.STALL, "claw stalled")  # its first packet: the other two are not sent
    before = latest(cell.statuses)
    assert before["RX-G1"].item != "當歸 Chinese Angelica" and before["RX-H"].reason.count("Angelica") == 1

    restarted = FakeCell()
    restarted.dispatcher(formulary, ledger).resume()
    assert latest(restarted.statuses) == before


def test_a_master_that_stops_dispatching_records_the_answers_in_flight_and_sends_nothing_more(stores):
    """The cell stopping: the devices stop too, and would refuse every further goal, each then
    recorded as failed; the doses not sent stay planned for the next start."""
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit(GRANULES)
    in_flight = list(cell.sent)
    cell.sent.clear()
    d.stop_dispatching()
    for goal in in_flight:
        d.on_result(goal, DeviceResult(errors.CANCELLED, "node stopping", device=f"/{goal.queue}", cancelled=True))
    assert not cell.sent
    assert [r.dose_id for r in ledger.records("RX-G1")] == sorted(g.dose_id for g in in_flight)
    planned = {dose["dose_id"] for dose in ledger.pending("RX-G1")}
    assert planned and not planned & {g.dose_id for g in in_flight}


def test_a_patients_prescription_of_the_same_medicines_within_the_window_is_accepted_with_a_warning(tmp_path):
    now = [1000.0]
    formulary = Formulary(str(tmp_path / "formulary.sqlite"))
    ledger = Ledger(str(tmp_path / "ledger.sqlite"), clock=lambda: now[0])
    try:
        cell = FakeCell()
        d = Dispatcher(formulary, ledger, cell.statuses.append, cell.records.append, cell.sent.append,
                       repeat_window_s=3600.0)
        first = {**GRANULES, "doses": 1, "patient": "Patient/7"}
        assert "Patient/7" not in d.submit(first).reason
        now[0] += 12 * 60
        again = d.submit({**first, "id": "RX-G2"})  # the same order sent again under a new id
        assert again.state != REJECTED
        assert again.reason.endswith("; Patient/7 had RX-G1 of the same medicines accepted 12 min ago: "
                                     "check it is not one prescription sent twice")
        assert ledger.prescription("RX-G2")["reason"] == again.reason  # kept, and told again on a restart
        # Another patient, other medicines, or the window past: nothing to say.
        assert "RX-G1" not in d.submit({**first, "id": "RX-G3", "patient": "Patient/8"}).reason
        fewer = {**first, "id": "RX-G4", "items": first["items"][:2]}
        assert "RX-G1" not in d.submit(fewer).reason
        now[0] += 3601.0
        assert "same medicines" not in d.submit({**first, "id": "RX-G5"}).reason
    finally:
        formulary.close()
        ledger.close()


def test_a_cancelled_prescription_finishes_what_its_devices_began_and_dispenses_nothing_more(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit({**GRANULES, "doses": 2})  # shelf_1: Chinese Angelica; shelf_2: the other two
    d.submit({**GRANULES, "id": "RX-G2", "doses": 1})
    begun = {g.queue: g for g in cell.sent}
    cell.sent.clear()
    message = d.cancel("RX-G1", "tech-7", "sent twice: see RX-G0")
    assert message == ("RX-G1 cancelled by tech-7: sent twice: see RX-G0: 1 dose(s) not dispensed, "
                       "2 begun at a device finishing")
    [cancelled] = [r for r in cell.records if r.prescription_id == "RX-G1"]
    assert cancelled.error_code == errors.CANCELLED and cancelled.measured_g == 0.0
    assert cancelled.error_text == "not dispensed: cancelled by tech-7: sent twice: see RX-G0"
    told = cell.statuses[-1]
    assert (told.state, told.code) == (IN_PROGRESS, "CANCELLED") and "finish first" in told.reason
    assert not cell.sent, "RX-G2 began in RX-G1's bowl"
    with pytest.raises(ValueError, match="being cancelled already"):
        d.cancel("RX-G1", "tech-7", "again")
    for goal in begun.values():  # the spoons that were filling pour as usual
        d.on_result(goal, DeviceResult(errors.OK, measured_g=goal.target_g, device=f"/{goal.queue}"))
    final = latest(cell.statuses)["RX-G1"]
    assert (final.state, final.code, final.done, final.total) == (FAILED, "CANCELLED", 3, 3)
    assert final.reason.startswith("cancelled by tech-7: sent twice: see RX-G0; 2 of 3 doses dispensed; bowl ready")
    assert [r.outcome for r in ledger.records("RX-G1")].count(OUTCOME_OK) == 2
    assert not cell.sent and d.bowls_waiting() == {"powder": "RX-G1"}, "RX-G2 poured into the cancelled one's bowl"
    with pytest.raises(ValueError, match=r"'RX-G1' is not being dispensed \(it is failed\)"):
        d.cancel("RX-G1", "tech-7", "too late")
    with pytest.raises(ValueError, match="'RX-NONE' is not being dispensed: nothing to cancel"):
        d.cancel("RX-NONE", "tech-7", "typo")
    with pytest.raises(ValueError, match="reason"):
        d.cancel("RX-G2", "tech-7", " ")


def test_a_prescription_cancelled_before_it_began_ends_at_once_and_takes_no_bowl(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit({**GRANULES, "doses": 1})
    d.submit({**GRANULES, "id": "RX-G2", "doses": 1})  # queued behind RX-G1
    d.cancel("RX-G2", "tech-7", "the prescriber changed it")
    final = latest(cell.statuses)["RX-G2"]
    assert (final.state, final.code) == (FAILED, "CANCELLED") and "0 of 3 doses dispensed" in final.reason
    assert "bowl ready" not in final.reason and all(r.measured_g == 0 for r in ledger.records("RX-G2"))
    # Its stock is no longer promised: only RX-G1's 1.0 g of Chinese Angelica is.
    assert ledger.reserved_grams()["shelf_1/slot_1"] == pytest.approx(1.0)


def test_a_cancelled_prescription_withdraws_the_goals_no_device_has_received(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit({**GRANULES, "doses": 1})
    waiting = next(g for g in cell.sent if g.queue == "shelf_2")  # its server not up yet
    at_shelf_1 = next(g for g in cell.sent if g.queue == "shelf_1")
    cell.sent.clear()
    assert d.cancel("RX-G1", "tech-7", "wrong patient", unsent=[waiting]).endswith(
        "2 dose(s) not dispensed, 1 begun at a device finishing")
    assert ledger.dose_state(waiting.dose_id) == "failed" and not cell.sent
    d.on_result(at_shelf_1, DeviceResult(errors.OK, measured_g=at_shelf_1.target_g, device="/shelf_1"))
    final = cell.statuses[-1]
    assert (final.state, final.code) == (FAILED, "CANCELLED") and "1 of 3 doses dispensed" in final.reason


def test_a_prescription_whose_every_sent_goal_was_withdrawn_takes_no_bowl(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit({**GRANULES, "doses": 1})
    d.submit({**GRANULES, "id": "RX-G2", "doses": 1})  # waits for RX-G1's bowl to be taken off
    sent = list(cell.sent)  # neither shelf's server is up yet
    assert {g.prescription_id for g in sent} == {"RX-G1"}
    cell.sent.clear()
    d.cancel("RX-G1", "tech-7", "wrong patient", unsent=sent)
    final = latest(cell.statuses)["RX-G1"]
    assert (final.state, final.code) == (FAILED, "CANCELLED") and "bowl ready" not in final.reason
    assert d.bowls_waiting() == {} and [b["prescription_id"] for b in ledger.bowls()] == ["RX-G2"]
    assert {g.prescription_id for g in cell.sent} == {"RX-G2"}, "RX-G2 waited for an exchange of an unused bowl"


def test_a_cancelled_prescription_with_a_dose_at_a_device_keeps_its_bowl(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit({**GRANULES, "doses": 1})
    waiting = next(g for g in cell.sent if g.queue == "shelf_2")
    at_shelf_1 = next(g for g in cell.sent if g.queue == "shelf_1")
    d.cancel("RX-G1", "tech-7", "wrong patient", unsent=[waiting])
    d.on_result(at_shelf_1, DeviceResult(errors.STALL, "stalled", measured_g=0.0, device="/shelf_1"))
    assert "bowl ready" in latest(cell.statuses)["RX-G1"].reason  # the shelf had it: its bowl may hold some
    assert d.bowls_waiting() == {"powder": "RX-G1"}


def test_a_restarted_master_ends_a_cancelled_prescription_as_cancelled(stores):
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    d.submit({**GRANULES, "doses": 1})
    d.cancel("RX-G1", "tech-7", "sent twice")
    # As the master node keeps the operator's request, with its answer (master_node/node.py _spend).
    ledger.add_request("cancel/1", "cancel", "tech-7", {"prescription_id": "RX-G1", "operator_id": "tech-7",
                                                       "reason": "sent twice", "request_id": "cancel/1"},
                       True, "RX-G1 cancelled")
    restarted = FakeCell()  # the master stops with RX-G1's two doses at their shelves
    d = restarted.dispatcher(formulary, ledger)
    d.resume()
    answer_all(restarted, d)  # the shelves answer the doses sent again from their journals
    final = restarted.statuses[-1]
    assert (final.state, final.code) == (FAILED, "CANCELLED")
    assert final.reason.startswith("cancelled by tech-7: sent twice; 2 of 3 doses dispensed; bowl ready")


def test_a_lot_is_traced_to_every_prescription_and_patient_it_went_into(stores):
    """A supplier recalls lot LOT-R: the doses weighed while the gallipot held it, mixed with the
    first fill or alone, and no dose that weighed nothing or came from another lot."""
    formulary, ledger = stores
    cell = FakeCell()
    d = cell.dispatcher(formulary, ledger)
    one_item = dict(GRANULES, doses=1, items=[GRANULES["items"][0]])
    d.submit(dict(one_item, id="RX-BEFORE", patient="Patient/1"))  # the first fill alone
    answer_all(cell, d)
    d.exchange_bowl("powder", "RX-BEFORE", "op")
    formulary.decrement("shelf_1/slot_1", 100.0, "taken-by-hand")
    formulary.refill("shelf_1/slot_1", 100.0, "LOT-R", "op", "2099-12-31")  # on top of the first fill
    d.submit(dict(one_item, id="RX-MIXED", patient="Patient/2"))
    answer_all(cell, d)
    d.exchange_bowl("powder", "RX-MIXED", "op")
    d.submit(dict(one_item, id="RX-NOTHING", patient="Patient/3"))
    [empty] = cell.sent
    cell.sent.clear()
    d.on_result(empty, DeviceResult(errors.EMPTY, "no weight gain", measured_g=0.0, device="/shelf_1"))
    d.exchange_bowl("powder", "RX-NOTHING", "op")
    formulary.refill("shelf_1/slot_1", 400.0, "LOT-R", "op", "2099-12-31", emptied=True)
    d.submit(dict(one_item, id="RX-ALONE"))
    answer_all(cell, d)
    found = d.trace_lot("LOT-R")
    assert [(r.prescription_id, r.lot, patient) for r, patient, _ in found] == [
        ("RX-MIXED", "INITIAL-FILL, LOT-R", "Patient/2"), ("RX-ALONE", "LOT-R", "")]
    assert all(r.measured_g > 0 for r, _, _ in found)
    stored = {d["dose_id"]: d["updated"] for pid in ("RX-MIXED", "RX-ALONE") for d in ledger.doses(pid)}
    assert [t for r, _, t in found] == [stored[r.dose_id] for r, _, _ in found]  # the ledger's clock
    assert d.trace_lot("LOT") == [] and [r.prescription_id for r, _, _ in d.trace_lot("INITIAL-FILL")] == [
        "RX-BEFORE", "RX-MIXED"]
    records = [r for r, _, _ in found]
    assert lot_summary("LOT-R", records, [p for _, p, _ in found]) == (
        f"lot LOT-R: 2 dose(s), {sum(r.measured_g for r in records):.1f} g, in 2 prescription(s) for 1 named patient(s)")
    assert lot_summary("LOT", [], []) == "lot LOT: no dose was weighed from it"
    msg = record_msg(records[0])
    assert (msg.prescription_id, msg.lot, msg.measured_g) == ("RX-MIXED", "INITIAL-FILL, LOT-R", records[0].measured_g)
