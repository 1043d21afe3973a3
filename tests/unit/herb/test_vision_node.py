"""The vision node answers every request, whatever the image work raises: one vision node in this
process, its camera stood in for, on a domain of its own."""
import cv2
import pytest
import rclpy
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Image

from dispense_msgs.srv import FindGraspRegion
from sim_hardware.host_node import camera_info
from tests.ros_graph import fresh_domain_id
from vision_node import node as vision_node

pytestmark = pytest.mark.timeout(60)


def test_an_opencv_error_is_answered_as_a_failure_not_left_unanswered(monkeypatch):
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = vision_node.VisionNode(context=context,
                                  parameter_overrides=[rclpy.parameter.Parameter("capture_service", value="")])
    try:
        k = {"f": 800.0, "u0": 320.0, "v0": 240.0, "baseline_mm": 60.0, "width": 640, "height": 480}
        for side in ("left", "right"):
            node._on_info(side, camera_info(k, side, Time()))
        blank = Image(encoding="bgr8", height=480, width=640, step=640 * 3, data=bytes(640 * 480 * 3))
        node._fresh_pair = lambda: (blank, blank)

        def opencv_fails(*args, **kwargs):
            raise cv2.error("OpenCV: (-215:Assertion failed) !_src.empty() in function 'cvtColor'")
        monkeypatch.setattr(vision_node, "locate", opencv_fails)
        drawer = sorted(node.drawers)[0]
        request = FindGraspRegion.Request(drawer=drawer, claw_width_mm=60.0, joint_angles_deg=[0.0, 0.0, 0.0],
                                          platform_xyz_mm=[0.0, 0.0, 0.0])
        response = node._find(request, FindGraspRegion.Response())
        assert not response.success and not response.no_herb_in_view
        assert response.message.startswith(f"{drawer}: error: ") and "cvtColor" in response.message
        assert node._failed == 1
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
