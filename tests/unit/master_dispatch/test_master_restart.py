"""The master node started again on its state directory: what its latched /inventory says. One
master node in this process, on a domain of its own."""
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from dispense_common import errors
from dispense_common.ledger import Ledger
from dispense_msgs.msg import Inventory
from master_node.dispatcher import DeviceResult, Dispatcher
from master_node.formulary import Formulary
from master_node.node import LATCHED, MasterNode
from tests.ros_graph import fresh_domain_id

pytestmark = pytest.mark.timeout(60)

ANGELICA = {"id": "RX-A", "kind": "granules", "doses": 1, "prescriber": "Dr Lin",
            "items": [{"medicine": "Chinese Angelica", "amount": 0.8, "unit": "g"}]}


def test_the_inventory_a_restarted_master_publishes_has_what_it_took_off_the_stock_on_resume(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    formulary, ledger = Formulary(str(state / "formulary.sqlite")), Ledger(str(state / "ledger.sqlite"))
    sent = []
    d = Dispatcher(formulary, ledger, lambda _: None, lambda _: None, sent.append)
    d.submit(ANGELICA)
    [goal] = sent
    # The master stops right after the record is committed, before the dose is off the stock.
    ledger.record(d._record(goal, DeviceResult(errors.OK, measured_g=0.75, device="/shelf_1")))
    stock_before = formulary.stock(goal.container)
    formulary.close()
    ledger.close()

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    try:
        master = MasterNode(context=context, parameter_overrides=[
            Parameter("state_dir", value=str(state)), Parameter("require_signatures", value=False)])
        listener = rclpy.create_node("inventory_listener", context=context)
        published = []
        listener.create_subscription(Inventory, "/inventory", published.append, LATCHED)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(listener)
        deadline = time.monotonic() + 10
        while not published and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert published, "no inventory"
        grams = {i.container: i.grams for i in published[-1].items}
        assert grams[goal.container] == pytest.approx(stock_before - 0.75), "the inventory is from before resume"
        executor.shutdown()
        listener.destroy_node()
        master.destroy_node()
    finally:
        rclpy.shutdown(context=context)
