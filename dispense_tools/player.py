"""Replays a bag's topics with their recorded timing and QoS (node + CLI), and pulls the
prescriptions out of a bag for the re-dispense mode.

    python -m dispense_tools.player bags/run1 [--rate R] [--start-offset S] [--topics T ...] [--clock [HZ]]

Messages go out in file order, each when its log time comes (scaled by --rate), on a publisher
with the QoS the topic was recorded with, so latched topics are latched again. With --clock the
player publishes /clock from bag time, for nodes running with use_sim_time.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable, Iterable, Iterator

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from dispense_tools.bag import BagMessage, BagReader, DefinitionNotFound, message_class, readable_bag, replay_qos
from dispense_tools.recorder import qos_to_rclpy

PRESCRIPTIONS_TOPIC = "/prescriptions"
DEFAULT_CLOCK_HZ = 40.0  # rosbag2 `ros2 bag play --clock` default frequency
# assumption: one second lets subscribers discover the new publishers before the first message.
DISCOVERY_DELAY_S = 1.0
# assumption: reliable writers get half a second to deliver their last samples before exit.
LINGER_S = 0.5
# rclcpp ClockQoS: keep last 1, best effort (what /clock publishers use).
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


def extract_prescriptions(bag_path, topic: str = PRESCRIPTIONS_TOPIC) -> list:
    """The prescription messages recorded in a bag, in recorded order, ready to dispense again."""
    prescriptions = []
    for m in BagReader(bag_path).messages([topic], deserialize=True):
        if m.message is None:
            raise ImportError(f"cannot decode {topic}: type {m.type} is not importable (workspace not sourced?)")
        prescriptions.append(m.message)
    return prescriptions


def replay_schedule(messages: Iterable[BagMessage], first_ns: int, rate: float,
                    start_offset_s: float) -> Iterator[tuple[float, BagMessage]]:
    """(seconds after playback starts, message) for each message at or after the start offset."""
    start_ns = first_ns + int(start_offset_s * 1e9)
    for message in messages:
        if message.log_time_ns >= start_ns:
            yield (message.log_time_ns - start_ns) / 1e9 / rate, message


class Player(Node):
    """Publishes a bag's messages; `play()` runs in the caller's thread and needs no spinning."""

    def __init__(self, bag_path, *, rate: float = 1.0, start_offset_s: float = 0.0,
                 topics: Iterable[str] | None = None, clock_hz: float = 0.0):
        super().__init__("dispense_player")
        if rate <= 0:
            raise ValueError("rate must be positive")
        self._reader = BagReader(bag_path)
        self._rate = rate
        self._start_offset_s = start_offset_s
        wanted = None if topics is None else set(topics)
        self._outputs = {}
        for info in self._reader.topics.values():
            if wanted is not None and info.name not in wanted:
                continue
            try:
                msg_type = message_class(info.type)
            except (ImportError, AttributeError, DefinitionNotFound) as exc:
                self.get_logger().warning(f"not playing {info.name}: type {info.type} not importable ({exc})")
                continue
            self._outputs[info.name] = self.create_publisher(
                msg_type, info.name, qos_to_rclpy(replay_qos(info.qos)))
        self._clock = self.create_publisher(Clock, "/clock", CLOCK_QOS) if clock_hz > 0 else None
        self._clock_period_s = 1.0 / clock_hz if clock_hz > 0 else 0.0

    def play(self, should_stop: Callable[[], bool] = lambda: False) -> int:
        """Publish the selected messages at their recorded times; returns how many went out."""
        first_ns, _ = self._reader.time_range_ns
        start_ns = first_ns + int(self._start_offset_s * 1e9)
        wall0 = time.monotonic()
        next_clock = wall0
        published = 0

        def bag_time_ns(wall: float) -> int:
            return start_ns + int((wall - wall0) * self._rate * 1e9)

        for offset_s, msg in replay_schedule(self._reader.messages(self._outputs), first_ns, self._rate,
                                             self._start_offset_s):
            due = wall0 + offset_s
            while True:
                now = time.monotonic()
                if self._clock is not None and now >= next_clock:
                    self._publish_clock(bag_time_ns(now))
                    next_clock = now + self._clock_period_s
                if now >= due or should_stop():
                    break
                wake = min(due, next_clock) if self._clock is not None else due
                time.sleep(min(wake - now, 0.05))
            if should_stop():
                break
            self._outputs[msg.topic].publish(msg.data)
            published += 1
        return published

    def _publish_clock(self, ns: int) -> None:
        message = Clock()
        message.clock.sec, message.clock.nanosec = divmod(ns, 1_000_000_000)
        self._clock.publish(message)


def _arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m dispense_tools.player", description=__doc__.split("\n")[0])
    parser.add_argument("bag", help="bag directory (or .mcap file)")
    parser.add_argument("-r", "--rate", type=float, default=1.0, help="playback speed factor")
    parser.add_argument("--start-offset", type=float, default=0.0, help="seconds into the bag to start")
    parser.add_argument("--topics", nargs="*", default=None, help="only these topics")
    parser.add_argument("--clock", type=float, nargs="?", const=DEFAULT_CLOCK_HZ, default=0.0,
                        help=f"publish /clock from bag time at HZ (default {DEFAULT_CLOCK_HZ:g})")
    parser.add_argument("-d", "--delay", type=float, default=DISCOVERY_DELAY_S,
                        help="seconds to wait after creating publishers")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    args = _arguments(remove_ros_args(argv)[1:])
    if args.rate <= 0 or args.delay < 0:
        print(f"player: {'--rate must be positive' if args.rate <= 0 else '--delay must not be negative'}",
              file=sys.stderr)
        return 2
    try:
        readable_bag(args.bag)
    except ValueError as exc:
        print(f"player: {exc}", file=sys.stderr)
        return 1
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = Player(args.bag, rate=args.rate, start_offset_s=args.start_offset, topics=args.topics,
                  clock_hz=args.clock)
    try:
        time.sleep(args.delay)
        count = node.play(lambda: bool(stop))
        node.get_logger().info(f"published {count} messages")
        time.sleep(LINGER_S)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
