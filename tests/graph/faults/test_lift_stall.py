"""The lift node over the simulated lift controller in process: a move that stalls homes the lift
and tries once more, as the shelf guide does (powder paper Fig. 24); before, the lift stayed
un-homed and refused every later bowl request while its status still said homed."""
import threading
import types

from dispense_common import errors
from tests.graph.faults.sim_lift import sim_lift


def bowl_request(shelf: int):
    return types.SimpleNamespace(request=types.SimpleNamespace(shelf=shelf, prescription_id="RX-1"),
                                 publish_feedback=lambda feedback: None)


def test_a_stalled_lift_homes_and_tries_once_more():
    with sim_lift() as (lift, _):
        lift.trigger_configure()
        lift.trigger_activate()
        controller = lift.backend.firmware
        controller.inject("stall", moves=1)  # one jam on the way, then the path is clear
        result = lift._bring(bowl_request(2), threading.Event())
        assert result.error_code == errors.OK, result.error_msg
        assert controller.axis.homed and lift.homed
        lift.schedule.release(2, "RX-1/0/0/0", "", 0.0)

        controller.inject("stall", moves=2)  # still jammed when it homes
        result = lift._bring(bowl_request(1), threading.Event())
        assert result.error_code == errors.STALL, result.error_msg
        assert lift.homed is controller.axis.homed is False  # the status says what the lift is
        assert lift.schedule.held_by is None  # the failed move gave the lift up
        lift.trigger_deactivate()
