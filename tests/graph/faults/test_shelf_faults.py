"""A shelf out of service for two reasons at once serves again only when both are mended: its
platform jammed out over the bowl as it extended to pour, and the dose it weighed is still in
the spoon. Emptying the spoon used to put it back in service with its platform's position
unknown (its telemetry still telling the lift so), and homing it again used to do the same with
the spoon still full. One shelf node over the simulated shelf controller in process, on a
domain of its own."""
import time

import pytest
from rclpy.lifecycle import TransitionCallbackReturn

from dispense_msgs.msg import DeviceStatus
from shelf_weigher_node.node import ShelfWeigherNode
from tests.graph.sim_device import active_device, dose
from tests.ros_graph import wait_until

pytestmark = pytest.mark.timeout(120)


def test_a_shelf_serves_again_only_once_its_platform_is_homed_and_its_spoon_emptied(tmp_path):
    with active_device(ShelfWeigherNode, "/shelf_1", "shelf_1", tmp_path, sim_rate=20.0) as shelf:
        firmware = shelf.backend.firmware
        released = []
        shelf.sequence.bring_bowl = lambda *a: firmware.inject("stall", axis="platform", extra_load_n=500.0,
                                                                 moves=20)  # the lift is there; the platform jams
        shelf.sequence.release_bowl = lambda *a: released.append(a) or True
        result = dose(shelf, "RX-A/0/0/0")
        assert result.error_code and "may still be out, over the lift" in result.error_msg
        assert released == [] and not shelf.homed and shelf.state == DeviceStatus.FAULT
        assert wait_until(lambda: "spoon reads" in shelf.last_error, 30.0), shelf.last_error
        assert "may still be out" in shelf.last_error  # both reasons stand

        firmware.inject("spoon_emptied")
        assert wait_until(lambda: "spoon reads" not in shelf.last_error, 30.0), shelf.last_error
        time.sleep(1.0)
        assert shelf.state == DeviceStatus.FAULT and "may still be out" in shelf.last_error and not shelf.homed

        firmware.platform.extra_load_n, firmware.platform.extra_load_moves = 0.0, 0  # freed by hand
        assert shelf.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert shelf.trigger_activate() == TransitionCallbackReturn.SUCCESS  # homed again
        assert shelf.state != DeviceStatus.FAULT and shelf.homed and shelf.last_error == ""
        shelf.trigger_deactivate()
