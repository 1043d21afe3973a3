"""A node whose /clock is followed on a thread of its own (dispense_tools.clock_thread) keeps
simulated time and its sim-time timers, while its own executor never takes a /clock message."""
import threading

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from dispense_tools.clock_thread import CLOCK_QOS, CLOCK_TOPIC, ClockThread
from dispense_tools.spin import stop_executor
from tests.ros_graph import fresh_domain_id, spinning_node, wait_until


def clock_subscriptions(node: Node) -> int:
    return sum(1 for sub in node.subscriptions if sub.topic_name == CLOCK_TOPIC)


def test_sim_time_is_followed_off_the_nodes_executor():
    domain = fresh_domain_id()
    with spinning_node("clock_source", domain) as source:
        clock_pub = source.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain)
        node = Node("device", context=context, parameter_overrides=[Parameter("use_sim_time", value=True)])
        assert clock_subscriptions(node) == 1  # rclpy's own, on the node
        follower = ClockThread(node)
        executor = MultiThreadedExecutor(context=context)
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        try:
            assert clock_subscriptions(node) == 0
            spinner.start()

            def publish(sec):
                clock_pub.publish(Clock(clock=TimeMsg(sec=sec)))

            assert wait_until(lambda: publish(100) or node.get_clock().now().nanoseconds == 100 * 10**9, 20), \
                "the node's clock never took the simulated time"
            fired = []
            node.create_timer(5.0, lambda: fired.append(node.get_clock().now().nanoseconds))  # sim seconds
            for sec in range(101, 112):
                # /clock is best effort: a sample lost is sent again, as a simulator's next tick would be
                assert wait_until(lambda: publish(sec) or node.get_clock().now().nanoseconds == sec * 10**9, 5)
            # Due at 105 and 110 simulated seconds, however little wall time has passed.
            assert wait_until(lambda: len(fired) >= 2, 5), f"sim-time timer fired at {fired}"
            assert fired[0] >= 105 * 10**9
        finally:
            follower.close()
            stop_executor(executor, spinner)
            node.destroy_node()
            rclpy.shutdown(context=context)


def test_a_node_on_wall_time_gets_no_companion():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = Node("device", context=context)
    try:
        follower = ClockThread(node)
        assert not any(t.name == "device /clock" for t in threading.enumerate())
        assert not node.get_clock().ros_time_is_active
        follower.close()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
