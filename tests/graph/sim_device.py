"""A device node in the test's process over its simulated controller in process (driver sim,
config/sim_cell.yaml), on a context and domain of its own, spun by a multi-threaded executor as
its main() spins it, configured and active."""
import contextlib
import threading

import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from tests.ros_graph import fresh_domain_id


@contextlib.contextmanager
def active_device(node_class, namespace: str, sim_device: str, state_dir, **parameters):
    """Yields the active node; parameters override its own."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = node_class(context=context, namespace=namespace, parameter_overrides=[
        Parameter("driver", value="sim"), Parameter("sim_config", value="config/sim_cell.yaml"),
        Parameter("sim_device", value=sim_device), Parameter("autostart", value=False),
        Parameter("state_dir", value=str(state_dir))]
        + [Parameter(name, value=value) for name, value in parameters.items()])
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        yield node
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        spinner.join(timeout=5)
