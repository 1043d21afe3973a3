"""The vision node fed directly (no camera on the graph), one in this process on a domain of its
own: it matches its stereo pairs by stamp (a streaming camera's next left image, arriving before a
request reads the pair, is not taken with the previous right one), and answers every request
whatever the image work raises."""
import contextlib
import threading

import cv2
import pytest
import rclpy
from builtin_interfaces.msg import Time
from sensor_msgs.msg import CameraInfo, Image

from dispense_msgs.srv import FindGraspRegion
from sim_hardware.host_node import camera_info
from tests.ros_graph import fresh_domain_id
from vision_node import node as vision_node
from vision_node.node import VisionNode

pytestmark = pytest.mark.timeout(60)


@contextlib.contextmanager
def a_vision_node():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = VisionNode(context=context, parameter_overrides=[rclpy.parameter.Parameter("capture_service", value="")])
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def seeing_a_blank_pair(node) -> FindGraspRegion.Request:
    """The node's camera calibrated and showing nothing; a request for the first drawer."""
    k = {"f": 800.0, "u0": 320.0, "v0": 240.0, "baseline_mm": 60.0, "width": 640, "height": 480}
    for side in ("left", "right"):
        node._on_info(side, camera_info(k, side, Time()))
    blank = Image(encoding="bgr8", height=480, width=640, step=640 * 3, data=bytes(640 * 480 * 3))
    node._fresh_pair = lambda: (blank, blank)
    return FindGraspRegion.Request(drawer=sorted(node.drawers)[0], claw_width_mm=60.0,
                                   joint_angles_deg=[0.0, 0.0, 0.0], platform_xyz_mm=[0.0, 0.0, 0.0])


def image(sec: int) -> Image:
    msg = Image(encoding="bgr8", height=1, width=1, step=3, data=bytes(3))
    msg.header.stamp = Time(sec=sec)
    return msg


def test_a_request_gets_a_left_and_right_image_of_one_stamp():
    with a_vision_node() as node:
        for side in ("left", "right"):
            node._on_info(side, CameraInfo())
        got, waiting, wait_for = [], threading.Event(), node._cv.wait_for

        def waits(predicate, timeout):
            waiting.set()
            return wait_for(predicate, timeout)
        node._cv.wait_for = waits
        reader = threading.Thread(target=lambda: got.append(node._fresh_pair()))
        reader.start()
        assert waiting.wait(10)
        node._on_image("left", image(1))
        with node._cv:  # the newest left image comes before the request has read the pair
            node._on_image("right", image(1))
            node._on_image("left", image(2))
        reader.join(timeout=10)
        left, right = got[0]
        assert left.header.stamp == right.header.stamp == Time(sec=1)


def test_an_open_drawer_with_no_herb_in_view_is_answered_as_such():
    """The claw cell takes that answer for a drawer run empty (EMPTY: the master zeroes its stock),
    any other failure for a vision fault."""
    with a_vision_node() as node:
        request = seeing_a_blank_pair(node)
        response = node._answer(request, FindGraspRegion.Response())
        assert not response.success and response.no_herb_in_view, response.message
        request.platform_xyz_mm = [0.0]
        assert not node._answer(request, FindGraspRegion.Response()).no_herb_in_view


def test_an_opencv_error_is_answered_as_a_failure_not_left_unanswered(monkeypatch):
    """Unanswered, the claw would wait for its timeout to learn the vision failed."""
    with a_vision_node() as node:
        request = seeing_a_blank_pair(node)

        def opencv_fails(*args, **kwargs):
            raise cv2.error("OpenCV: (-215:Assertion failed) !_src.empty() in function 'cvtColor'")
        monkeypatch.setattr(vision_node, "locate", opencv_fails)
        response = node._find(request, FindGraspRegion.Response())
        assert not response.success and not response.no_herb_in_view
        assert response.message.startswith(f"{request.drawer}: error: ") and "cvtColor" in response.message
        assert node._failed == 1
