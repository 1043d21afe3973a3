"""A device node whose activation failed (the lift jammed while homing) is ready again once an
operator has cleared the jam and activated it again: its status says so, and the master, which
keeps a device whose status is FAULT out of service, gives it work again. One lift node in this
process, on a simulated controller in process, on a domain of its own."""
import pytest
from rclpy.lifecycle import TransitionCallbackReturn

from dispense_msgs.msg import DeviceStatus
from tests.graph.faults.sim_lift import sim_lift

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def lift():
    with sim_lift() as (node, _):
        yield node


def test_a_device_whose_activation_failed_is_ready_once_activated_again(lift):
    assert lift.trigger_configure() == TransitionCallbackReturn.SUCCESS
    lift.backend.firmware.inject("stall", moves=1)  # a jam no motor moves, for the homing run
    assert lift.trigger_activate() != TransitionCallbackReturn.SUCCESS
    assert lift.state == DeviceStatus.FAULT and "activation failed" in lift.last_error

    assert lift.trigger_activate() == TransitionCallbackReturn.SUCCESS  # the jam is gone
    assert lift.state == DeviceStatus.IDLE and lift.homed and lift.last_error == ""


def test_a_fault_raised_for_another_reason_outlives_a_reactivation(lift):
    assert lift.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert lift.trigger_activate() == TransitionCallbackReturn.SUCCESS
    lift.raise_fault("bowl", 50, "bowl missing from the lift")
    assert lift.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert lift.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert lift.state == DeviceStatus.FAULT and lift.last_error == "bowl missing from the lift"
