"""A claw cell whose packet failed with herbs on its pan is out of service (FAULT, so the master
sends it nothing) until the pan weighs empty again, and names the herbs in the failed packet's
result; one whose herb's next packet does not come closes the herb's drawer. One claw cell node over the simulated claw controller in process, on a domain of its own;
the vision and the master's calibration service are stood in for."""
import time

import pytest

from claw_cell_node.node import ClawCellNode
from claw_cell_node.packets import vision_error
from claw_cell_node.retrieval import Scan
from dispense_common import errors
from dispense_msgs.action import FillPacketWithHerb
from dispense_msgs.msg import DeviceStatus
from tests.graph.sim_device import active_device, fill
from tests.ros_graph import wait_until

pytestmark = pytest.mark.timeout(120)


def test_herbs_left_on_the_pan_take_the_claw_cell_out_of_service_until_it_is_emptied(tmp_path):
    with active_device(ClawCellNode, "/claw_cell", "claw_cell", tmp_path, sim_rate=60.0, recheck_period_s=0.2) as node:
        # A master without a calibration of the herb, which takes the refined one.
        node.calibrations.fetch, node.calibrations.save = (lambda code, method: {}), (lambda code, model: None)
        images, camera_fails = [], [True]

        def locate(*args):  # a new point of the drawer each time, as the camera would find them
            images.append(args)
            # From the image taken ahead after the second grasp: that one is only dropped, and the
            # scan for the third grasp fails with two on the pan.
            if len(images) >= 3 and camera_fails[0]:
                raise vision_error("drawer_4", "drawer_4: camera capture failed: no answer")
            n = len(images)
            return Scan(35.0 + 35.0 * (n % 3), 45.0 + 40.0 * (n // 3 % 3), 1.0, 25.0)
        node.packets.locate = locate
        result = fill(node, "RX-A/0/0/0", 40.0)  # two grasps or more
        assert result.error_code == FillPacketWithHerb.Result.VISION_FAILED, result.error_msg
        assert result.grasps == 2 and result.measured_g > 5.0 and result.container_tag == "DR-4"
        assert "on the pan, not in packet 0" in result.error_msg
        assert node.state == DeviceStatus.FAULT and "the pan holds" in node.last_error
        assert node.last_error_code == errors.DEVICE_FAULT
        time.sleep(1.0)  # several re-checks: the pan still holds them
        assert node.state == DeviceStatus.FAULT

        node.backend.firmware.inject("pan_emptied")  # a person takes them off the pan
        assert wait_until(lambda: node.state != DeviceStatus.FAULT, 30.0), node.last_error
        assert node.last_error == ""
        camera_fails[0] = False
        again = fill(node, "RX-B/0/0/0", 9.4)
        assert again.error_code == 0 and abs(again.measured_g - 9.4) <= 2.0, again.error_msg
        node.trigger_deactivate()


def test_a_drawer_whose_herb_gets_no_further_packet_is_closed_and_reopened_if_one_comes(tmp_path):
    with active_device(ClawCellNode, "/claw_cell", "claw_cell", tmp_path, sim_rate=60.0, recheck_period_s=0.2,
                       drawer_idle_close_s=1.0) as node:
        node.calibrations.fetch, node.calibrations.save = (lambda code, method: {}), (lambda code, model: None)
        points = iter([(35.0, 45.0), (105.0, 45.0), (35.0, 125.0), (105.0, 125.0), (70.0, 85.0)] * 4)
        node.packets.locate = lambda *args: Scan(*next(points), 1.0, 25.0)
        first = fill(node, "RX-A/0/0/0", 9.4, last_packet=False)  # the herb's packets 1-4 are cancelled
        assert first.error_code == 0, first.error_msg
        assert node.driver.status().open == "drawer_4", "open for the herb's next packet"
        assert wait_until(lambda: node.packets.herb is None, 30.0), "the idle drawer is closed"
        status = node.driver.status()
        assert status.open == "-" and status.holding == 0 and node.state != DeviceStatus.FAULT
        late = fill(node, "RX-A/0/1/0", 9.4, packet_index=1, first_packet=False, last_packet=True)
        assert late.error_code == 0 and abs(late.measured_g - 9.4) <= 2.0, late.error_msg
        assert node.driver.status().open == "-"
        node.trigger_deactivate()
