"""What the master and the vision node say of themselves on /diagnostics (the ROS-free status
builders), and the order book's backlog the master reports."""
import pytest

from dispense_common.ledger import Ledger
from dispense_tools import diagnostics
from master_node.dispatcher import Backlog, Dispatcher
from master_node.formulary import Formulary
from master_node.node import master_status
from vision_node.node import vision_status

GRANULES = {"id": "RX-D1", "kind": "granules", "doses": 3, "prescriber": "Dr Lin",
            "items": [{"medicine": "Chinese Angelica", "amount": 1.0, "unit": "g"},
                      {"medicine": "Barbary Wolfberry", "amount": 1.2, "unit": "g"}]}
IDLE = Backlog(in_progress=0, waiting={}, in_flight=set(), out_of_service={}, offline_cells=[])
QUEUES = ["claw_cell", "shelf_1", "shelf_2"]


def test_status_names_are_the_node_names_the_analyzers_group_by():
    assert diagnostics.status_name("/master") == "master"
    assert diagnostics.status_name("/claw_cell/vision") == "claw_cell: vision"
    assert diagnostics.status_name("/herb_2/claw_cell/vision") == "herb_2: claw_cell: vision"


def test_the_master_warns_while_authentication_is_off():
    status = master_status(False, "config/keys/trusted", IDLE, QUEUES, accepted=2, rejected=1)
    assert status.level == diagnostics.WARN
    assert status.message.startswith("authentication off")
    assert status.values["require_signatures"] == "false"
    assert status.values["trusted keys"] == "not used"
    assert (status.values["accepted since start"], status.values["rejected since start"]) == ("2", "1")


def test_the_master_is_ok_with_authentication_on_and_shows_its_queues():
    backlog = Backlog(in_progress=2, waiting={"shelf_1": 3, "shelf_2": 0}, in_flight={"shelf_1"},
                      out_of_service={"shelf_2": "spoon not empty"}, offline_cells=["herb_2"])
    status = master_status(True, "config/keys/trusted", backlog, QUEUES, accepted=2, rejected=0)
    assert status.level == diagnostics.OK
    assert status.message == "authentication on; 2 prescription(s) in progress"
    assert status.values["require_signatures"] == "true"
    assert status.values["trusted keys"] == "config/keys/trusted"
    assert status.values["prescriptions in progress"] == "2"
    assert status.values["queue shelf_1"] == "3 waiting, 1 in flight"
    assert status.values["queue shelf_2"] == "0 waiting, 0 in flight; out of service: spoon not empty"
    assert status.values["queue claw_cell"] == "0 waiting, 0 in flight"
    assert status.values["offline cells"] == "herb_2"
    assert master_status(True, "k", IDLE, QUEUES, 0, 0).values["offline cells"] == "none"


def test_the_master_warns_of_a_container_past_its_lots_expiry_date():
    status = master_status(True, "k", IDLE, QUEUES, 0, 0, expired=("shelf_1/slot_3", "drawer_2"))
    assert status.level == diagnostics.WARN
    assert status.message == ("lot past its expiry date in shelf_1/slot_3, drawer_2: nothing is dispensed from it "
                              "until it is emptied and refilled")
    assert status.values["expired lots"] == "shelf_1/slot_3, drawer_2"
    assert master_status(True, "k", IDLE, QUEUES, 0, 0).values["expired lots"] == "none"


