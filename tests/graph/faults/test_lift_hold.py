"""A shelf that keeps the lift past its hold is left only once its platform is seen retracted on
the shelf's own axis telemetry: before, the lift drove on after hold_timeout_s whatever the
platform did, and a shelf that went quiet with its platform out over the bowl had the bowl run
into it. One lift node and a stand-in shelf publishing /shelf_1/axis in this process, on a
simulated controller in process, on a domain of their own."""
import threading
import time
import types

import pytest

from dispense_common import errors
from dispense_msgs.msg import AxisState, DeviceStatus
from dispense_tools.device_node import TELEMETRY
from tests.graph.faults.sim_lift import active_lift
from tests.ros_graph import wait_until

pytestmark = pytest.mark.timeout(90)
HOLD_S = 1.0


def bowl_request(shelf: int):
    return types.SimpleNamespace(request=types.SimpleNamespace(shelf=shelf, prescription_id="RX-1"),
                                 publish_feedback=lambda feedback: None)


def platform(position_mm: float, moving: bool = False, homed: bool = True) -> AxisState:
    return AxisState(axis="platform", steps=int(position_mm / 0.04), position_mm=position_mm, moving=moving,
                     limit_active=not moving, homed=homed)


def test_the_lift_stays_at_a_shelf_whose_platform_is_not_seen_in():
    with active_lift(hold_timeout_s=HOLD_S) as (lift, shelf):
        axis = shelf.create_publisher(AxisState, "/shelf_1/axis", TELEMETRY)
        assert lift._bring(bowl_request(1), threading.Event()).error_code == errors.OK
        results = []
        second = threading.Thread(target=lambda: results.append(lift._bring(bowl_request(2), threading.Event())),
                                  daemon=True)
        second.start()

        # Shelf 1 says nothing: not known to be clear.
        assert wait_until(lambda: lift.state == DeviceStatus.FAULT, 10.0)
        assert "shelf 1" in lift.last_error and "nothing heard" in lift.last_error
        assert "release_bowl" in lift.last_error  # how to free it by hand

        # Out over the bowl, then on its way back in: the lift still stays.
        for msg in (platform(100.0), platform(40.0, moving=True), platform(0.0, homed=False)):
            axis.publish(msg)
            time.sleep(4 * HOLD_S)
            assert second.is_alive() and lift.schedule.held_by == 1
        assert lift.state == DeviceStatus.FAULT

        axis.publish(platform(0.0))  # homed, at rest on the retracted switch
        second.join(30.0)
        assert not second.is_alive() and results[0].error_code == errors.OK, results
        assert lift.schedule.held_by == 2
        assert lift.state != DeviceStatus.FAULT and lift.last_error == ""
        lift.trigger_deactivate()
