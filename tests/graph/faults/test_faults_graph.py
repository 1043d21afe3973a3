"""Faults survived and bad input refused on the live powder cell: every node its own process,
the controllers on ptys, faults injected through /sim/inject_fault, nodes killed by PID.

Cell runs: device and link faults together with a flood of malformed prescriptions; the
master killed mid-prescription and restarted on its state directory; a shelf weigher node
killed mid-dose and restarted; a shelf out of service while its spoon holds powder. Outcomes are judged against the simulation's ground truth.
"""
import contextlib
import threading

import pytest

from dispense_common import errors
from dispense_common.ledger import Ledger
from dispense_msgs.msg import DeviceStatus, PrescriptionStatus
from shelf_weigher_node.sequence import DEVICE_FAULT, OUTCOME_UNKNOWN
from tests.graph.cell_client import running_cell
from tests.graph.faults.live import LiveTools, alive, kill, malformed, restart, wait_answered
from tests.ros_graph import wait_until

pytestmark = pytest.mark.timeout(240)

RATE = 60.0  # simulated seconds per wall second
NODES = ["sim_hardware", "shelf_1/shelf_weigher", "shelf_2/shelf_weigher", "lift/lift", "master"]
# The master takes prescriptions into a queue of 50 (master_node/node.py INTAKE) and drops
# what a burst adds beyond it, so the flood keeps at most FLOOD_WINDOW unanswered.
FLOOD, FLOOD_WINDOW = 300, 25


def granules(pid, items, doses=3):
    return {"id": pid, "prescriber": "Dr Lin", "kind": "granules", "doses": doses,
            "items": [{"medicine": m, "amount": g, "unit": "g"} for m, g in items]}


def check_bowl(cell, tools, pid):
    """Every dose recorded once and poured at most once; a dispensed dose's ground truth is
    what its record says, and no powder is in the bowl under a dose that failed."""
    records = cell.records_of(pid)
    with tools.lock:
        pours = [dose for dose, _ in tools.pours if dose.startswith(pid + "/")]
        published = {d: n for d, n in tools.record_count.items() if d.startswith(pid + "/")}
    assert len(pours) == len(set(pours)), f"a dose poured twice: {sorted(pours)}"
    assert set(published.values()) == {1}, f"a dose recorded twice: {published}"
    for r in records:
        true_g = cell.truth.get((r.dose_id, "bowl"), 0.0)
        if r.error_code == errors.OK:
            assert abs(true_g - r.target_g) <= r.tolerance_g, (r.dose_id, true_g, r.target_g)
            assert abs(true_g - r.measured_g) <= 0.1, (r.dose_id, true_g, r.measured_g)
        elif r.error_code not in (errors.DISCONNECTED, OUTCOME_UNKNOWN):  # outcome unknown: it says so
            assert true_g == 0.0, (r.dose_id, r.error_text, true_g)
    return {r.medicine.split(" ", 1)[1]: r for r in records}


