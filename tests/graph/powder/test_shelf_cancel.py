"""Cancelling a dispense goal on a live shelf weigher node (its own process, on a simulated
controller in process): the cancel reaches the work wherever it is, here waiting for a lift
that does not come (no lift on the graph), and the shelf answers CANCELLED at once with the
mechanism made safe and the spoon's powder named, instead of waiting out the lift; a lift that
arrives as the cancel comes is released."""
import contextlib
import os
import re
import signal
import threading
import time

import pytest
from action_msgs.msg import GoalStatus

from dispense_msgs.action import DispenseFromGallipot
from dispense_tools.action_client import ActionClient
from shelf_weigher_node.node import LIFT_SERVER_WAIT_S
from tests.ros_graph import graph_env, python_cmd, running, spinning_node, wait_until

pytestmark = pytest.mark.timeout(120)
Goal = DispenseFromGallipot.Goal
Result = DispenseFromGallipot.Result


def shelf_args(tmp, sim_rate: float = 0.0):
    return python_cmd("-m", "shelf_weigher_node.node", "--ros-args", "-r", "__ns:=/shelf_1",
                      "--params-file", "config/params/shelf_1.yaml", "-p", "driver:=sim",
                      "-p", "sim_config:=config/sim_cell.yaml", "-p", "sim_device:=shelf_1",
                      "-p", f"sim_rate:={sim_rate}", "-p", f"state_dir:={tmp / 'state'}")


def dose_waiting_for_the_lift(client, dose_id: str, log, phase: int = Goal.PHASE_WAITING_FOR_LIFT,
                              target_g: float = 1.0, grams: float = 0.0):
    """Send a dose of shelf 1's first gallipot (1 g); return its goal handle once the shelf
    says it waits for the lift (or is in `phase` with at least `grams` weighed)."""
    reached = threading.Event()
    goal = Goal(dose_id=dose_id, prescription_id=dose_id.split("/")[0], medicine="Chinese Angelica",
                medicine_code="DANGGUI", slot=1, target_g=target_g, tolerance_g=0.2)
    sent = client.send_goal_async(goal, feedback_callback=lambda msg: reached.set()
                                  if msg.feedback.phase == phase and msg.feedback.grams >= grams else None)
    assert wait_until(sent.done, 30.0) and sent.result().accepted, log.read_text()[-2000:]
    assert reached.wait(60.0), log.read_text()[-2000:]
    return sent.result()


def test_a_cancel_while_waiting_for_the_lift_ends_the_dose_at_once(tmp_path):
    env = graph_env()
    log = tmp_path / "shelf.log"
    with open(log, "w") as out, running(shelf_args(tmp_path), env, lifetime_s=100, stdout=out, stderr=out), \
            spinning_node("cancel_test", int(env["ROS_DOMAIN_ID"])) as node:
        client = ActionClient(node, DispenseFromGallipot, "/shelf_1/dispense_from_gallipot")
        assert client.wait_for_server(timeout_sec=30.0), log.read_text()[-2000:]
        handle = dose_waiting_for_the_lift(client, "RX-CANCEL/0/0/0", log)

        cancelled_at = time.monotonic()
        handle.cancel_goal_async()
        result = handle.get_result_async()
        assert wait_until(result.done, 30.0), log.read_text()[-2000:]
        answered_s = time.monotonic() - cancelled_at

        # Not the lift's absence after LIFT_SERVER_WAIT_S: the cancel itself, within a second or two.
        assert answered_s < LIFT_SERVER_WAIT_S / 2, (answered_s, result.result().result.error_msg)
        assert result.result().status == GoalStatus.STATUS_CANCELED
        answer = result.result().result
        assert answer.error_code == Result.CANCELLED, answer.error_msg
        assert "waiting for the lift" in answer.error_msg and "left in the spoon" in answer.error_msg, \
            answer.error_msg


