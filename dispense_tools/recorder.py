"""Records the cell's topics into a rosbag2-compatible bag: a node, and its CLI.

    python -m dispense_tools.recorder -o bags/run1 [--topics T ...] [--all] [--regex R] [--exclude R]

Topics are found on the graph as they appear; each is subscribed to with its own type, taken raw
(CDR bytes straight into the bag), with a QoS that matches every publisher, and recorded with the
QoS its publishers offered, so a transient-local (latched) topic replays latched. Dose records,
prescriptions, their statuses and bowl exchanges are fsynced to disk the moment they arrive
(BagWriter sync topics); the rest
reaches the file within --flush-period. SIGINT or SIGTERM closes the bag and exits 0.
"""
from __future__ import annotations

import argparse
import re
import signal
import sys
import time
from collections.abc import Iterable
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from dispense_tools.bag import CHUNK_SIZE, BagWriter, DefinitionNotFound, Qos, message_class, subscription_qos

DEFAULT_TOPICS = (
    "/prescriptions",
    "/prescription_status",
    "/dose_records",
    "/bowl_exchanges",
    "/**/lift/bowl",
    "/**/claw_cell/packets",
    "/**/_action/feedback",
    "/**/_action/status",
    "/**/weight",
    "/**/axis",
    "/diagnostics",
    "/sim/ground_truth",
)
# The audit trail: each of these is on disk before the recorder takes the next message.
DEFAULT_SYNC_TOPICS = ("/dose_records", "/prescription_status", "/prescriptions", "/bowl_exchanges")
DEFAULT_EXCLUDE = r"^/clock$"
# assumption: 1000 queued messages per topic ride out a ~50 ms stall (a chunk compressed and
# fsynced) at 20 000 msgs/s; rosbag2's C++ recorder asks for 10.
QUEUE_DEPTH = 1000
# assumption: at most 100 further messages (~2 ms) per callback, so a dose record is never kept
# waiting behind whole queues of telemetry on other topics.
DRAIN_LIMIT = 100
DISCOVERY_PERIOD_S = 0.1  # rosbag2 record --polling-interval default, 100 ms
# assumption: a crash loses at most about one second of telemetry (sync topics lose nothing).
FLUSH_PERIOD_S = 1.0
DRAIN_S = 0.5  # wall seconds of receiving after a stop


def glob_to_regex(pattern: str) -> re.Pattern:
    """Topic glob: `*` matches within one name token, `/**/` any number of tokens (also none)."""
    out, i = "", 0
    while i < len(pattern):
        if pattern.startswith("/**/", i):
            out, i = out + "/(?:.*/)?", i + 4
        elif pattern.startswith("**", i):
            out, i = out + ".*", i + 2
        elif pattern[i] == "*":
            out, i = out + "[^/]*", i + 1
        else:
            out, i = out + re.escape(pattern[i]), i + 1
    return re.compile(out)


class TopicSelector:
    """Which topics to record: names or globs, `all_topics`, an include regex, an exclude regex.

    A topic named literally is always recorded; everything else must not match `exclude`.
    """

    def __init__(self, topics: Iterable[str] = (), *, all_topics: bool = False, regex: str = "",
                 exclude: str = DEFAULT_EXCLUDE):
        topics = list(topics)
        self._literal = {t for t in topics if "*" not in t}
        self._globs = [glob_to_regex(t) for t in topics if "*" in t]
        self._all = all_topics
        self._regex = re.compile(regex) if regex else None
        self._exclude = re.compile(exclude) if exclude else None

    def __call__(self, topic: str) -> bool:
        if topic in self._literal:
            return True
        if self._exclude and self._exclude.search(topic):
            return False
        return (self._all or any(g.fullmatch(topic) for g in self._globs)
                or bool(self._regex and self._regex.search(topic)))


def qos_from_rclpy(profile: QoSProfile) -> Qos:
    return Qos(
        history=profile.history.name.lower(),
        depth=profile.depth,
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        deadline_ns=profile.deadline.nanoseconds,
        lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def qos_to_rclpy(qos: Qos) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy[qos.history.upper()],
        depth=qos.depth,
        reliability=ReliabilityPolicy[qos.reliability.upper()],
        durability=DurabilityPolicy[qos.durability.upper()],
        deadline=Duration(nanoseconds=qos.deadline_ns),
        lifespan=Duration(nanoseconds=qos.lifespan_ns),
        liveliness=LivelinessPolicy[qos.liveliness.upper()],
        liveliness_lease_duration=Duration(nanoseconds=qos.liveliness_lease_duration_ns),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions,
    )


