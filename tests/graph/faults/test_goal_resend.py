"""A goal the master sent again after its server was slow to answer (master_node.sendings), with
the master in its own process and a stand-in shelf in this one: the late refusal of the first
sending must not become the dose's record while the second sending dispenses it."""
import time

import pytest
from rclpy.action import ActionServer, GoalResponse
from rclpy.node import Node

from dispense_common import errors
from dispense_msgs.action import DispenseFromGallipot
from master_node.node import GOAL_RESPONSE_TIMEOUT_S
from tests.graph.cell_client import CellClient
from tests.ros_graph import graph_env, python_cmd, running, spinning

pytestmark = pytest.mark.timeout(120)


class SlowThenServingShelf(Node):
    """Shelf 1's action server: it refuses the first goal after more than the master's answer
    timeout (a server not serving yet, on a slow graph), then dispenses every goal it gets."""

    def __init__(self, context):
        super().__init__("slow_shelf", namespace="/shelf_1", context=context)
        self.goals: list[str] = []
        self._server = ActionServer(self, DispenseFromGallipot, "dispense_from_gallipot",
                                    execute_callback=self._execute, goal_callback=self._on_goal)

    def _on_goal(self, goal):
        self.goals.append(goal.dose_id)
        if len(self.goals) == 1:
            time.sleep(GOAL_RESPONSE_TIMEOUT_S + 1.5)  # the executor is single-threaded: all waits
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _execute(self, goal_handle):
        goal_handle.succeed()
        return DispenseFromGallipot.Result(error_code=errors.OK, measured_g=goal_handle.request.target_g,
                                           container_tag=goal_handle.request.expected_tag)


def test_a_late_refusal_of_a_goal_sent_again_is_not_its_record(tmp_path):
    env = graph_env()
    args = python_cmd("-m", "master_node.node", "--ros-args", "-p", f"state_dir:={tmp_path / 'state'}",
                      "-p", "require_signatures:=false")
    log = tmp_path / "master.log"
    with open(log, "w") as out, running(args, env, lifetime_s=100, stdout=out, stderr=out), \
            spinning(int(env["ROS_DOMAIN_ID"]), SlowThenServingShelf, CellClient) as (shelf, client):
        order = {"id": "RX-RESEND", "prescriber": "Dr Lin", "kind": "granules", "doses": 1,
                 "items": [{"medicine": "Liquorice Root", "amount": 0.6, "unit": "g"}]}
        deadline = time.monotonic() + 60.0
        while not client.records_of("RX-RESEND") and time.monotonic() < deadline:
            if not client.statuses.get("RX-RESEND"):
                client.submit(order)  # until the master's subscription has matched
            time.sleep(0.5)
        records = client.records_of("RX-RESEND")
        assert records, log.read_text()[-3000:]
        assert len(shelf.goals) == 2 and len(set(shelf.goals)) == 1, shelf.goals
        assert records[0].error_code == errors.OK, records[0].error_text
        assert records[0].measured_g == pytest.approx(0.6)
        assert "sending it again" in log.read_text()
