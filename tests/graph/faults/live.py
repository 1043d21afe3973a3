"""Tools for fault tests on a live cell (tests/graph/cell_client.running_cell): inject faults
through /sim/inject_fault, read the master's inventory, act when a shelf's spoon fills, kill a
node by its PID and start it again, and the malformed prescriptions of the flood."""
import json
import os
import signal
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy

from dispense_msgs.msg import (DeviceStatus, DoseRecord, Prescription, PrescriptionItem, SimTruth,
                               WeightReading)
from dispense_msgs.srv import GetInventory, InjectFault
from tests.graph.cell_client import LATCHED
from tests.ros_graph import wait_until

SERVICE_TIMEOUT_S = 20.0
DEVICES = ("/shelf_1", "/shelf_2", "/lift")


class LiveTools:
    """Extra eyes and hands on the test's node of a running cell (a CellClient)."""

    def __init__(self, client):
        self.client = client
        self._inject = client.create_client(InjectFault, "/sim/inject_fault")
        self._inventory = client.create_client(GetInventory, "/master/get_inventory")
        self.lock = threading.Lock()
        self.pours: list[tuple[str, float]] = []  # (dose_id, true grams) of each pour into the bowl
        self.record_count: dict[str, int] = {}  # dose_id -> records published for it
        self._on_weight: list = []
        self.device_status: dict[str, DeviceStatus] = {}
        self.master_queues: dict[str, str] = {}  # "queue shelf_1" -> the master's word on it
        client.create_subscription(DiagnosticArray, "/diagnostics", self._diagnostics, 50)
        for ns in DEVICES:
            client.create_subscription(DeviceStatus, f"{ns}/status",
                                       lambda msg, ns=ns: self.device_status.__setitem__(ns, msg), LATCHED)
        client.create_subscription(SimTruth, "/sim/ground_truth", self._truth,
                                   QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))
        client.create_subscription(DoseRecord, "/dose_records", self._record, LATCHED)
        for shelf in (1, 2):
            client.create_subscription(WeightReading, f"/shelf_{shelf}/weight",
                                       lambda msg, shelf=shelf: self._weight(shelf, msg),
                                       QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE))

    def _diagnostics(self, msg):
        for status in msg.status:
            if status.name == "master":
                with self.lock:
                    self.master_queues = {v.key: v.value for v in status.values if v.key.startswith("queue ")}

    def in_service(self, queue: str) -> bool:
        """The master counts the queue's device in service again (it heard its status)."""
        with self.lock:
            word = self.master_queues.get(f"queue {queue}")
        return word is not None and "out of service" not in word

    def out_of_service(self, queue: str) -> bool:
        """The master has heard that the queue's device is out of service."""
        with self.lock:
            return "out of service" in self.master_queues.get(f"queue {queue}", "")

    def _truth(self, msg):
        if msg.destination == "bowl":
            with self.lock:
                self.pours.append((msg.dose_id, msg.true_g))

    def _record(self, msg):
        with self.lock:
            self.record_count[msg.dose_id] = self.record_count.get(msg.dose_id, 0) + 1

    def _weight(self, shelf: int, msg):
        with self.lock:
            due = [w for w in self._on_weight if w[0] == shelf and msg.grams >= w[1]]
            for w in due:
                self._on_weight.remove(w)
        for _, _, action in due:
            action()

    def wait_active(self, timeout_s: float = 60.0) -> None:
        """Until every device node has homed its mechanism (faults injected earlier would
        strike the homing of its start-up instead of the dose they are meant for)."""
        def active():
            return all(ns in self.device_status and self.device_status[ns].homed for ns in DEVICES)
        assert wait_until(active, timeout_s), f"devices not active: {self.device_status}"

    def when_spoon_holds(self, shelf: int, grams: float, action) -> None:
        """Run action() once (in the executor's thread: it must not block) as soon as the
        shelf's load cell reads `grams`: the shelf is discharging."""
        with self.lock:
            self._on_weight.append((shelf, grams, action))

    def _call(self, client, request):
        assert client.wait_for_service(timeout_sec=SERVICE_TIMEOUT_S), f"{client.srv_name} not available"
        future = client.call_async(request)
        assert wait_until(future.done, SERVICE_TIMEOUT_S), f"{client.srv_name} did not answer"
        return future.result()

    def inject(self, device: str, kind: str, **params) -> None:
        reply = self._call(self._inject, InjectFault.Request(device=device, kind=kind,
                                                             params_json=json.dumps(params)))
        assert reply.success, reply.message

    def inject_async(self, device: str, kind: str, **params) -> None:
        """For an action run from a callback: send, do not wait."""
        self._inject.call_async(InjectFault.Request(device=device, kind=kind, params_json=json.dumps(params)))

    def stock(self, medicine: str) -> list:
        return list(self._call(self._inventory, GetInventory.Request(medicine=medicine)).items)


