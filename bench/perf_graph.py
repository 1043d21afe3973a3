"""A running cell for the performance benchmark: every node its own process, as the cell's
launcher starts them, with two instruments swapped in and a client that timestamps what it sees.

- the simulated hardware runs as bench.perf_host (the same host, logging each frame);
- the recorder runs as bench.perf_recorder (the same recorder, logging when a dose record is
  on disk);
- with a trace log, the master and the shelf weighers run under bench.perf_trace (the same
  nodes, logging when their intake, goal and result callbacks run);
- TimedClient (the graph tests' CellClient) notes CLOCK_MONOTONIC when each prescription is
  published and when each dose record and final status arrives.
"""
import contextlib
import functools
import json
import pathlib
import sys
import time

from dispense_msgs.srv import InjectFault
from dispense_tools.demo import to_message
from dispense_tools.launcher import RECORDER_LABEL, SIM_LABEL, Launcher, cell_with_client
from dispense_tools.progress import is_final
from tests.graph.cell_client import CellClient
from tests.ros_graph import fresh_domain_id

# assumption: a second after this client sees the servers, the master has discovered them too,
# so the first prescription does not wait in the master's outbox for discovery.
DISCOVERY_SETTLE_S = 1.0


class BenchLauncher(Launcher):
    """The cell's launcher, starting the instrumented host and recorder (and, with a trace log,
    the traced master and shelves) in place of the plain ones."""

    def __init__(self, *args, frame_log: pathlib.Path, disk_log: pathlib.Path,
                 trace_log: pathlib.Path | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.frame_log = frame_log
        self.disk_log = disk_log
        self.trace_log = trace_log

    def _spawn(self, label, argv):
        traced = {"master_node.node": "master", "shelf_weigher_node.node": "shelf"}
        module = argv[2] if len(argv) > 2 and argv[1] == "-m" else ""
        if self.trace_log is not None and module in traced:
            argv = [argv[0], "-m", "bench.perf_trace", traced[module], "--trace-log", str(self.trace_log), *argv[3:]]
        elif label == SIM_LABEL:
            argv = _swap(argv, "sim_hardware.host_node", "bench.perf_host") + ["--frame-log", str(self.frame_log)]
        elif label == RECORDER_LABEL:
            argv = _swap(argv, "dispense_tools.recorder", "bench.perf_recorder") + ["--disk-log", str(self.disk_log)]
        return super()._spawn(label, argv)

    def spawn(self, label: str, argv: list[str]):
        """Start one more process of the cell (logged and stopped like the others)."""
        return self._spawn(label, argv)


def _swap(argv: list[str], module: str, instrumented: str) -> list[str]:
    if module not in argv:
        raise ValueError(f"{module} not in {argv}")
    return [instrumented if a == module else a for a in argv]


class TimedClient(CellClient):
    def __init__(self, context, **operator):
        super().__init__(context, **operator)
        self.record_ns: dict[str, int] = {}
        self.final_ns: dict[str, int] = {}

    def _record(self, msg):
        self.record_ns.setdefault(msg.dose_id, time.monotonic_ns())
        super()._record(msg)

    def _status(self, msg):
        now = time.monotonic_ns()
        if is_final(msg):
            self.final_ns.setdefault(msg.prescription_id, now)
        super()._status(msg)

    def publish(self, order: dict) -> int:
        """Publish a prescription; CLOCK_MONOTONIC ns just before it left."""
        msg = to_message(order)
        sent = time.monotonic_ns()
        self.pub.publish(msg)
        return sent

    def wait_ready(self, shelves: list[int], timeout_s: float = 60.0, prefixes: list[str] = ("",),
                   herb_prefixes: list[str] = ()) -> bool:
        """Until every shelf and the lift of every powder cell, and the claw cell and vision of
        every herb cell (device-name prefixes, bench.perf_cells) serve, which a device node does
        only once active. Read from the graph (an action server's send_goal service), since
        creating and destroying action clients while the executor spins is not safe in rclpy."""
        actions = [a for p in prefixes for a in
                   [f"/{p}shelf_{n}/dispense_from_gallipot" for n in shelves] + [f"/{p}lift/bring_bowl_to_shelf"]]
        services = [f"{a}/_action/send_goal" for a in actions + [f"/{p}claw_cell/fill_packet_with_herb"
                                                                 for p in herb_prefixes]]
        services += [f"/{p}claw_cell/find_grasp_region" for p in herb_prefixes]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(self.count_services(s) > 0 for s in services):
                time.sleep(DISCOVERY_SETTLE_S)
                return True
            time.sleep(0.1)
        return False

    def inject(self, device: str, kind: str, params: dict, timeout_s: float = 10.0) -> str:
        client = self.create_client(InjectFault, "/sim/inject_fault")
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise RuntimeError("/sim/inject_fault is not served")
            future = client.call_async(InjectFault.Request(device=device, kind=kind, params_json=json.dumps(params)))
            deadline = time.monotonic() + timeout_s
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            if not future.done() or not future.result().success:
                raise RuntimeError(f"injecting {kind} into {device} failed: "
                                   f"{future.result().message if future.done() else 'no answer'}")
            return future.result().message
        finally:
            self.destroy_client(client)

    def wait_final(self, prescription_ids, timeout_s: float, launcher: Launcher | None = None) -> bool:
        """Until every prescription has its final status; False on timeout or, with `launcher`,
        as soon as one of the cell's processes has exited."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(p in self.final_ns for p in prescription_ids):
                return True
            if launcher is not None and launcher.check():
                return False
            time.sleep(0.02)
        return False


@contextlib.contextmanager
def running(cell: dict, run_dir: pathlib.Path, rate: float, seed: int, master: dict | None = None,
            bag: bool = False, trace: bool = False, operator: dict | None = None):
    """Start the cell on its own ROS domain with the instruments; yield (launcher, client).
    Logs go to run_dir: frames.tsv, disk.tsv (with `bag`), trace.tsv (with `trace`). `operator`
    (operator_key, operator_id) signs the client's bowl exchanges for a master that requires it."""
    run_dir.mkdir(parents=True, exist_ok=True)
    params = {"require_signatures": False}
    params.update(master or {})
    launcher = BenchLauncher(cell, run_dir / "logs", rate=rate, seed=seed, state_dir=run_dir / "state",
                             bag=str(run_dir / "bag") if bag else None, extra_params={"master": params},
                             frame_log=run_dir / "frames.tsv", disk_log=run_dir / "disk.tsv",
                             trace_log=run_dir / "trace.tsv" if trace else None)
    # The master, and the recorder: the bag must hold the orders.
    make_client = functools.partial(TimedClient, **(operator or {}))
    with cell_with_client(launcher, make_client, 2 if bag else 1, fresh_domain_id()) as client:
        yield launcher, client


def python_module(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]
