"""A lift node in the test's process, on its own context and domain, over the simulated lift
controller in process, not started (autostart off): the test walks its lifecycle."""
import contextlib

import rclpy
from rclpy.parameter import Parameter

from lift_node.node import LiftNode
from tests.ros_graph import fresh_domain_id


@contextlib.contextmanager
def sim_lift(**parameters):
    """Yields (lift node, its context); parameters override the lift's own."""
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
