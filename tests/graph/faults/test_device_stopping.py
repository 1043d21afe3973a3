"""Device nodes that stop serving answer every goal first: the lift's queued bowl requests when
it is deactivated (they were left running, blind to the stop, and one then held the lift for
good), and a goal that arrives while a node is stopping; a node shut down from active serves no
more. One lift node and a client node in this process, on a simulated controller in process,
on a domain of their own."""
import pytest
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.lifecycle import TransitionCallbackReturn

from dispense_msgs.action import BringBowlToShelf
from tests.graph.faults.sim_lift import active_lift
from tests.ros_graph import wait_until

pytestmark = pytest.mark.timeout(90)
Result = BringBowlToShelf.Result


@pytest.fixture
def graph():
    with active_lift() as (lift, client):
        action = ActionClient(client, BringBowlToShelf, "/lift/bring_bowl_to_shelf")
        assert action.wait_for_server(timeout_sec=20.0)
        yield lift, action


def send(action, shelf, dose_id):
    sent = action.send_goal_async(BringBowlToShelf.Goal(shelf=shelf, prescription_id="RX-1", dose_id=dose_id))
    assert wait_until(sent.done, 20.0)
    return sent.result()


def test_deactivating_the_lift_answers_its_queued_bowl_requests_and_frees_it(graph):
    lift, action = graph
    first = send(action, 1, "d1")
    done = first.get_result_async()
    assert wait_until(done.done, 30.0) and done.result().result.error_code == Result.NONE
    assert lift.schedule.held_by == 1  # shelf 1 pours; shelf 2 waits its turn
    waiting = send(action, 2, "d2")
    assert waiting.accepted
    answer = waiting.get_result_async()
    # Deactivated once the request waits in line, not after a fixed sleep: under load it may not yet.
    assert wait_until(lambda: lift.schedule.queue_length() == 1, 10.0), "the request never joined the queue"
    assert lift.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert wait_until(answer.done, 10.0), "the queued request was left unanswered"
    assert answer.result().status == GoalStatus.STATUS_ABORTED
    assert answer.result().result.error_code == Result.CANCELLED
    assert lift.schedule.queue_length() == 0


def test_a_goal_that_comes_while_the_node_stops_is_refused(graph):
    lift, action = graph
    lift.serving = False  # as from the first moment of stop_goals
    assert not send(action, 1, "d1").accepted


def test_a_shutdown_from_active_takes_the_action_server_down(graph):
    lift, action = graph
    assert lift.trigger_shutdown() == TransitionCallbackReturn.SUCCESS
    assert wait_until(lambda: not action.server_is_ready(), 10.0), "a finalized lift still serves bowls"
