"""The shelf weigher node around the sequence: a goal sent by hand while its platform may still
be out, a dose sent again after a re-activation, and a lift that does not arrive in time. One
shelf node over the simulated shelf controller in process, on a domain of its own; the lift is
stood in for."""
import threading
import time

import pytest
import rclpy
from rclpy.action import ActionServer, CancelResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn

from dispense_msgs.action import BringBowlToShelf
from dispense_msgs.msg import DeviceStatus
from dispense_msgs.srv import ReleaseBowl
from dispense_tools.spin import stop_executor
from shelf_weigher_node.node import ShelfWeigherNode
from shelf_weigher_node.sequence import DEVICE_FAULT, LIFT_UNAVAILABLE, SequenceError
from tests.graph.sim_device import active_device, dose

pytestmark = pytest.mark.timeout(120)


def jammed_dose(shelf, dose_id: str):
    """A dose whose platform jams out over the bowl as it extends to pour; its result."""
    firmware = shelf.backend.firmware
    shelf.sequence.bring_bowl = lambda *a: firmware.inject("stall", axis="platform", extra_load_n=500.0, moves=20)
    shelf.sequence.release_bowl = lambda *a: True
    result = dose(shelf, dose_id)
    assert "may still be out, over the lift" in result.error_msg and not shelf.homed, result.error_msg
    return result


def freed_by_hand(firmware) -> None:
    firmware.platform.extra_load_n, firmware.platform.extra_load_moves = 0.0, 0
    firmware.inject("spoon_emptied")


def test_a_goal_sent_by_hand_while_the_platform_may_be_out_is_refused_and_moves_nothing(tmp_path):
    with active_device(ShelfWeigherNode, "/shelf_1", "shelf_1", tmp_path) as shelf:
        firmware = shelf.backend.firmware
        jammed_dose(shelf, "RX-A/0/0/0")
        freed_by_hand(firmware)  # the operator at work on it as the goal comes
        at = (firmware.guide.x, firmware.platform.x)
        result = dose(shelf, "RX-B/0/0/0")
        assert result.error_code == DEVICE_FAULT, result.error_msg
        assert result.error_msg.startswith("not dispensed, the platform fault of shelf 1 stands: "), result.error_msg
        assert (firmware.guide.x, firmware.platform.x) == at and not firmware.platform.homed  # not homed for them
        shelf.trigger_deactivate()


def test_a_dose_sent_again_while_the_platform_fault_stands_is_answered_with_its_outcome_not_refused(tmp_path):
    """Refused as not dispensed, a dose that reached the bowl would be recorded so by the master."""
    with active_device(ShelfWeigherNode, "/shelf_1", "shelf_1", tmp_path) as shelf:
        first = jammed_dose(shelf, "RX-A/0/0/0")
        again = dose(shelf, "RX-A/0/0/0")
        assert (again.error_code, again.error_msg) == (first.error_code, first.error_msg)
        assert shelf.state == DeviceStatus.FAULT  # still out of service for new doses
        shelf.trigger_deactivate()


def test_a_dose_sent_again_after_a_reactivation_is_answered_with_its_outcome(tmp_path):
    with active_device(ShelfWeigherNode, "/shelf_1", "shelf_1", tmp_path) as shelf:
        first = jammed_dose(shelf, "RX-A/0/0/0")
        freed_by_hand(shelf.backend.firmware)
        assert shelf.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert shelf.trigger_activate() == TransitionCallbackReturn.SUCCESS
        again = dose(shelf, "RX-A/0/0/0")
        assert (again.error_code, again.error_msg) == (first.error_code, first.error_msg)
        # The platform it reports out was homed since: the answer does not take the shelf out again.
        assert shelf.homed and shelf.state != DeviceStatus.FAULT, shelf.last_error
        shelf.trigger_deactivate()


def test_a_lift_that_does_not_arrive_in_time_is_released(tmp_path):
    with active_device(ShelfWeigherNode, "/shelf_1", "shelf_1", tmp_path, lift_timeout_s=2.0) as shelf:
        lift = rclpy.create_node("lift", namespace="/lift", context=shelf.context)
        group, stop, released = ReentrantCallbackGroup(), threading.Event(), []

        def never_arrives(goal_handle):
            while not goal_handle.is_cancel_requested and not stop.is_set():
                time.sleep(0.01)
            goal_handle.canceled()
            return BringBowlToShelf.Result()

        def release(request, response):
            released.append(request.dose_id)
            response.success = False  # not held: it never arrived
            return response

        ActionServer(lift, BringBowlToShelf, "bring_bowl_to_shelf", execute_callback=never_arrives,
                     cancel_callback=lambda goal_handle: CancelResponse.ACCEPT, callback_group=group)
        lift.create_service(ReleaseBowl, "release_bowl", release, callback_group=group)
        executor = MultiThreadedExecutor(num_threads=2, context=shelf.context)
        executor.add_node(lift)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        try:
            with pytest.raises(SequenceError) as exc:
                shelf._bring_bowl("RX-A/0/0/0", "RX-A", threading.Event())
            assert exc.value.code == LIFT_UNAVAILABLE and "in time" in exc.value.text
            # Had it arrived just then, too late for the cancel, it would hold here until its hold timeout.
            assert released == ["RX-A/0/0/0"]
        finally:
            stop.set()
            stop_executor(executor, spinner)
            lift.destroy_node()
        shelf.trigger_deactivate()
