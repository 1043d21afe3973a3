"""The simulated hardware of a cell as one process: firmware models on pseudo-terminals, plus
what only a simulation can offer, on ROS topics.

- every controller (shelf weighers, lift, claw cell) is served on its own pty by
  sim_hardware.pty_host, so the device nodes use their real serial driver;
- /clock carries simulated time (nodes run with use_sim_time);
- /sim/ground_truth (dispense_msgs/SimTruth) says how many grams really landed in the bowl or a
  packet, so accuracy is measured against truth, never only against our own load cells;
- the stereo camera on each herb cell's claw arm renders its open drawer: service
  /claw_cell/stereo/capture (std_srvs/Trigger) publishes one left/right pair of
  sensor_msgs/Image with their CameraInfo under /claw_cell/stereo/{left,right}/...; a
  further herb cell's under its namespace, /herb_2/claw_cell/stereo/...;
- /sim/inject_fault (dispense_msgs/InjectFault) injects device and link faults for tests.

    python -m sim_hardware.host_node --config config/sim_cell.yaml --ports-file run/ports.json --rate 30
"""
import argparse
import json
import os
import sys

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from dispense_msgs.msg import SimTruth
from dispense_msgs.srv import InjectFault
from dispense_tools.spin import spin
from sim_hardware.cell_config import SimCell, load_sim_cell
from sim_hardware.pty_host import PtyHost

MIN_CLOCK_PERIOD_S = 0.01  # simulated seconds between /clock messages at real time (100 Hz)
# Every node takes every /clock message in Python: one per tick at 60x real time was 4 800
# callbacks a second in each node, most of the idle cell's CPU (docs/performance.md). Bounded
# in wall time instead; the controllers keep their own clock, only ROS stamps get coarser.
CLOCK_WALL_HZ = 100.0


def clock_period_s(rate: float) -> float:
    """Simulated seconds between /clock messages at `rate` simulated seconds per wall second."""
    return max(MIN_CLOCK_PERIOD_S, rate / CLOCK_WALL_HZ)


def stamp(seconds: float) -> Time:
    sec = int(seconds)
    return Time(sec=sec, nanosec=int((seconds - sec) * 1e9))


class SimHostNode(Node):
    def __init__(self, cell: SimCell, host: PtyHost, clock_period: float = MIN_CLOCK_PERIOD_S):
        super().__init__("sim_hardware")
        self.cell = cell
        self.host = host
        self.clock_period = clock_period
        self._clock_pub = self.create_publisher(Clock, "/clock", 10)
        self._truth_pub = self.create_publisher(
            SimTruth, "/sim/ground_truth", QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE))
        self._image_pubs, self._info_pubs = {}, {}  # herb cell's device-name prefix -> side -> publisher
        for prefix in cell.herbs:
            ns = f"/{prefix}claw_cell/stereo"
            self._image_pubs[prefix] = {side: self.create_publisher(Image, f"{ns}/{side}/image_raw", 2)
                                        for side in ("left", "right")}
            self._info_pubs[prefix] = {side: self.create_publisher(CameraInfo, f"{ns}/{side}/camera_info", 2)
                                       for side in ("left", "right")}
            self.create_service(Trigger, f"{ns}/capture",
                                lambda request, response, prefix=prefix: self._capture(prefix, response))
        self.create_service(InjectFault, "/sim/inject_fault", self._inject)
        self._next_clock = 0.0
        host.on_tick = self._on_tick

    # Runs in the pty host's thread after every simulated tick. After Ctrl-C rclpy has shut
    # the context down before the host thread stops: publish nothing then.
    def _on_tick(self, sim_time: float) -> None:
        if not self.context.ok():
            return
        if sim_time >= self._next_clock:
            self._next_clock = sim_time + self.clock_period
            self._clock_pub.publish(Clock(clock=stamp(sim_time)))
        for delivery in self.cell.truth():
            self._truth_pub.publish(SimTruth(
                stamp=stamp(sim_time), dose_id=str(delivery.get("dose", "")),
                device=str(delivery.get("device", "")), destination=str(delivery.get("destination", "")),
                true_g=float(delivery["true_g"])))

    def _capture(self, prefix: str, response):
        rendered = self.host.call_held(self.cell.render_stereo, prefix)
        if rendered is None:
            response.success, response.message = False, "no drawer is open"
            return response
        now = stamp(self.host.sim_time)
        for side in ("left", "right"):
            image = rendered[side]
            msg = Image(height=image.shape[0], width=image.shape[1], encoding="bgr8",
                        is_bigendian=0, step=image.shape[1] * 3, data=np.ascontiguousarray(image).tobytes())
            msg.header.stamp = now
            msg.header.frame_id = f"stereo_{side}"
            self._image_pubs[prefix][side].publish(msg)
            self._info_pubs[prefix][side].publish(camera_info(rendered["intrinsics"], side, now))
        response.success = True
        response.message = json.dumps({"joints_deg": rendered.get("joints_deg", [])})
        return response

    def _inject(self, request, response):
        try:
            params = json.loads(request.params_json) if request.params_json else {}
            self.host.call(self.cell.inject, self.host, request.device, request.kind, params)
            response.success, response.message = True, f"{request.kind} injected into {request.device}"
        except (KeyError, ValueError, TypeError) as exc:
            response.success, response.message = False, f"cannot inject {request.kind!r} into {request.device!r}: {exc}"
        return response


def camera_info(k: dict, side: str, now: Time) -> CameraInfo:
    """Rectified pinhole camera; the right camera's projection carries -f * baseline (REP 104)."""
    f, u0, v0, b = k["f"], k["u0"], k["v0"], k["baseline_mm"] / 1000.0
    tx = -f * b if side == "right" else 0.0
    info = CameraInfo(height=int(k["height"]), width=int(k["width"]), distortion_model="plumb_bob",
                      d=[0.0] * 5, k=[f, 0.0, u0, 0.0, f, v0, 0.0, 0.0, 1.0],
                      r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                      p=[f, 0.0, u0, tx, 0.0, f, v0, 0.0, 0.0, 0.0, 1.0, 0.0])
    info.header.stamp = now
    info.header.frame_id = f"stereo_{side}"
    return info


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="simulation file, e.g. config/sim_cell.yaml")
    parser.add_argument("--ports-file", help="write {device: port} JSON here once the ptys are up")
    parser.add_argument("--rate", type=float, default=1.0, help="simulated seconds per wall second")
    parser.add_argument("--seed", type=int, default=1)
    args, ros_args = parser.parse_known_args(argv)
    try:
        cell = load_sim_cell(args.config, args.seed)
    except (OSError, ValueError, KeyError) as exc:
        print(f"sim_hardware: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=ros_args)
    host = PtyHost(cell.firmwares, rate=args.rate)
    node = None
    try:
        node = SimHostNode(cell, host, clock_period_s(args.rate))
        host.start()
        if args.ports_file:  # written last: its presence tells the launcher all is up
            with open(args.ports_file + ".tmp", "w") as f:
                json.dump(host.ports, f, indent=2)
            os.replace(args.ports_file + ".tmp", args.ports_file)
        node.get_logger().info(f"simulated cell at {args.rate:g}x real time, seed {args.seed}: "
                               + ", ".join(f"{k} on {v}" for k, v in host.ports.items()))
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        host.stop()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
