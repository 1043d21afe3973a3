"""/diagnostics as every node of the cell publishes it, for rqt_robot_monitor.

Each node publishes one status of its own, once a wall second by default, named after the node:
its full name without the leading slash, "/" written as ": " ("/shelf_1/shelf_weigher" reports
as "shelf_1: shelf_weigher", "/claw_cell/vision" as "claw_cell: vision", "/master" as "master"),
which is what config/diagnostic_analyzers.yaml groups by. Its hardware_id is the full node name
unless the node is told another.

The period is wall time (a steady clock): diagnostics are for a person watching, and a cell
simulated at 60 x would otherwise publish them 60 times a second.

What a node says of itself is a Status, with the levels as plain ints, so that it can be worked
out by a ROS-free function and tested as one; publish_periodically turns it into the message.
"""
import dataclasses
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType

# diagnostic_msgs/DiagnosticStatus levels.
OK, WARN, ERROR = 0, 1, 2
PERIOD_S = 1.0  # the device nodes' diagnostics_period_s default
TOPIC = "/diagnostics"


@dataclasses.dataclass
class Status:
    level: int
    message: str
    values: dict[str, str] = dataclasses.field(default_factory=dict)
    hardware_id: str = ""  # empty: the node's full name


def status_name(node_name: str) -> str:
    """The status name of the node with this full name: "/claw_cell/vision" -> "claw_cell: vision"."""
    return node_name.lstrip("/").replace("/", ": ")


def publish_periodically(node, status: Callable[[], Status], period_s: float = PERIOD_S):
    """Publish status() of `node` on /diagnostics every period_s wall seconds; the timer."""
    publisher = node.create_publisher(DiagnosticArray, TOPIC, 10)
    name = node.get_fully_qualified_name()

    def publish():
        s = status()
        array = DiagnosticArray(status=[DiagnosticStatus(
            level=bytes([s.level]), name=status_name(name), message=s.message,
            hardware_id=s.hardware_id or name,
            values=[KeyValue(key=k, value=v) for k, v in s.values.items()])])
        array.header.stamp = node.get_clock().now().to_msg()
        publisher.publish(array)
    # A group of its own: a lifecycle transition that waits (the lift, for the shelves' platforms)
    # must not silence the status that says why.
    return node.create_timer(period_s, publish, clock=Clock(clock_type=ClockType.STEADY_TIME),
                             callback_group=MutuallyExclusiveCallbackGroup())