def test_the_master_names_a_device_gone_from_the_graph_with_a_dose_in_flight_or_doses_waiting():
    backlog = Backlog(in_progress=1, waiting={"shelf_1": 2, "shelf_2": 1}, in_flight={"shelf_1"},
                      out_of_service={}, offline_cells=[])
    status = master_status(True, "k", backlog, QUEUES, 1, 0, absent=frozenset({"shelf_1"}))
    assert status.level == diagnostics.ERROR
    assert status.message.startswith("a dose in flight on shelf_1, whose device is not on the graph")
    assert status.values["queue shelf_1"] == "2 waiting, 1 in flight; its device is not on the graph"
    assert status.values["queue shelf_2"] == "1 waiting, 0 in flight"
    backlog.in_flight = set()
    status = master_status(True, "k", backlog, QUEUES, 1, 0, absent=frozenset({"shelf_1", "claw_cell"}))
    assert status.level == diagnostics.WARN
    assert status.message == "doses wait for shelf_1, whose device is not on the graph"  # claw_cell has none
    assert status.values["queue claw_cell"] == "0 waiting, 0 in flight; its device is not on the graph"


@pytest.fixture
def dispatcher(tmp_path):
    formulary = Formulary(str(tmp_path / "formulary.sqlite"))
    ledger = Ledger(str(tmp_path / "ledger.sqlite"))
    sent = []
    yield Dispatcher(formulary, ledger, lambda _: None, lambda _: None, sent.append), sent
    formulary.close()
    ledger.close()


def test_the_backlog_is_what_the_order_book_holds(dispatcher):
    d, sent = dispatcher
    assert d.backlog() == IDLE
    d.submit(GRANULES)
    backlog = d.backlog()
    assert backlog.in_progress == 1
    assert backlog.in_flight == {g.queue for g in sent} == {"shelf_1", "shelf_2"}
    assert sum(backlog.waiting.values()) == 0  # one spoonful of each, both sent
    d.out_of_service("shelf_2", "spoon not empty")
    assert d.backlog().out_of_service == {"shelf_2": "spoon not empty"}
    cell = d.cells()[0]
    d.set_cell_online(cell, False)
    assert d.backlog().offline_cells == [cell]


def vision(**changes):
    args = dict(camera="/claw_cell/stereo", capture_service="/claw_cell/stereo/capture", capture_ready=True,
                pairs=0, pair_age_s=None, camera_info=0, served=0, failed=0, last_request="",
                last_request_age_s=None, running_s=60.0, timeout_s=10.0)
    return vision_status(**{**args, **changes})


def test_vision_is_ok_while_its_capture_service_is_up_however_long_since_a_pair():
    status = vision(served=3, failed=1, pairs=3, pair_age_s=500.0, camera_info=2,
                    last_request="ok: Barbary Wolfberry: fill 0.42 at depth 31 mm", last_request_age_s=499.96)
    assert status.level == diagnostics.OK
    assert status.message == "3 request(s) served"
    assert status.values == {
        "camera": "/claw_cell/stereo, on request by /claw_cell/stereo/capture",
        "stereo pairs received": "3", "last stereo pair age (s)": "500.0", "camera info": "2 of 2 received",
        "requests served": "3", "requests failed": "1",
        "last request": "ok: Barbary Wolfberry: fill 0.42 at depth 31 mm", "last request age (s)": "500.0"}
    assert vision().values["last request"] == "none" and vision().values["last request age (s)"] == "never"


def test_vision_warns_when_its_capture_service_is_not_up():
    status = vision(capture_ready=False)
    assert status.level == diagnostics.WARN
    assert status.message == "camera capture service /claw_cell/stereo/capture is not available"


def test_vision_warns_when_a_streaming_camera_falls_silent():
    streaming = dict(capture_service="", capture_ready=False)
    assert vision(**streaming, pairs=9, pair_age_s=0.1).level == diagnostics.OK
    assert vision(**streaming, running_s=3.0).level == diagnostics.OK  # just started
    silent = vision(**streaming, pairs=9, pair_age_s=12.4)
    assert silent.level == diagnostics.WARN
    assert silent.message == "no stereo pair from /claw_cell/stereo for 12 s"
    assert silent.values["camera"] == "/claw_cell/stereo, streaming"
    never = vision(**streaming, running_s=30.0)
    assert never.level == diagnostics.WARN and "for 30 s" in never.message
