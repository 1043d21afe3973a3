"""Operator requests to a master with authentication on, the master in its own process: refills,
stock counts, bowl exchanges, cancellations and claw calibrations must be signed by a trusted
key, and each signed request is single-use by its request_id. Every request that passes
authentication is kept in the ledger."""
import json
import shutil
import threading

import pytest

from dispense_common import signing
from dispense_common.ledger import Ledger
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from dispense_msgs.msg import ClawCalibration, Prescription, PrescriptionStatus
from dispense_msgs.srv import CancelPrescription, CountStock, ExchangeBowl, Refill, SetClawCalibration
from dispense_tools.his_intake import to_message
from master_node.formulary import DATA_DIR
from tests.ros_graph import dispense_cli, graph_env, python_cmd, running, spinning_node, wait_until

pytestmark = pytest.mark.timeout(120)
TIMEOUT_S = 30.0


@pytest.fixture(scope="module")
def master(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("operator_auth")
    signing.make_key_pair(tmp / "keys", "op_wu")
    signing.make_key_pair(tmp / "rogue", "op_wu")  # same id, key not trusted
    # Room in the first drawer for two refills of 50 g.
    shutil.copytree(DATA_DIR, tmp / "data")
    herbs = tmp / "data" / "herb_cell.yaml"
    herbs.write_text(herbs.read_text().replace("stock_g: 500", "stock_g: 400", 1))
    env = graph_env()
    args = python_cmd("-m", "master_node.node", "--ros-args", "-p", f"state_dir:={tmp / 'state'}",
                      "-p", f"data_dir:={tmp / 'data'}",
                      "-p", "require_signatures:=true", "-p", f"trusted_keys:={tmp / 'keys'}")
    log = tmp / "master.log"
    with open(log, "w") as out, running(args, env, lifetime_s=100, stdout=out, stderr=out), \
            spinning_node("operator_auth_test", int(env["ROS_DOMAIN_ID"])) as node:
        refill = node.create_client(Refill, "/master/refill")
        calibrate = node.create_client(SetClawCalibration, "/master/set_claw_calibration")
        assert refill.wait_for_service(timeout_sec=TIMEOUT_S), log.read_text()[-2000:]
        exchange = node.create_client(ExchangeBowl, "/master/exchange_bowl")
        assert calibrate.wait_for_service(timeout_sec=TIMEOUT_S)
        assert exchange.wait_for_service(timeout_sec=TIMEOUT_S)
        cancel = node.create_client(CancelPrescription, "/master/cancel_prescription")
        assert cancel.wait_for_service(timeout_sec=TIMEOUT_S)
        count = node.create_client(CountStock, "/master/count_stock")
        assert count.wait_for_service(timeout_sec=TIMEOUT_S)
        yield {"refill": refill, "calibrate": calibrate, "exchange": exchange, "cancel": cancel, "count": count,
               "node": node, "env": env,
               "tmp": tmp,
               "key": signing.load_private_key(tmp / "keys" / "op_wu.pem"),
               "rogue": signing.load_private_key(tmp / "rogue" / "op_wu.pem")}


def call(client, request):
    future = client.call_async(request)
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    assert done.wait(TIMEOUT_S), "the master did not answer"
    return future.result()


def refill_request(request_id: str, key=None, **changes) -> Refill.Request:
    request = Refill.Request(container="drawer_1", medicine_code="", grams=50.0, lot="L-9", expires="2099-12-31",
                             operator_id="op_wu", request_id=request_id)
    if key is not None:
        request.signature = signing.sign(request, key, "op_wu", kind="refill")
    for name, value in changes.items():
        setattr(request, name, value)
    return request


def test_refills_need_a_trusted_signature_and_a_fresh_request_id(master):
    refill, key = master["refill"], master["key"]
    unsigned = call(refill, refill_request("refill/1"))
    assert not unsigned.success and unsigned.message == "refill refused: authentication failed: the refill is not signed"
    forged = call(refill, refill_request("refill/2", master["rogue"]))
    assert not forged.success and "forged, or altered" in forged.message
    altered = call(refill, refill_request("refill/3", key, grams=5000.0))
    assert not altered.success and "forged, or altered" in altered.message

    first = call(refill, refill_request("refill/4", key))
    assert first.success, first.message
    again = call(refill, refill_request("refill/5", key))  # the same refill, a new request
    assert again.success and again.item.grams == pytest.approx(first.item.grams + 50.0)
    replayed = call(refill, refill_request("refill/4", key))
    assert not replayed.success and "'refill/4' already used" in replayed.message

    kept = Ledger(str(master["tmp"] / "state" / "ledger.sqlite")).requests("refill")
    assert [(r["request_id"], r["accepted"], r["operator_id"]) for r in kept] == [
        ("refill/4", 1, "op_wu"), ("refill/5", 1, "op_wu")]
    assert json.loads(kept[0]["received"])["lot"] == "L-9"


def test_a_stock_count_sets_the_book_only_when_signed(master):
    request = CountStock.Request(container="drawer_2", medicine_code="BEISHASHEN", grams=420.0,
                                 reason="raked level after EMPTY", operator_id="op_wu", request_id="count_stock/1")
    refused = call(master["count"], request)
    assert not refused.success and refused.message.endswith("the count_stock is not signed")
    request.signature = signing.sign(request, master["key"], "op_wu", kind="count_stock")
    counted = call(master["count"], request)
    assert counted.success and counted.item.grams == pytest.approx(420.0), counted.message
    assert counted.message == ("drawer_2: counted 420.0 g, the book said 500.0 g (-80.0 g; raked level after "
                               "EMPTY)")
    replayed = call(master["count"], request)
    assert not replayed.success and "already used" in replayed.message
    too_much = CountStock.Request(container="drawer_2", grams=900.0, reason="stock take", operator_id="op_wu",
                                  request_id="count_stock/2")
    too_much.signature = signing.sign(too_much, master["key"], "op_wu", kind="count_stock")
    refused = call(master["count"], too_much)
    assert not refused.success and refused.message == ("stock count refused: drawer_2: a count of 900.0 g; it "
                                                       "holds 0 to 500 g")


def test_the_stock_card_shows_the_signed_count_and_not_the_refused_ones(master):
    card = dispense_cli(master["env"], "stock-card", "drawer_2")
    assert card.returncode == 0, card.stderr
    *rows, summary = card.stdout.splitlines()
    assert rows[-1].split()[2:5] == ["count", "-80.00", "420.00"] and rows[-1].endswith("raked level after EMPTY")
    assert sum(" count " in row for row in rows) == 1  # the unsigned, replayed and too large ones left no move
    assert summary.startswith("drawer_2 (BEISHASHEN ") and summary.endswith("420.0 g on the book")
    unknown = dispense_cli(master["env"], "stock-card", "drawer_9")
    assert unknown.returncode == 1 and "the formulary has no container 'drawer_9'" in unknown.stderr


def test_a_calibration_is_stored_only_when_signed(master):
    cal = ClawCalibration(herb="MAIDONG", method="least_squares", coefficients=[0.5, 0.1],
                          r_squared=0.9, params_json=json.dumps({"method": "least_squares", "a": 0.5, "b": 0.1, "r2": 0.9}))
    request = SetClawCalibration.Request(calibration=cal, operator_id="op_wu", request_id="cal/1")
    refused = call(master["calibrate"], request)
    assert not refused.success and "not signed" in refused.message
    request.signature = signing.sign(request, master["key"], "op_wu", kind="calibrate")
    stored = call(master["calibrate"], request)
    assert stored.success, stored.message
    replayed = call(master["calibrate"], request)
    assert not replayed.success and "already used" in replayed.message


def test_a_bowl_exchange_is_heard_only_when_signed(master):
    request = ExchangeBowl.Request(cell="powder", prescription_id="RX-1", operator_id="op_wu",
                                   request_id="exchange_bowl/1")
    refused = call(master["exchange"], request)
    assert not refused.success
    assert refused.message == "bowl exchange refused: authentication failed: the exchange_bowl is not signed"
    request.signature = signing.sign(request, master["key"], "op_wu", kind="exchange_bowl")
    heard = call(master["exchange"], request)  # authenticated; but no bowl waits on this master
    assert not heard.success and "no bowl waits to be taken off cell 'powder'" in heard.message
    kept = Ledger(str(master["tmp"] / "state" / "ledger.sqlite")).requests("exchange_bowl")
    assert [(r["request_id"], r["accepted"]) for r in kept] == [("exchange_bowl/1", 0)]
    replayed = call(master["exchange"], request)
    assert not replayed.success and "already used" in replayed.message


def test_a_cancellation_is_heard_only_when_signed_and_stops_the_prescription(master):
    node, statuses = master["node"], []
    node.create_subscription(PrescriptionStatus, "/prescription_status", statuses.append, QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    orders = node.create_publisher(Prescription, "/prescriptions",
                                   QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    assert wait_until(lambda: orders.get_subscription_count() > 0, TIMEOUT_S)
    rx = {"id": "RX-CANCEL", "prescriber": "Dr Lin", "source": "test", "patient": "", "formula": "",
          "kind": "granules", "doses": 1, "notes": "", "overrides": [],
          "items": [{"medicine": "Chinese Angelica", "amount": 1.0, "unit": "g", "note": ""}]}
    orders.publish(to_message(signing.signed(rx, master["key"], "op_wu")))

    def told():
        return [s for s in statuses if s.prescription_id == "RX-CANCEL"]
    # No shelf runs here: its dose waits in the master for the shelf's server.
    assert wait_until(lambda: any(s.state == PrescriptionStatus.IN_PROGRESS for s in told()), TIMEOUT_S), told()
    request = CancelPrescription.Request(prescription_id="RX-CANCEL", operator_id="op_wu",
                                         reason="sent twice", request_id="cancel/1")
    refused = call(master["cancel"], request)
    assert refused.message == "cancellation refused: authentication failed: the cancel is not signed"
    request.signature = signing.sign(request, master["key"], "op_wu", kind="cancel")
    done = call(master["cancel"], request)
    assert done.success and done.message == "RX-CANCEL cancelled by op_wu: sent twice: 1 dose(s) not dispensed"
    assert wait_until(lambda: told()[-1].state == PrescriptionStatus.FAILED, TIMEOUT_S), told()
    # Its dose was withdrawn before any shelf had it, so its bowl holds nothing of it: no exchange.
    assert told()[-1].code == "CANCELLED"
    assert told()[-1].reason == "cancelled by op_wu: sent twice; 0 of 1 doses dispensed"
    ledger = Ledger(str(master["tmp"] / "state" / "ledger.sqlite"))
    assert ledger.bowls_waiting() == {} and ledger.bowls() == []
    [record] = ledger.records("RX-CANCEL")
    assert record.error_text == "not dispensed: cancelled by op_wu: sent twice"