def test_faults_and_a_flood_on_the_live_cell(tmp_path):
    misplaced = granules("RX-MISPLACED", [("Liquorice Root", 0.6)])
    empty = granules("RX-EMPTY", [("Chinese Angelica", 0.8), ("Radix Glehniae", 0.6)])
    link = granules("RX-LINK", [("Dried Rehmannia Root", 1.0), ("Barbary Wolfberry", 0.8)])
    with running_cell(tmp_path, rate=RATE) as (launcher, cell):
        tools = LiveTools(cell)
        tools.wait_active()
        tools.inject("shelf_1", "stall", moves=1)  # the first move of shelf 1: homed and retried
        tools.inject("shelf_1", "misplaced", a=4, b=5)  # Liquorice Root's gallipot and its neighbour
        tools.inject("shelf_1", "empty", slot=3)  # Radix Glehniae
        for order in (misplaced, empty):
            cell.submit(order)

        # A few hundred malformed prescriptions while shelf 1 works, sent as fast as the master
        # answers them (never more than FLOOD_WINDOW unanswered).
        flood = malformed(FLOOD, seed=8)
        sent: dict[str, int] = {}
        for start in range(0, FLOOD, FLOOD_WINDOW):
            for msg in flood[start:start + FLOOD_WINDOW]:
                cell.pub.publish(msg)
                sent[msg.id] = sent.get(msg.id, 0) + 1
            missing = wait_answered(cell, sent, timeout_s=60)
            assert not missing, f"no answer for {len(missing)} prescriptions, e.g. {list(missing)[:3]}"
        for pid in sent:
            assert all(s.state == PrescriptionStatus.REJECTED and s.code and s.reason
                       for s in cell.statuses[pid]), pid

        # After the flood the master still dispenses, through link faults on shelf 2.
        tools.inject("shelf_2", "corrupt", frames=3, direction="in")  # commands NAKed by checksum
        tools.inject("shelf_2", "corrupt", frames=3, direction="out")
        tools.when_spoon_holds(2, 0.5, lambda: tools.inject_async("shelf_2", "disconnect", down_s=0.5))
        cell.submit(link)

        final = cell.final("RX-MISPLACED", 180)
        assert final.state == PrescriptionStatus.FAILED and "Liquorice Root" in final.item, final
        [mismatch] = cell.records_of("RX-MISPLACED")
        assert mismatch.error_code == errors.TAG_MISMATCH and mismatch.container_tag == "GP-S1-5"
        assert "'GP-S1-4'" in mismatch.error_text and "'GP-S1-5'" in mismatch.error_text

        final = cell.final("RX-EMPTY", 180)
        assert final.state == PrescriptionStatus.FAILED and "Radix Glehniae" in final.item, final
        assert "out of stock" in final.reason
        by_medicine = check_bowl(cell, tools, "RX-EMPTY")
        assert by_medicine["Radix Glehniae"].error_code == errors.EMPTY
        assert by_medicine["Chinese Angelica"].error_code == errors.OK
        gallipot = {i.container: i.grams for i in tools.stock("Radix Glehniae")}["shelf_1/slot_3"]
        assert gallipot == 0.0

        final = cell.final("RX-LINK", 180)
        assert final.state == PrescriptionStatus.DONE, final
        assert len(check_bowl(cell, tools, "RX-LINK")) == 2
        assert not any(r.prescription_id.startswith("FLOOD") for r in cell.records.values())
        assert sorted(alive(launcher)) == sorted(NODES)
    logs = tmp_path / "logs"
    assert "stall moving to slot 4; homing and retrying" in (logs / "shelf_1_shelf_weigher.log").read_text()
    assert "link lost" in (logs / "shelf_2_shelf_weigher.log").read_text()  # the disconnect struck


def test_master_killed_mid_prescription_resumes_from_its_ledger(tmp_path):
    order = granules("RX-RESUME", [("Chinese Angelica", 0.8), ("Dwarf Lilyturf Tuber", 0.8),
                                   ("Dried Rehmannia Root", 1.0), ("Barbary Wolfberry", 0.8)])
    with running_cell(tmp_path, rate=RATE) as (launcher, cell):
        tools = LiveTools(cell)
        tools.wait_active()
        cell.submit(order)
        assert wait_until(lambda: cell.records_of(order["id"]), 120), "no dose recorded"
        kill(launcher, "master")  # another dose is in flight on the other shelf
        restart(launcher, "master")
        final = cell.final(order["id"], 180)
        assert final is not None and final.state == PrescriptionStatus.DONE, final
        assert len(check_bowl(cell, tools, order["id"])) == 4
        assert sorted(alive(launcher)) == sorted(NODES)
    assert "resumed" in (tmp_path / "logs" / "master.log").read_text()  # the restarted master's log
    ledger = Ledger(str(tmp_path / "state" / "ledger.sqlite"))
    try:
        planned = sorted(d["dose_id"] for d in ledger.doses(order["id"]))
        assert sorted(r.dose_id for r in ledger.records(order["id"])) == planned and len(planned) == 4
    finally:
        ledger.close()


@contextlib.contextmanager
def discharging_on_shelf_1(tmp_path, order):
    """The cell, once shelf 1's spoon holds a gram of the order: (launcher, cell, tools)."""
    with running_cell(tmp_path, rate=RATE) as (launcher, cell):
        tools = LiveTools(cell)
        tools.wait_active()
        discharging = threading.Event()
        tools.when_spoon_holds(1, 1.0, discharging.set)
        cell.submit(order)
        assert discharging.wait(120), "shelf 1 never discharged"
        yield launcher, cell, tools


def test_shelf_node_killed_mid_dose_fails_the_dose_clearly_and_never_pours_it_twice(tmp_path):
    order = granules("RX-SHELF", [("Chinese Angelica", 0.8), ("Dwarf Lilyturf Tuber", 0.8),
                                  ("Barbary Wolfberry", 0.8)])
    with discharging_on_shelf_1(tmp_path, order) as (launcher, cell, tools):
        kill(launcher, "shelf_1/shelf_weigher")
        restart(launcher, "shelf_1/shelf_weigher")
        final = cell.final(order["id"], 45)
        assert final is not None and final.state == PrescriptionStatus.FAILED, final
        by_medicine = check_bowl(cell, tools, order["id"])
        lost = by_medicine["Chinese Angelica"]
        assert lost.error_code == errors.DISCONNECTED and "not dispensed again" in lost.error_text
        assert by_medicine["Dwarf Lilyturf Tuber"].error_code == DEVICE_FAULT  # the spoon is not empty
        assert by_medicine["Barbary Wolfberry"].error_code == errors.OK
        assert "Chinese Angelica" in final.item
        assert sorted(alive(launcher)) == sorted(NODES)


