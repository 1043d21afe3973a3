"""Simulated time for a node on a MultiThreadedExecutor, taken from /clock on a thread of its own.

rclpy's time source subscribes to /clock on the node itself, so every /clock message wakes the
node's executor. On a MultiThreadedExecutor each wake costs far more than the message is worth:
a bare node that only follows /clock at 100 messages a wall second uses 45-59 % of a core on
one, 7 % on a SingleThreadedExecutor (docs/performance.md), and the cell's device nodes must
run on one (their action callbacks block for a whole dose). rclcpp spins its clock subscription
on a thread of its own (ros2/rclcpp#1556); rclpy does not yet (ros2/rclpy#792). This module
does the same for an rclpy node: the /clock subscription lives on a small companion node,
spun by a SingleThreadedExecutor on a daemon thread, and sets the node's clock from there.

The node keeps its `use_sim_time` parameter and its time source; only the time source's own
/clock subscription is removed. Timers on the node's clock still fire, since rcl wakes a timer
when a clock update makes it due, from whichever thread sets the time.
"""
import threading

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock

from dispense_tools.spin import spin, stop_executor

CLOCK_TOPIC = "/clock"
# As rclpy's own time source subscribes: only the newest time matters.
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


class ClockThread:
    """Follows /clock for `node` off its executor while the node has use_sim_time set;
    does nothing on wall time."""

    def __init__(self, node: Node):
        self._thread = None
        if not node.get_parameter("use_sim_time").value:
            return
        self._clock = node.get_clock()
        for sub in list(node.subscriptions):
            if sub.topic_name == CLOCK_TOPIC:
                node.destroy_subscription(sub)
        # Global --ros-args (use_sim_time among them) are the node's, not the companion's; the
        # companion serves no parameters and logs nothing of its own.
        self._node = Node(f"{node.get_name()}_clock", namespace=node.get_namespace(), context=node.context,
                          use_global_arguments=False, start_parameter_services=False, enable_rosout=False)
        self._node.create_subscription(Clock, CLOCK_TOPIC, self._on_clock, CLOCK_QOS)
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(self._node)
        self._thread = threading.Thread(target=self._spin, name=f"{node.get_name()} /clock", daemon=True)
        self._thread.start()

    def _on_clock(self, msg: Clock) -> None:
        self._clock.set_ros_time_override(Time.from_msg(msg.clock))

    def _spin(self) -> None:
        try:
            spin(self._executor)
        except ExternalShutdownException:
            pass  # the context was shut down (Ctrl-C, SIGTERM): nothing is left to follow

    def close(self) -> None:
        if self._thread is None:
            return
        stop_executor(self._executor, self._thread)
        self._node.destroy_node()
        self._thread = None
