"""Vision node of the herb-claw cell: finds where to grasp in the open drawer.

Subscribes to the stereo camera's rectified left/right sensor_msgs/Image (bgr8 or rgb8; a real
camera's through stereo_image_proc, `image_topic` image_rect_color) and CameraInfo; serves
find_grasp_region (dispense_msgs/srv/FindGraspRegion): takes a fresh pair (on the simulated
cell by triggering the camera's capture service, on a real camera the next pair to arrive),
runs the HSV filter and ROI scan with the herb's colour range from the formulary, triangulates
and converts to the arm and drawer frames (vision_node.locate, pure), and publishes the left
image with the ROI drawn on vision/debug_image for rqt_image_view.

Its status on /diagnostics ("claw_cell: vision") counts the requests served and the stereo pairs
received; it is WARN while the camera cannot deliver: a capture service that is not up, or a
streaming camera that has sent no pair for image_timeout_s.
"""
import pathlib
import threading
import time
import traceback

import numpy as np
import rclpy
import yaml
from geometry_msgs.msg import Point
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from dispense_msgs.srv import FindGraspRegion
from dispense_tools import diagnostics
from dispense_tools.clock_thread import ClockThread
from dispense_tools.spin import spin
from master_node.formulary import DATA_DIR
from vision_node.grasp_finder import NoHerbInView
from vision_node.locate import locate
from vision_node.stereo import Intrinsics


def image_array(msg: Image) -> np.ndarray:
    """A bgr8 or rgb8 Image as a BGR array; rows may be padded (`step` bytes each)."""
    if msg.encoding not in ("bgr8", "rgb8"):
        raise ValueError(f"expected bgr8 or rgb8 colour images (the HSV filter needs colour), got {msg.encoding}")
    if msg.step < msg.width * 3:
        raise ValueError(f"image step {msg.step} is less than its {msg.width} pixels of 3 bytes")
    rows = np.frombuffer(bytes(msg.data), np.uint8)[:msg.height * msg.step].reshape(msg.height, msg.step)
    pixels = rows[:, :msg.width * 3].reshape(msg.height, msg.width, 3)
    return np.ascontiguousarray(pixels[:, :, ::-1] if msg.encoding == "rgb8" else pixels)


def intrinsics(left: CameraInfo, right: CameraInfo) -> Intrinsics:
    """The rectified pair's projection: P, not K, which is the raw (distorted) image's
    (sensor_msgs/CameraInfo). P_right[3] = -fx * baseline, the baseline in metres."""
    f = left.p[0]
    return Intrinsics(f=f, u0=left.p[2], v0=left.p[6], width=left.width, height=left.height,
                      baseline_mm=-right.p[3] / right.p[0] * 1000.0)


def image_qos(name: str) -> QoSProfile:
    """Depth 2 either way: only the newest pair matters."""
    if name == "reliable":
        return QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
    if name == "sensor_data":
        return QoSProfile(depth=2, reliability=ReliabilityPolicy.BEST_EFFORT)
    raise ValueError(f"image_qos must be reliable or sensor_data, not {name!r}")


def vision_status(*, camera: str, capture_service: str, capture_ready: bool, pairs: int, pair_age_s: float | None,
                  camera_info: int, served: int, failed: int, last_request: str, last_request_age_s: float | None,
                  running_s: float, timeout_s: float) -> diagnostics.Status:
    """The vision node's diagnostic status. Ages are wall seconds (None: never); a camera that
    renders on request (capture_service) sends nothing between requests, so only a streaming
    camera's silence is a warning."""
    def age(seconds):
        return "never" if seconds is None else f"{seconds:.1f}"
    values = {
        "camera": f"{camera}, on request by {capture_service}" if capture_service else f"{camera}, streaming",
        "stereo pairs received": str(pairs),
        "last stereo pair age (s)": age(pair_age_s),
        "camera info": f"{camera_info} of 2 received",
        "requests served": str(served),
        "requests failed": str(failed),
        "last request": last_request or "none",
        "last request age (s)": age(last_request_age_s),
    }
    silent_s = running_s if pair_age_s is None else pair_age_s
    if capture_service and not capture_ready:
        return diagnostics.Status(diagnostics.WARN, f"camera capture service {capture_service} is not available",
                                  values)
    if not capture_service and silent_s > timeout_s:
        return diagnostics.Status(diagnostics.WARN, f"no stereo pair from {camera} for {silent_s:.0f} s", values)
    return diagnostics.Status(diagnostics.OK, f"{served} request(s) served", values)


