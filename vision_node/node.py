"""Vision node of the herb-claw cell: finds where to grasp in the open drawer.

Subscribes to the stereo camera's left/right sensor_msgs/Image and CameraInfo; serves
find_grasp_region (dispense_msgs/srv/FindGraspRegion): takes a fresh pair (on the simulated
cell by triggering the camera's capture service, on a real camera the next pair to arrive),
runs the HSV filter and ROI scan with the herb's colour range from the formulary, triangulates
and converts to the arm and drawer frames (vision_node.locate, pure), and publishes the left
image with the ROI drawn on vision/debug_image for rqt_image_view.
"""
import pathlib
import threading

import numpy as np
import rclpy
import yaml
from geometry_msgs.msg import Point
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from dispense_msgs.srv import FindGraspRegion
from dispense_tools.clock_thread import ClockThread
from dispense_tools.spin import spin
from master_node.formulary import DATA_DIR
from vision_node.locate import locate
from vision_node.stereo import Intrinsics


def image_array(msg: Image) -> np.ndarray:
    if msg.encoding != "bgr8":
        raise ValueError(f"expected bgr8 images, got {msg.encoding}")
    return np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width, 3)


def intrinsics(left: CameraInfo, right: CameraInfo) -> Intrinsics:
    f = left.k[0]
    return Intrinsics(f=f, u0=left.k[2], v0=left.k[5], width=left.width, height=left.height,
                      baseline_mm=-right.p[3] / f * 1000.0)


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
        layout = yaml.safe_load(pathlib.Path(self._param("drawers_file")).read_text(encoding="utf-8"))
        self.drawers = {d["id"]: dict(d, slot=i) for i, d in enumerate(layout["drawers"])}
        group = ReentrantCallbackGroup()
        cam = self._param("camera_namespace")
        self._pair = {}
        self._pair_count = 0
        self._cv = threading.Condition()
        for side in ("left", "right"):
            self.create_subscription(Image, f"{cam}/{side}/image_raw",
                                     lambda m, s=side: self._on_image(s, m), 2, callback_group=group)
            self.create_subscription(CameraInfo, f"{cam}/{side}/camera_info",
                                     lambda m, s=side: self._on_info(s, m), 2, callback_group=group)
        self._info = {}
        self._debug_pub = self.create_publisher(Image, "vision/debug_image", 2)
        capture = self._param("capture_service")
        self._capture = self.create_client(Trigger, capture, callback_group=group) if capture else None
        self.create_service(FindGraspRegion, "find_grasp_region", self._find, callback_group=group)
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
                self._pair_count += 1
                self._cv.notify_all()

    def _on_info(self, side, msg):
        self._info[side] = msg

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
            return self._pair["left"], self._pair["right"]

    def _find(self, request, response):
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
        except (RuntimeError, ValueError) as exc:
            response.success, response.message = False, f"{request.drawer}: {exc}"
            self.get_logger().error(response.message)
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
