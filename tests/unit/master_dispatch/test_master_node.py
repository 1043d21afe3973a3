"""What the master node itself keeps beside the dispatcher: its sendings of goals when a device
restarts, and the times it puts in messages. One master node in this process, on a domain of its
own, with no device servers: a goal sent goes nowhere, as one lost with a device's old process."""
import time

import pytest
import rclpy
from rclpy.parameter import Parameter

from dispense_common import errors
from dispense_msgs.msg import DeviceStatus, PrescriptionStatus
from master_node.node import GOAL_RESPONSE_TIMEOUT_S, MasterNode, to_time_msg
from tests.ros_graph import fresh_domain_id

pytestmark = pytest.mark.timeout(60)

ANGELICA = {"id": "RX-R", "kind": "granules", "doses": 1, "prescriber": "Dr Lin",
            "items": [{"medicine": "Chinese Angelica", "amount": 0.8, "unit": "g"}]}


@pytest.fixture
def master(tmp_path):
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = MasterNode(context=context, parameter_overrides=[
        Parameter("state_dir", value=str(tmp_path / "state")), Parameter("require_signatures", value=False)])
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def restart(master, queue):
    """The device's status as its process publishes it: a new process starts its sequence again."""
    master._on_device_status(queue, DeviceStatus(state=DeviceStatus.IDLE), {"publication_sequence_number": 7})
    master._on_device_status(queue, DeviceStatus(state=DeviceStatus.IDLE), {"publication_sequence_number": 1})


def the_goal(master):
    assert master.dispatcher.submit(ANGELICA).state != PrescriptionStatus.REJECTED
    [goal] = master._outbox  # no server: the goal waits to be sent
    return goal


def test_a_goal_the_old_process_never_received_goes_to_the_new_one(master):
    goal = the_goal(master)
    restart(master, goal.queue)
    assert master._outbox == [goal]
    assert master.ledger.dose_state(goal.dose_id) == "dispatched"


def test_a_goal_lost_with_the_old_process_is_recorded_and_never_sent_again(master):
    goal = the_goal(master)
    master._outbox.remove(goal)
    master._transmit(goal, master._device_clients[goal.queue])  # sent, never answered
    restart(master, goal.queue)
    [record] = master.ledger.records(ANGELICA["id"])
    assert record.error_code == errors.DISCONNECTED and "not dispensed again" in record.error_text
    # Neither resent to the new process once its answer is overdue, nor waited for on stopping.
    later = time.monotonic() + 2 * GOAL_RESPONSE_TIMEOUT_S
    assert master._sendings.overdue(later, GOAL_RESPONSE_TIMEOUT_S) == []
    assert master._sendings.in_progress() == {} and master._outbox == []


@pytest.mark.parametrize("seconds, sec, nanosec", [(5.9999999999, 6, 0), (1.5, 1, 500_000_000), (0.0, 0, 0)])
def test_a_time_rounded_up_to_the_next_second_carries_into_it(seconds, sec, nanosec):
    t = to_time_msg(seconds)
    assert (t.sec, t.nanosec) == (sec, nanosec)
