"""A test's view of a running cell: start it, submit prescriptions, collect what comes back."""
import contextlib
import functools
import pathlib
import threading
import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from dispense_msgs.msg import BowlContents, DoseRecord, Packets, PrescriptionStatus, SimTruth
from dispense_tools.bowl_operator import BowlOperator
from dispense_tools.demo import to_message
from dispense_tools.launcher import ROOT, Launcher, cell_with_client, load_cell
from dispense_tools.progress import has_ended
from dispense_msgs.msg import Prescription
from tests.ros_graph import fresh_domain_id

LATCHED = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class CellClient(Node):
    def __init__(self, context, bowl_operator: bool = True, operator_key=None, operator_id: str = "sim-operator"):
        super().__init__("test_cell_client", context=context)
        self.bowl_operator = BowlOperator(self, operator_id, operator_key) if bowl_operator else None
        self.lock = threading.Lock()
        self.statuses: dict[str, list] = {}
        self.records: dict[str, DoseRecord] = {}
        self.truth: dict[str, float] = {}
        self.bowl: BowlContents | None = None  # the latest of self.bowls
        self.bowls: list[BowlContents] = []
        self.turntables: list[Packets] = []  # /claw_cell/packets as it came
        self.create_subscription(PrescriptionStatus, "/prescription_status", self._status, LATCHED)
        self.create_subscription(DoseRecord, "/dose_records", self._record, LATCHED)
        self.create_subscription(SimTruth, "/sim/ground_truth", self._truth,
                                 QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))
        latest = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(BowlContents, "/lift/bowl", self._bowl, latest)
        self.create_subscription(Packets, "/claw_cell/packets", self._packets, latest)
        self.pub = self.create_publisher(Prescription, "/prescriptions",
                                         QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))

    def _status(self, msg):
        with self.lock:
            self.statuses.setdefault(msg.prescription_id, []).append(msg)
        if self.bowl_operator is not None:
            self.bowl_operator.on_status(msg)

    def _record(self, msg):
        with self.lock:
            self.records[msg.dose_id] = msg

    def _truth(self, msg):
        with self.lock:
            key = (msg.dose_id, msg.destination)
            self.truth[key] = self.truth.get(key, 0.0) + msg.true_g

    def _bowl(self, msg):
        with self.lock:
            self.bowls.append(msg)
            self.bowl = msg

    def _packets(self, msg):
        with self.lock:
            self.turntables.append(msg)

    def submit(self, order: dict) -> None:
        self.pub.publish(to_message(order))

    def final(self, pid: str, timeout_s: float) -> PrescriptionStatus | None:
        """The prescription's final status, once the dose records it counts have arrived too
        (they come on another topic, which DDS does not order against this one)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            seen = len(self.records_of(pid))
            with self.lock:
                final = next((s for s in self.statuses.get(pid, []) if has_ended(s, seen)), None)
            if final is not None:
                return final
            time.sleep(0.05)
        return None

    def bowl_of(self, pid: str) -> BowlContents | None:
        """What the lift last said the bowl of `pid` held: once that bowl is taken away, /lift/bowl
        shows a clean one."""
        with self.lock:
            return next((b for b in reversed(self.bowls) if b.prescription_id == pid), None)

    def packets_of(self, pid: str) -> Packets | None:
        """What the claw cell last said the packets of `pid` held, as bowl_of for a bowl."""
        with self.lock:
            return next((t for t in reversed(self.turntables) if t.prescription_id == pid), None)

    def records_of(self, pid: str) -> list[DoseRecord]:
        with self.lock:
            return sorted((r for r in self.records.values() if r.prescription_id == pid),
                          key=lambda r: r.dose_id)


@contextlib.contextmanager
def running_cell(tmp_path: pathlib.Path, cell_file: str = "config/powder_only_cell.yaml", rate: float = 60.0,
                 seed: int = 7, master: dict | None = None, nodes: dict | None = None, bowl_operator: bool = True):
    """Start the cell on its own ROS domain; yield (launcher, client); stop everything.
    `master` and `nodes` ({node name: params}) add to the nodes' parameters. The client takes
    every finished bowl away (BowlOperator) unless `bowl_operator` is False."""
    params = {"require_signatures": False}
    params.update(master or {})
    launcher = Launcher(load_cell(ROOT / cell_file), tmp_path / "logs", rate=rate, seed=seed,
                        state_dir=tmp_path / "state", extra_params={**(nodes or {}), "master": params})
    try:
        make_client = functools.partial(CellClient, bowl_operator=bowl_operator)
        with cell_with_client(launcher, make_client, domain_id=fresh_domain_id()) as client:
            yield launcher, client
    except BaseException:
        print_log_tails(tmp_path / "logs")  # pytest shows them with the failure
        raise


def print_log_tails(log_dir: pathlib.Path, lines: int = 30) -> None:
    for path in sorted(log_dir.glob("*.log")):
        tail = path.read_text(errors="replace").splitlines()[-lines:]
        print(f"--- last {len(tail)} lines of {path.name}", *tail, sep="\n")
