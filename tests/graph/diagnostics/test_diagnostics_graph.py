"""The master and the vision node on /diagnostics, each its own process on a graph of its own:
the master WARNs that authentication is off when require_signatures is false and is OK when it
is true; its figures move with what it is sent; the vision node reports under the name the
analyzers file puts in the herb cell."""
import threading

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from dispense_common import signing
from dispense_msgs.msg import Prescription
from master_node.node import INTAKE
from tests.ros_graph import graph_env, python_cmd, running, spinning_node, wait_until

pytestmark = pytest.mark.timeout(120)
TIMEOUT_S = 30.0


class Statuses:
    """The newest status of each name on /diagnostics."""

    def __init__(self, node):
        self._lock = threading.Lock()
        self._latest = {}
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_array, 10)

    def _on_array(self, msg):
        with self._lock:
            self._latest.update({s.name: s for s in msg.status})

    def get(self, name):
        with self._lock:
            return self._latest.get(name)

    def wait(self, name, predicate=lambda s: True):
        """The newest status of `name` once one satisfies predicate (None if none did in time)."""
        wait_until(lambda: self.get(name) is not None and predicate(self.get(name)), TIMEOUT_S)
        return self.get(name)


def values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def master_args(tmp, *params):
    return python_cmd("-m", "master_node.node", "--ros-args", "-p", f"state_dir:={tmp / 'state'}",
                      *(a for p in params for a in ("-p", p)))


def test_the_master_warns_that_authentication_is_off_and_vision_reports_in_the_herb_cell(tmp_path):
    env = graph_env()
    vision = python_cmd("-m", "vision_node.node", "--ros-args", "-r", "__ns:=/claw_cell")
    log = tmp_path / "nodes.log"
    master = master_args(tmp_path, "require_signatures:=false")
    with open(log, "w") as out, running(master, env, lifetime_s=100, stdout=out, stderr=out), \
            running(vision, env, lifetime_s=100, stdout=out, stderr=out), \
            spinning_node("diagnostics_test", int(env["ROS_DOMAIN_ID"])) as node:
        statuses = Statuses(node)
        master = statuses.wait("master")
        assert master is not None, log.read_text()[-2000:]
        assert master.level == DiagnosticStatus.WARN
        assert master.message.startswith("authentication off"), master.message
        assert master.hardware_id == "/master"
        assert values(master)["require_signatures"] == "false"
        assert {"prescriptions in progress", "queue shelf_1", "queue claw_cell", "rejected since start"} <= \
            set(values(master))

        # No camera on this graph: its capture service is not up.
        seen = statuses.wait("claw_cell: vision")
        assert seen is not None, log.read_text()[-2000:]
        assert seen.hardware_id == "/claw_cell/vision"
        assert seen.level == DiagnosticStatus.WARN
        assert seen.message == "camera capture service /claw_cell/stereo/capture is not available"
        assert values(seen)["requests served"] == "0"


def test_the_master_is_ok_with_authentication_on_and_counts_what_it_rejects(tmp_path):
    signing.make_key_pair(tmp_path / "keys", "op_wu")
    env = graph_env()
    args = master_args(tmp_path, "require_signatures:=true", f"trusted_keys:={tmp_path / 'keys'}")
    log = tmp_path / "master.log"
    with open(log, "w") as out, running(args, env, lifetime_s=100, stdout=out, stderr=out), \
            spinning_node("diagnostics_test", int(env["ROS_DOMAIN_ID"])) as node:
        statuses = Statuses(node)
        master = statuses.wait("master")
        assert master is not None, log.read_text()[-2000:]
        assert master.level == DiagnosticStatus.OK, master.message
        assert master.message == "authentication on; 0 prescription(s) in progress"
        assert values(master)["require_signatures"] == "true"
        assert values(master)["rejected since start"] == "0"

        publisher = node.create_publisher(Prescription, "/prescriptions", INTAKE)
        assert wait_until(lambda: publisher.get_subscription_count() > 0, TIMEOUT_S)
        publisher.publish(Prescription(id="RX-UNSIGNED", prescriber="Dr Lin", kind="granules", doses=1))
        after = statuses.wait("master", lambda s: values(s)["rejected since start"] == "1")
        assert values(after)["rejected since start"] == "1", log.read_text()[-2000:]
        assert after.level == DiagnosticStatus.OK
