"""The physical floor of one ROS 2 hop on this machine: a bare rclpy ping-pong between two
processes, with the QoS the cell's intake uses (reliable, volatile, depth 50: /prescriptions in
master_node.node), so the cell's latencies can be put beside it.

    python -m bench.perf_ping pong [--executor single|multi]
    python -m bench.perf_ping ping --count 1000 [--gap-ms 2]

ping sends one ping at a time carrying its CLOCK_MONOTONIC send time; pong answers it with its
own receive time added. ping prints one JSON object: one-way times (ping publish to pong
callback) and round trips, in ns, how many pings it sent and how many went unanswered within
1 s. The first `--warmup` exchanges are not counted in any of them. A ping waits up to 1 s for its answer, so
a slow pong would stretch the run to a second a ping: after `--budget-s` it stops sending, and
`sent` says how many of `--count` it measured.
`pong --executor multi` receives on a MultiThreadedExecutor, as the cell's device nodes and the
master do; ping always spins a SingleThreadedExecutor.
"""
import argparse
import json
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64MultiArray

QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
PING, PONG = "/perf/ping", "/perf/pong"


def make_executor(kind: str):
    # 8 threads: what shelf_weigher_node, lift_node and master_node give theirs.
    return MultiThreadedExecutor(num_threads=8) if kind == "multi" else SingleThreadedExecutor()


def pong(executor_kind: str) -> int:
    node = Node("perf_pong")
    pub = node.create_publisher(Int64MultiArray, PONG, QOS)

    def on_ping(msg):
        pub.publish(Int64MultiArray(data=[msg.data[0], msg.data[1], time.monotonic_ns()]))

    node.create_subscription(Int64MultiArray, PING, on_ping, QOS)
    executor = make_executor(executor_kind)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


def ping(count: int, gap_s: float, warmup: int, timeout_s: float, budget_s: float) -> int:
    node = Node("perf_ping")
    pub = node.create_publisher(Int64MultiArray, PING, QOS)
    answers: dict[int, tuple[int, int]] = {}  # seq -> (pong receive ns, ping receive ns)
    node.create_subscription(Int64MultiArray, PONG,
                             lambda m: answers.setdefault(m.data[0], (m.data[2], time.monotonic_ns())), QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + timeout_s
    while (pub.get_subscription_count() < 1 or node.count_publishers(PONG) < 1) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    one_way, rtt, lost, pinged = [], [], 0, 0
    stop_at = time.monotonic() + budget_s
    for seq in range(warmup + count):
        if time.monotonic() > stop_at:
            break
        pinged += seq >= warmup
        sent = time.monotonic_ns()
        pub.publish(Int64MultiArray(data=[seq, sent]))
        wait_until = time.monotonic() + 1.0
        while seq not in answers and time.monotonic() < wait_until:
            executor.spin_once(timeout_sec=0.01)
        if seq >= warmup and seq in answers:
            received_pong, received_ping = answers[seq]
            one_way.append(received_pong - sent)
            rtt.append(received_ping - sent)
        elif seq >= warmup:
            lost += 1
        time.sleep(gap_s)
    print(json.dumps({"one_way_ns": one_way, "rtt_ns": rtt, "lost": lost, "sent": pinged}), flush=True)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("role", choices=["ping", "pong"])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--gap-ms", type=float, default=2.0)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--executor", choices=["single", "multi"], default="single", help="pong's executor")
    parser.add_argument("--timeout", type=float, default=20.0, help="wall s to wait for the pong process")
    parser.add_argument("--budget-s", type=float, default=80.0, help="wall s of pinging, then stop sending")
    args = parser.parse_args(argv)
    rclpy.init()
    try:
        if args.role == "pong":
            return pong(args.executor)
        return ping(args.count, args.gap_ms / 1000.0, args.warmup, args.timeout, args.budget_s)
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
