"""A lift node in the test's process, on its own context and domain, over the simulated lift
controller in process, not started (autostart off): the test walks its lifecycle, or has it
spun and active beside a node of its own. There are no shelves, so the lift does not look for
their platforms unless the test asks (check_platforms) and plays the shelves itself."""
import contextlib
import tempfile
import threading

import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter

from dispense_tools.spin import stop_executor
from lift_node.node import LiftNode
from tests.ros_graph import fresh_domain_id


@contextlib.contextmanager
def sim_lift(**parameters):
    """Yields (lift node, its context); parameters override the lift's own. Its state (the bowl)
    is kept in a directory of this lift's own unless a test gives it one (state_dir)."""
    parameters.setdefault("check_platforms", False)
    with tempfile.TemporaryDirectory() as own_dir:
        parameters.setdefault("state_dir", own_dir)
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=fresh_domain_id())
        node = LiftNode(context=context, namespace="/lift", parameter_overrides=[
            Parameter("driver", value="sim"), Parameter("sim_config", value="config/sim_cell.yaml"),
            Parameter("sim_device", value="lift"), Parameter("autostart", value=False)]
            + [Parameter(name, value=value) for name, value in parameters.items()])
        try:
            yield node, context
        finally:
            node.destroy_node()
            rclpy.shutdown(context=context)


@contextlib.contextmanager
def spun_lift(**parameters):
    """Yields (lift node, a node for the test's own endpoints), both spun, the lift unconfigured."""
    with sim_lift(**parameters) as (lift, context):
        peer = Node("lift_test_peer", context=context)
        executor = MultiThreadedExecutor(num_threads=8, context=context)
        executor.add_node(lift)
        executor.add_node(peer)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        try:
            yield lift, peer
        finally:
            stop_executor(executor, spinner)
            peer.destroy_node()


@contextlib.contextmanager
def active_lift(before_activate=lambda peer: None, **parameters):
    """As spun_lift, the lift configured and active; before_activate(peer) runs first."""
    with spun_lift(**parameters) as (lift, peer):
        before_activate(peer)
        assert lift.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert lift.trigger_activate() == TransitionCallbackReturn.SUCCESS
        yield lift, peer