class VisionNode(Node):
    def __init__(self, **kwargs):  # kwargs as rclpy.node.Node takes them, e.g. to compose nodes
        super().__init__("vision", **kwargs)
        self._clock_thread = ClockThread(self)  # off the MultiThreadedExecutor
        self._declare("drawers_file", str(DATA_DIR / "herb_cell.yaml"),
                      "drawer layout with each herb's HSV range (the formulary's herb cell file)")
        self._declare("camera_namespace", "stereo", "namespace of the stereo camera's topics")
        self._declare("capture_service", "stereo/capture",
                      "std_srvs/Trigger that makes the camera publish one pair; empty: a streaming camera")
        self._declare("claw_breadth_mm", 28.0, "claw jaw breadth across the opening (ROI columns)")
        self._declare("image_timeout_s", 10.0, "longest wait for a fresh stereo pair, wall seconds")
        self._declare("image_topic", "image_raw", "each side's rectified image topic under the camera namespace: "
                      "image_raw for a camera that publishes rectified images (the simulated one), "
                      "image_rect_color from stereo_image_proc")
        self._declare("image_qos", "reliable", "QoS of the image subscriptions: reliable, or sensor_data for a "
                      "camera that publishes best effort")
        layout = yaml.safe_load(pathlib.Path(self._param("drawers_file")).read_text(encoding="utf-8"))
        self.drawers = {d["id"]: dict(d, slot=i) for i, d in enumerate(layout["drawers"])}
        group = ReentrantCallbackGroup()
        cam = self._param("camera_namespace")
        self._pair = {}
        self._pair_count = 0
        self._matched = None  # the newest left and right images of one stamp
        self._pair_time: float | None = None  # time.monotonic() of the last pair
        self._cv = threading.Condition()
        self._started = time.monotonic()
        self._served = self._failed = 0
        self._last_request, self._last_request_time = "", None
        qos = image_qos(self._param("image_qos"))
        for side in ("left", "right"):
            self.create_subscription(Image, f"{cam}/{side}/{self._param('image_topic')}",
                                     lambda m, s=side: self._on_image(s, m), qos, callback_group=group)
            self.create_subscription(CameraInfo, f"{cam}/{side}/camera_info",
                                     lambda m, s=side: self._on_info(s, m), 2, callback_group=group)
        self._info = {}
        self._debug_pub = self.create_publisher(Image, "vision/debug_image", 2)
        capture = self._param("capture_service")
        self._capture = self.create_client(Trigger, capture, callback_group=group) if capture else None
        self._camera_name = self.resolve_topic_name(cam)  # full names, for the diagnostics
        self._capture_name = self.resolve_service_name(capture) if capture else ""
        self.create_service(FindGraspRegion, "find_grasp_region", self._find, callback_group=group)
        diagnostics.publish_periodically(self, self._diagnostic_status)
        self.get_logger().info(f"vision ready; {len(self.drawers)} drawers from {self._param('drawers_file')}")

    def _declare(self, name, default, description):
        self.declare_parameter(name, default, ParameterDescriptor(description=description))

    def _param(self, name):
        return self.get_parameter(name).value

    def _on_image(self, side, msg):
        with self._cv:
            self._pair[side] = msg
            if "left" in self._pair and "right" in self._pair and \
                    self._pair["left"].header.stamp == self._pair["right"].header.stamp:
                # Kept as a pair: a streaming camera's next left image may come before a request
                # reads this one, and must not be matched with this right one.
                self._matched = (self._pair["left"], self._pair["right"])
                self._pair_count += 1
                self._pair_time = time.monotonic()
                self._cv.notify_all()

    def _on_info(self, side, msg):
        with self._cv:  # a request may be waiting for both sides' camera info along with the pair
            self._info[side] = msg
            self._cv.notify_all()

    def _fresh_pair(self):
        with self._cv:
            seen = self._pair_count
        if self._capture is not None:
            if not self._capture.wait_for_service(timeout_sec=self._param("image_timeout_s")):
                raise RuntimeError(f"camera capture service {self._capture.srv_name} not available")
            done = threading.Event()
            future = self._capture.call_async(Trigger.Request())
            future.add_done_callback(lambda _: done.set())
            if not done.wait(self._param("image_timeout_s")) or not future.result().success:
                reason = future.result().message if future.done() else "no answer"
                raise RuntimeError(f"camera capture failed: {reason}")
        with self._cv:
            if not self._cv.wait_for(lambda: self._pair_count > seen and len(self._info) == 2,
                                     self._param("image_timeout_s")):
                raise RuntimeError("no fresh stereo pair from the camera")
            return self._matched

    def _find(self, request, response):
        self._answer(request, response)
        with self._cv:
            self._served += 1
            self._failed += not response.success
            self._last_request = f"{'ok' if response.success else 'failed'}: {response.message}"
            self._last_request_time = time.monotonic()
        return response

    def _answer(self, request, response):
        drawer = self.drawers.get(request.drawer)
        if drawer is None:
            response.success, response.message = False, f"unknown drawer {request.drawer!r}"
            return response
        if len(request.joint_angles_deg) != 3 or len(request.platform_xyz_mm) != 3:
            response.success, response.message = False, "joint_angles_deg and platform_xyz_mm need 3 values each"
            return response
        try:
            left, right = self._fresh_pair()
            box = drawer["hsv"][0]
            found = locate(image_array(left), image_array(right), intrinsics(self._info["left"], self._info["right"]),
                           list(request.platform_xyz_mm), list(request.joint_angles_deg), drawer["slot"],
                           request.claw_width_mm, self._param("claw_breadth_mm"), box["lo"], box["hi"],
                           candidates=max(1, request.candidates),
                           avoid_xy=list(zip(request.avoid_drawer_xy_mm[0::2], request.avoid_drawer_xy_mm[1::2])))
        except Exception as exc:  # an OpenCV cv2.error too: unanswered, the claw would wait for a timeout
            # What the camera or the image says is a RuntimeError or ValueError; anything else is a
            # defect, named by its type and logged with where it came from.
            expected = isinstance(exc, (RuntimeError, ValueError))
            response.success = False
            response.message = f"{request.drawer}: {exc}" if expected else \
                f"{request.drawer}: {type(exc).__name__}: {exc}"
            response.no_herb_in_view = isinstance(exc, NoHerbInView)
            self.get_logger().error(response.message if expected else f"{response.message}\n{traceback.format_exc()}")
            return response
        t = found.target
        response.success = True
        response.message = f"{drawer['medicine']}: fill {t.fill:.2f} at depth {t.depth_mm:.0f} mm"
        response.roi_x, response.roi_y, response.roi_width, response.roi_height = (int(v) for v in t.roi)
        response.fill_fraction = float(t.fill)
        response.depth_mm = float(t.depth_mm)
        response.point_camera = Point(x=float(t.p_camera[0]), y=float(t.p_camera[1]), z=float(t.p_camera[2]))
        response.point_arm = Point(x=float(t.p_arm[0]), y=float(t.p_arm[1]), z=float(t.p_arm[2]))
        response.drawer_x_mm, response.drawer_y_mm, response.bed_mm = found.x_mm, found.y_mm, found.bed_mm
        debug = Image(height=t.debug.shape[0], width=t.debug.shape[1], encoding="bgr8", step=t.debug.shape[1] * 3,
                      data=np.ascontiguousarray(t.debug).tobytes())
        debug.header = left.header
        self._debug_pub.publish(debug)
        return response

    def _diagnostic_status(self) -> diagnostics.Status:
        now = time.monotonic()
        with self._cv:
            pairs, pair_time, served, failed = self._pair_count, self._pair_time, self._served, self._failed
            last_request, last_time = self._last_request, self._last_request_time
        return vision_status(
            camera=self._camera_name, capture_service=self._capture_name,
            capture_ready=self._capture is not None and self._capture.service_is_ready(), pairs=pairs,
            pair_age_s=None if pair_time is None else now - pair_time, camera_info=len(self._info),
            served=served, failed=failed, last_request=last_request,
            last_request_age_s=None if last_time is None else now - last_time,
            running_s=now - self._started, timeout_s=self._param("image_timeout_s"))

    def destroy_node(self):
        self._clock_thread.close()
        super().destroy_node()


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = VisionNode()
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