def test_deactivating_the_shelf_mid_dose_answers_the_goal_first(tmp_path):
    """A shelf taken out of service (lifecycle deactivate) while a dose is in progress stops the
    dose, makes the mechanism safe and answers the goal before its action server goes."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    env = graph_env()
    log = tmp_path / "shelf.log"
    with open(log, "w") as out, running(shelf_args(tmp_path), env, lifetime_s=100, stdout=out, stderr=out), \
            spinning_node("deactivate_test", int(env["ROS_DOMAIN_ID"])) as node:
        client = ActionClient(node, DispenseFromGallipot, "/shelf_1/dispense_from_gallipot")
        change = node.create_client(ChangeState, "/shelf_1/shelf_weigher/change_state")
        assert client.wait_for_server(timeout_sec=30.0) and change.wait_for_service(timeout_sec=30.0), \
            log.read_text()[-2000:]
        result = dose_waiting_for_the_lift(client, "RX-OFF/0/0/0", log).get_result_async()

        transition = change.call_async(ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE)))
        assert wait_until(result.done, 30.0), "the goal was dropped unanswered: " + log.read_text()[-2000:]
        assert wait_until(transition.done, 30.0) and transition.result().success, log.read_text()[-2000:]
        answer = result.result().result
        assert result.result().status == GoalStatus.STATUS_ABORTED
        assert answer.error_code == Result.CANCELLED and "left in the spoon" in answer.error_msg, answer.error_msg


def test_a_shelf_stopped_by_sigterm_mid_discharge_answers_the_goal_with_what_it_weighed(tmp_path):
    """SIGTERM (the launcher's stop, a service manager's) used to end the node's context at once:
    the dose stopped, but its result, the grams in the spoon, never went out, and the master
    could only call the dose's outcome unknown.

    The firmware is paced at 4 sim s per wall s: as fast as it could go, a loaded machine let
    the 8 g finish discharging between the 1 g feedback and the signal, and the stop then came
    before retracting instead of mid-discharge."""
    env = graph_env()
    log = tmp_path / "shelf.log"
    with open(log, "w") as out, running(shelf_args(tmp_path, sim_rate=4.0), env, lifetime_s=100, stdout=out, stderr=out) as proc, \
            spinning_node("sigterm_test", int(env["ROS_DOMAIN_ID"])) as node:
        client = ActionClient(node, DispenseFromGallipot, "/shelf_1/dispense_from_gallipot")
        assert client.wait_for_server(timeout_sec=30.0), log.read_text()[-2000:]
        handle = dose_waiting_for_the_lift(client, "RX-TERM/0/0/0", log, phase=Goal.PHASE_DISCHARGING,
                                           target_g=8.0, grams=1.0)
        result = handle.get_result_async()
        os.killpg(proc.pid, signal.SIGTERM)
        assert wait_until(result.done, 20.0), "the dose went unanswered: " + log.read_text()[-2000:]
        assert proc.wait(timeout=20.0) == 0, log.read_text()[-2000:]
    answer = result.result().result
    assert result.result().status == GoalStatus.STATUS_ABORTED
    assert answer.error_code == Result.CANCELLED and "left in the spoon" in answer.error_msg, answer.error_msg
    spoon_g = float(re.search(r"([0-9.]+) g left in the spoon", answer.error_msg).group(1))
    assert answer.measured_g == 0.0 and 1.0 <= spoon_g < 8.0, answer  # none poured; the spoon's named
    text = log.read_text()
    assert "SIGTERM received: stopping the 1 goal(s) in progress" in text and "Traceback" not in text, text[-2000:]


@contextlib.contextmanager
def lift_that_arrives_as_the_cancel_comes(domain_id: int, cancelled: threading.Event, releases: list,
                                          accept_late: bool = False):
    """A stand-in lift on its own executor: it accepts the bowl request (with accept_late, only
    once the test has cancelled the shelf's dose), and succeeds only once the test has cancelled
    the shelf's dose, refusing the shelf's cancel as too late."""
    import rclpy
    from rclpy.action import ActionServer, CancelResponse, GoalResponse
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.node import Node

    from dispense_msgs.action import BringBowlToShelf
    from dispense_msgs.srv import ReleaseBowl
    from dispense_tools.spin import stop_executor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = Node("stand_in_lift", namespace="/lift", context=context)
    group = ReentrantCallbackGroup()

    def execute(goal_handle):
        cancelled.wait(60.0)
        time.sleep(0.3)  # the shelf's cancel of this goal reaches a lift that has already arrived
        goal_handle.succeed()
        return BringBowlToShelf.Result(error_code=BringBowlToShelf.Result.NONE)

    def on_goal(_):
        if accept_late:
            cancelled.wait(60.0)
            time.sleep(0.3)  # the shelf has given up waiting for this answer
        return GoalResponse.ACCEPT

    def release(request, response):
        releases.append(request)
        response.success = True
        return response

    server = ActionServer(node, BringBowlToShelf, "bring_bowl_to_shelf", execute_callback=execute,
                          goal_callback=on_goal, cancel_callback=lambda _: CancelResponse.REJECT,
                          callback_group=group)
    node.create_service(ReleaseBowl, "release_bowl", release, callback_group=group)
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        yield
    finally:
        cancelled.set()
        stop_executor(executor, spinner)
        server.destroy()
        node.destroy_node()
        rclpy.shutdown(context=context)


@pytest.mark.parametrize("accept_late", [False, True], ids=["arrives", "answers late"])
def test_a_shelf_cancelled_as_the_lift_arrives_frees_the_lift(tmp_path, accept_late):
    """The lift cannot cancel a move it has finished: a shelf that gives up then must release it,
    or every other shelf waits out the lift's hold timeout; so must one that gave up before the
    lift had even answered its request."""
    env = graph_env()
    domain_id = int(env["ROS_DOMAIN_ID"])
    log = tmp_path / "shelf.log"
    cancelled, releases = threading.Event(), []
    with open(log, "w") as out, running(shelf_args(tmp_path), env, lifetime_s=100, stdout=out, stderr=out), \
            lift_that_arrives_as_the_cancel_comes(domain_id, cancelled, releases, accept_late), \
            spinning_node("cancel_test", domain_id) as node:
        client = ActionClient(node, DispenseFromGallipot, "/shelf_1/dispense_from_gallipot")
        assert client.wait_for_server(timeout_sec=30.0), log.read_text()[-2000:]
        handle = dose_waiting_for_the_lift(client, "RX-RACE/0/0/0", log)
        time.sleep(0.5)  # the bowl request is with the lift
        result = handle.get_result_async()
        handle.cancel_goal_async()
        cancelled.set()
        assert wait_until(result.done, 30.0), log.read_text()[-2000:]
        assert result.result().result.error_code == Result.CANCELLED, result.result().result.error_msg
        assert wait_until(lambda: releases, 15.0), "the shelf left the lift held: " + log.read_text()[-2000:]
        assert releases[0].shelf == 1 and releases[0].grams == 0.0 and releases[0].dose_id == "RX-RACE/0/0/0"
