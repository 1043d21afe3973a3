"""What the lift's bowl and the claw cell's packets hold outlives a restart of their node: the
restarted node shows it again on its latched topic (before, a restarted lift showed only the
doses poured after the restart, in a "new" bowl that physically held the earlier ones too).
One node at a time, over its simulated controller in process, on a domain of its own; the
restart is a new node on the same state directory. A master that starts publishes each cell's
latest bowl exchange again, for a lift or claw cell that was down when it was confirmed."""
import threading

import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from claw_cell_node.node import ClawCellNode
from claw_cell_node.retrieval import Scan
from dispense_common import errors
from dispense_common.ledger import Ledger
from dispense_msgs.msg import BowlContents, BowlExchange, Packets
from dispense_msgs.srv import ReleaseBowl
from tests.graph.faults.sim_lift import active_lift
from tests.graph.faults.test_lift_hold import bowl_request
from tests.graph.sim_device import active_device, fill
from tests.ros_graph import graph_env, python_cmd, running, spinning_node, wait_until

pytestmark = pytest.mark.timeout(180)
LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def heard(node, msg_type, topic):
    """The latched message on `topic`, as a subscriber that joins now gets it."""
    got = []
    node.create_subscription(msg_type, topic, got.append, LATEST)
    assert wait_until(lambda: got, 10.0), f"nothing on {topic}"
    return got[-1]


def test_a_restarted_lift_shows_the_bowl_it_carries(tmp_path):
    with active_lift(state_dir=str(tmp_path)) as (lift, _):
        assert lift._bring(bowl_request(1), threading.Event()).error_code == errors.OK
        answer = lift._on_release(ReleaseBowl.Request(shelf=1, dose_id="RX-1/0/0/0", medicine="Chinese Angelica",
                                                      grams=3.0), ReleaseBowl.Response())
        assert answer.success
        lift.trigger_deactivate()
    with active_lift(state_dir=str(tmp_path)) as (lift, peer):
        bowl = heard(peer, BowlContents, "/lift/bowl")
        assert (bowl.bowl_id, bowl.prescription_id, list(bowl.dose_ids), list(bowl.grams), bowl.total_g) == (
            "bowl_1", "RX-1", ["RX-1/0/0/0"], [3.0], 3.0)
        lift.trigger_deactivate()


def test_a_restarted_claw_cell_shows_the_packets_on_its_turntable(tmp_path):
    with active_device(ClawCellNode, "/claw_cell", "claw_cell", tmp_path, sim_rate=60.0) as node:
        node.calibrations.fetch, node.calibrations.save = (lambda code, method: {}), (lambda code, model: None)
        points = iter([(35.0, 45.0), (105.0, 45.0), (35.0, 125.0), (105.0, 125.0), (70.0, 85.0)] * 4)
        node.packets.locate = lambda *args: Scan(*next(points), 1.0, 25.0)  # the vision node's part
        result = fill(node, "RX-A/0/2/0", 9.4, packet_index=2)
        assert result.error_code == 0, result.error_msg
        node.trigger_deactivate()
    with active_device(ClawCellNode, "/claw_cell", "claw_cell", tmp_path, sim_rate=60.0) as node:
        packets = heard(node, Packets, "/claw_cell/packets")
        assert (packets.turntable_id, packets.prescription_id) == ("turntable_1", "RX-A")
        [packet] = packets.packets
        assert (packet.packet_index, list(packet.dose_ids), list(packet.medicines)) == (
            2, ["RX-A/0/2/0"], ["Chinese Angelica"])
        assert list(packet.grams) == [result.measured_g] and packet.total_g == result.measured_g
        node.trigger_deactivate()


def test_a_state_file_that_cannot_be_read_is_reported_and_the_cell_starts_with_empty_packets(tmp_path):
    (tmp_path / "claw_cell_claw_cell.contents.json").write_text('{"sets": 2, "turnt')  # cut short
    with active_device(ClawCellNode, "/claw_cell", "claw_cell", tmp_path, sim_rate=60.0) as node:
        packets = heard(node, Packets, "/claw_cell/packets")
        assert packets.turntable_id == "turntable_1" and not packets.packets
        node.trigger_deactivate()


def test_a_starting_master_publishes_each_cells_last_exchange_again(tmp_path):
    (tmp_path / "state").mkdir()
    ledger = Ledger(str(tmp_path / "state" / "ledger.sqlite"))
    ledger.bowl_begun("powder", "RX-1")
    ledger.bowl_ready("RX-1")
    assert ledger.bowl_exchanged("powder", "RX-1", "op_wu")
    env = graph_env()
    args = python_cmd("-m", "master_node.node", "--ros-args", "-p", f"state_dir:={tmp_path / 'state'}",
                      "-p", "require_signatures:=false")
    with open(tmp_path / "master.log", "w") as log, running(args, env, lifetime_s=60, stdout=log, stderr=log), \
            spinning_node("exchanges_test", int(env["ROS_DOMAIN_ID"])) as node:
        got = []
        node.create_subscription(BowlExchange, "/bowl_exchanges", got.append, LATEST)
        assert wait_until(lambda: got, 30.0), (tmp_path / "master.log").read_text()[-2000:]
        assert [(m.cell, m.prescription_id, m.operator_id) for m in got] == [("powder", "RX-1", "op_wu")]