def test_master_and_shelf_killed_together_never_pour_a_dose_twice(tmp_path):
    order = granules("RX-BOTH", [("Chinese Angelica", 0.8), ("Barbary Wolfberry", 0.8)])
    with discharging_on_shelf_1(tmp_path, order) as (launcher, cell, tools):
        kill(launcher, "master")
        kill(launcher, "shelf_1/shelf_weigher")
        restart(launcher, "shelf_1/shelf_weigher")
        restart(launcher, "master")  # resends what its ledger says was in flight
        final = cell.final(order["id"], 60)
        assert final is not None and final.state == PrescriptionStatus.FAILED, final
        lost = check_bowl(cell, tools, order["id"])["Chinese Angelica"]
        assert lost.error_code in (OUTCOME_UNKNOWN, errors.DISCONNECTED) and "not dispensed again" in lost.error_text
        assert sorted(alive(launcher)) == sorted(NODES)
    assert (tmp_path / "state" / "shelf_1_shelf_weigher.doses").read_text().startswith("RX-BOTH/0/")


def test_shelves_with_a_dead_port_fail_their_doses_by_name_instead_of_waiting(tmp_path):
    order = granules("RX-DEAD", [("Chinese Angelica", 0.8), ("Barbary Wolfberry", 0.8)], doses=1)
    nodes = {"shelf_weigher": {"port": str(tmp_path / "no_such_port")}}  # the node name of both shelves
    with running_cell(tmp_path, rate=RATE, nodes=nodes) as (launcher, cell):
        cell.submit(order)
        final = cell.final(order["id"], 60)
        assert final is not None and final.state == PrescriptionStatus.FAILED, final
        records = {r.medicine.split(" ", 1)[1]: r for r in cell.records_of(order["id"])}
        assert len(records) == 2 and all(r.error_code == errors.DEVICE_FAULT for r in records.values())
        assert all("out of service" in r.error_text and "no_such_port" in r.error_text for r in records.values())
        assert not any(cell.truth.get((r.dose_id, "bowl")) for r in records.values())


def test_a_spoon_left_holding_powder_takes_its_shelf_out_of_service_until_it_is_emptied(tmp_path):
    with running_cell(tmp_path, rate=RATE) as (launcher, cell):
        tools = LiveTools(cell)
        tools.wait_active()
        tools.inject("shelf_1", "empty", slot=1, grams_left=1.0)  # Chinese Angelica: 1 g, then nothing
        cell.submit(granules("RX-DIRTY", [("Chinese Angelica", 0.8)]))
        final = cell.final("RX-DIRTY", 120)
        assert final is not None and final.state == PrescriptionStatus.FAILED, final
        [empty] = cell.records_of("RX-DIRTY")
        assert empty.error_code == errors.EMPTY and "to be emptied by hand" in empty.error_text

        def shelf_1():
            return tools.device_status["/shelf_1"]
        assert wait_until(lambda: shelf_1().state == DeviceStatus.FAULT, 30), shelf_1()
        assert "spoon reads +" in shelf_1().last_error and "empty it by hand" in shelf_1().last_error

        # Work for the shelf is not sent to it while its spoon holds powder, once the master has
        # heard so on its own subscription (the test's may hear it first).
        assert wait_until(lambda: tools.out_of_service("shelf_1"), 30), tools.master_queues
        cell.submit(granules("RX-WAITING", [("Liquorice Root", 0.6)]))
        final = cell.final("RX-WAITING", 60)
        assert final is not None and final.state == PrescriptionStatus.FAILED, final
        [refused] = cell.records_of("RX-WAITING")
        assert refused.error_code == errors.DEVICE_FAULT and "out of service" in refused.error_text
        assert "spoon reads +" in refused.error_text
        assert not cell.truth.get((refused.dose_id, "bowl"))

        tools.inject("shelf_1", "spoon_emptied")  # a person empties it
        assert wait_until(lambda: shelf_1().state == DeviceStatus.IDLE, 30), shelf_1()
        # The master hears the shelf's status on its own subscription; an order sent before it has
        # would still be refused as out of service.
        assert wait_until(lambda: tools.in_service("shelf_1"), 30), tools.master_queues
        cell.submit(granules("RX-AGAIN", [("Liquorice Root", 0.6)]))
        final = cell.final("RX-AGAIN", 120)
        assert final is not None and final.state == PrescriptionStatus.DONE, final
        assert cell.truth.get(("", "by hand"), 0.0) > 0.5  # the powder the empty gallipot gave
        assert not cell.truth.get((empty.dose_id, "bowl"))