def kill(launcher, label: str) -> None:
    """SIGKILL one of the cell's processes (its whole process group), by its PID."""
    proc = next(p for name, p in launcher.procs if name == label and p.poll() is None)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)


def restart(launcher, label: str) -> None:
    """Start a node of the cell file again, with the parameters the launcher gave it."""
    for node in launcher.cell["nodes"]:
        if (node.get("namespace", "").strip("/") + "/" + node["name"]).strip("/") == label:
            launcher._start_node(node)
            return
    raise KeyError(label)


def alive(launcher) -> list[str]:
    """Labels of the cell's processes that are running."""
    return [label for label, p in launcher.procs if p.poll() is None]


# -- the flood ------------------------------------------------------------------------------
def malformed(n: int, seed: int) -> list[Prescription]:
    """n prescriptions that a master must reject, each for its own reason: unknown medicines and
    units, NaN, infinite, negative, zero and absurd amounts, empty, overlong and unprintable
    ids, unknown kinds, too many doses or items, none, duplicate items, malformed overrides,
    very long and odd Unicode text; every fifth reuses the id of the one before. Only what a
    Prescription message can carry (float64 amounts, uint32 doses, UTF-8 text)."""
    rng = np.random.default_rng(seed)
    odd = ["Unicorn Horn", "當歸當歸", "\u202eacilegnA", "🙂" * 30, "x" * 10_000, "Dang Gui Wan", "\x00"]

    def item(medicine="Chinese Angelica", amount=0.5, unit="g"):
        return PrescriptionItem(medicine=medicine, amount=float(amount), unit=unit)

    defects = [
        lambda: {"items": [item(medicine=str(rng.choice(odd)))]},
        lambda: {"items": [item(unit=str(rng.choice(["cups", "", "G G", "kg!", "錢錢"])))]},
        lambda: {"items": [item(amount=rng.choice([np.nan, np.inf, -np.inf, -1.0, 0.0, 1e-9, 1e308, 5e4]))]},
        lambda: {"id": str(rng.choice(["", " RX", "RX/1", "R" * 300, "RX\x07"]))},
        lambda: {"kind": str(rng.choice(["", "granule", "pills", "RAW_HERBS"]))},
        lambda: {"doses": int(rng.choice([61, 1000, 2**32 - 1]))},
        lambda: {"items": []},
        lambda: {"items": [item()] * 41},
        lambda: {"items": [item(), item(medicine="當歸", amount=0.3)]},
        lambda: {"items": [item(amount=40.0)]},  # above the hard maximum
        lambda: {"overrides": [str(rng.choice(["TOXIC_MAJOR", "a:b", "::"]))]},
        lambda: {"items": [item(medicine="附子", amount=0.5), item(medicine="半夏", amount=0.3)]},  # two toxic
    ]
    out = []
    for i in range(n):
        fields = {"id": f"FLOOD-{i}" if i % 5 else (out[-1].id if out else "FLOOD-0"),
                  "kind": "granules", "doses": 3, "prescriber": "flood", "items": [item()]}
        fields.update(defects[i % len(defects)]())
        out.append(Prescription(**fields))
    return out


def wait_answered(client, ids: dict[str, int], timeout_s: float) -> dict[str, int]:
    """Wait until each id has as many statuses as prescriptions were sent with it; returns the
    ids still short of answers."""
    def short():
        with client.lock:
            return {i: n for i, n in ids.items() if len(client.statuses.get(i, [])) < n}
    deadline = time.monotonic() + timeout_s
    while short() and time.monotonic() < deadline:
        time.sleep(0.05)
    return short()
