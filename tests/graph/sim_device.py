"""A device node in the test's process over its simulated controller in process (driver sim,
config/sim_cell.yaml), on a context and domain of its own, spun by a multi-threaded executor as
its main() spins it, configured and active."""
import contextlib
import threading
import types

import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from dispense_msgs.action import DispenseFromGallipot, FillPacketWithHerb
from dispense_tools.spin import stop_executor
from tests.ros_graph import fresh_domain_id

SIM_CELL = {"scale_check_interval_h": 0.0}  # as config/params/shelf_1.yaml and claw_cell.yaml


@contextlib.contextmanager
def active_device(node_class, namespace: str, sim_device: str, state_dir, **parameters):
    """Yields the active node; parameters override its own and those of the simulated example
    cell (no schedule of scale checks)."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = node_class(context=context, namespace=namespace, parameter_overrides=[
        Parameter("driver", value="sim"), Parameter("sim_config", value="config/sim_cell.yaml"),
        Parameter("sim_device", value=sim_device), Parameter("autostart", value=False),
        Parameter("state_dir", value=str(state_dir))]
        + [Parameter(name, value=value) for name, value in {**SIM_CELL, **parameters}.items()])
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        yield node
    finally:
        stop_executor(executor, spinner)
        node.destroy_node()
        rclpy.shutdown(context=context)


def dose(shelf, dose_id: str):
    """A 2 g dose from slot 1, run as the shelf's action runs it, in this thread; its result."""
    goal = DispenseFromGallipot.Goal(dose_id=dose_id, prescription_id=dose_id.split("/")[0], medicine="Chinese Angelica",
                                     medicine_code="DANGGUI", slot=1, target_g=2.0, tolerance_g=0.2)
    handle = types.SimpleNamespace(request=goal, publish_feedback=lambda feedback: None, is_cancel_requested=False,
                                   abort=lambda: None, succeed=lambda: None, canceled=lambda: None)
    return shelf._dispense(handle, threading.Event())


def fill(node, dose_id: str, target_g: float, packet_index: int = 0, first_packet=True, last_packet=True):
    """A packet of Chinese Angelica from drawer_4, filled as the claw cell's action fills it, in
    this thread; its result."""
    goal = FillPacketWithHerb.Goal(
        dose_id=dose_id, prescription_id=dose_id.split("/")[0], herb="Chinese Angelica", herb_code="DANGGUI",
        drawer="drawer_4", expected_tag="DR-4", packet_index=packet_index, first_packet=first_packet,
        last_packet=last_packet, target_g=target_g, threshold_g=2.0)
    handle = types.SimpleNamespace(request=goal, publish_feedback=lambda feedback: None)
    with node._busy:  # as the action's execute holds it: the node's timer works between goals only
        return node._fill(goal, handle, threading.Event())