class Recorder(Node):
    """Subscribes to every selected topic on the graph and writes what arrives to `writer`."""

    def __init__(self, writer: BagWriter, selector: TopicSelector, *, queue_depth: int = QUEUE_DEPTH,
                 discovery_period_s: float = DISCOVERY_PERIOD_S, flush_period_s: float = FLUSH_PERIOD_S):
        super().__init__("dispense_recorder")
        self._writer = writer
        self._selector = selector
        self._depth = queue_depth
        self._recorded: dict[str, object] = {}
        self._ignored: set[str] = set()
        self.create_timer(discovery_period_s, self.discover)
        self.create_timer(flush_period_s, lambda: writer.flush(sync=False))
        self.discover()

    def discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or topic in self._ignored or not self._selector(topic):
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # only subscribers so far: no data, and no offered QoS to record
            if len(types) != 1:
                self.get_logger().warning(f"not recording {topic}: it carries several types {types}")
                self._ignored.add(topic)
                continue
            try:
                msg_type = message_class(types[0])
            except (ImportError, AttributeError, DefinitionNotFound) as exc:
                self.get_logger().warning(f"not recording {topic}: type {types[0]} not importable ({exc})")
                self._ignored.add(topic)
                continue
            offers = [qos_from_rclpy(p.qos_profile) for p in publishers]
            graph_hash = str(publishers[0].topic_type_hash)
            self._writer.add_topic(topic, types[0], offers,
                                   type_hash=graph_hash if graph_hash.startswith("RIHS01_") else None)
            self._subscribe(topic, msg_type, subscription_qos(offers, self._depth))
            self.get_logger().info(f"recording {topic} [{types[0]}]")

    def _subscribe(self, topic: str, msg_type, qos: Qos) -> None:
        write = self._writer.write
        now = self.get_clock().now

        def record(data: bytes, info: dict) -> None:
            write(topic, data, now().nanoseconds, info["source_timestamp"],
                  info["publication_sequence_number"] or 0)

        def on_message(data: bytes, info: dict) -> None:
            record(data, info)
            # The executor hands over one message per wake-up; taking more of the queue here
            # saves a wait-set rebuild per message (measured ~9 000 -> over 25 000 msgs/s).
            handle = subscription.handle
            with handle:
                for _ in range(DRAIN_LIMIT):
                    if (taken := handle.take_message(msg_type, True)) is None:
                        break
                    record(*taken)

        subscription = self.create_subscription(msg_type, topic, on_message, qos_to_rclpy(qos), raw=True)
        self._recorded[topic] = subscription


def _arguments(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m dispense_tools.recorder", description=__doc__.split("\n")[0])
    parser.add_argument("-o", "--output", default=time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S"),
                        help="bag directory to create (must not exist)")
    parser.add_argument("--topics", nargs="*", default=[],
                        help="topic names or globs ('/**/weight'); default: the cell's topic set")
    parser.add_argument("-a", "--all", action="store_true", help="record every topic")
    parser.add_argument("-e", "--regex", default="", help="also record topics this regex finds")
    parser.add_argument("-x", "--exclude", default=DEFAULT_EXCLUDE,
                        help=f"never record topics this regex finds, unless named (default {DEFAULT_EXCLUDE!r})")
    parser.add_argument("--sync-topics", nargs="*", default=list(DEFAULT_SYNC_TOPICS),
                        help="topics fsynced to disk on every message")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    parser.add_argument("--chunk-size", type=int, default=CHUNK_SIZE, help="bytes per chunk")
    parser.add_argument("--flush-period", type=float, default=FLUSH_PERIOD_S,
                        help="seconds between writes of the open chunk")
    parser.add_argument("--queue-depth", type=int, default=QUEUE_DEPTH)
    return parser.parse_args(argv)


def topic_selector(args: argparse.Namespace) -> TopicSelector:
    """The cell's topic set unless --topics or --all choose others; --regex adds to either."""
    return TopicSelector(args.topics or (() if args.all else DEFAULT_TOPICS), all_topics=args.all,
                         regex=args.regex, exclude=args.exclude)


def spin_until_stopped(executor, stop: list, drain_s: float = DRAIN_S) -> None:
    """Spin until `stop` holds something, then drain_s more: what was published just before the
    stop (a stopping cell's last dose records) is still on its way, and belongs in the bag."""
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    end = time.monotonic() + drain_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    args = _arguments(remove_ros_args(argv)[1:])
    if Path(args.output).exists():
        print(f"recorder: {args.output} already exists; a bag is never written into an existing folder",
              file=sys.stderr)
        return 1
    try:
        selector = topic_selector(args)
    except re.error as exc:
        print(f"recorder: {exc.pattern!r} is not a regular expression ({exc})", file=sys.stderr)
        return 2
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    writer = BagWriter(args.output, compression="" if args.compression == "none" else args.compression,
                       chunk_size=args.chunk_size, sync_topics=args.sync_topics)
    node = Recorder(writer, selector, queue_depth=args.queue_depth, flush_period_s=args.flush_period)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        spin_until_stopped(executor, stop)
    finally:
        executor.shutdown()
        node.destroy_node()
        writer.close()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
