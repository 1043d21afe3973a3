"""The claw cell node's lifecycle around a herb in progress: one node over the simulated claw
controller in process, on a domain of its own; the vision and the master's calibration service
are stood in for."""
import pytest
from rclpy.lifecycle import TransitionCallbackReturn

from claw_cell_node.node import ClawCellNode
from claw_cell_node.retrieval import Scan
from tests.graph.sim_device import active_device, fill

pytestmark = pytest.mark.timeout(120)


def test_deactivating_puts_the_herb_in_progress_away_and_a_late_packet_opens_its_drawer_again(tmp_path):
    with active_device(ClawCellNode, "/claw_cell", "claw_cell", tmp_path, sim_rate=60.0) as node:
        stored = []
        node.calibrations.fetch, node.calibrations.save = (lambda code, method: {}), \
            (lambda code, model: stored.append(code))
        points = iter([(35.0, 45.0), (105.0, 45.0), (35.0, 125.0), (105.0, 125.0), (70.0, 85.0)] * 4)
        node.packets.locate = lambda *args: Scan(*next(points), 1.0, 25.0)
        first = fill(node, "RX-A/0/0/0", 9.4, last_packet=False)
        assert first.error_code == 0 and node.driver.status().open == "drawer_4", first.error_msg
        old = node.driver
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        status = old.status()
        assert node.packets.herb is None and status.open == "-" and status.holding == 0
        assert stored == ["DANGGUI"]  # what its packet taught the model, kept as after a last packet
        for transition in (node.trigger_cleanup, node.trigger_configure, node.trigger_activate):
            assert transition() == TransitionCallbackReturn.SUCCESS
        late = fill(node, "RX-A/0/1/0", 9.4, packet_index=1, first_packet=False, last_packet=True)
        assert late.error_code == 0 and abs(late.measured_g - 9.4) <= 2.0, late.error_msg
        assert node.driver.status().open == "-"
        node.trigger_deactivate()
