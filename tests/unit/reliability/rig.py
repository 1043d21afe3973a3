"""The powder cell in one process, for fault tests and the reliability benchmark.

The master's dispatcher with its formulary and ledger on disk, one DispenseSequence per shelf
over its driver (as the shelf weigher nodes run it), the lift, and the simulated firmware of
config/sim_cell.yaml, so gallipots and formulary agree. The controllers are served either in
process (SimBackend) or over the serial path of a pty host (SerialBackend), where link faults
can be injected. Ground truth is the simulated bowl: what each dose really put into it.

Faults that must strike in the middle of a goal are injected from `hook(dose_id, point,
grams)`, called at every phase of every goal (point: a PHASE_* number, with the spoon's grams
while discharging) and once the bowl is released after pouring (point "released"). A process
death is simulated where the real one would hurt: `Killed` raised from the hook stops a device
node mid-goal (the controller keeps whatever it was doing), and `restart_master` replaces the
dispatcher by a new one on the same state files.
"""
import pathlib
import threading

from dispense_common import errors
from dispense_common.device import SerialBackend, SimBackend
from dispense_common.journal import DoseJournal
from dispense_common.ledger import Ledger
from dispense_tools.progress import is_final
from lift_node.driver import LiftDriver
from master_node.dispatcher import DeviceResult, Dispatcher
from master_node.formulary import Formulary
from shelf_weigher_node.driver import ShelfWeigherDriver
from shelf_weigher_node.sequence import DispenseRequest, DispenseSequence
from sim_hardware.cell_config import load_sim_cell
from sim_hardware.pty_host import PtyHost

ROOT = pathlib.Path(__file__).resolve().parents[3]
SIM_CONFIG = ROOT / "config" / "sim_cell.yaml"
SHELVES = (1, 2)
# The shelf weigher's parameters in config/params/shelf_*.yaml.
SAMPLE_RATE_SPS, TELEMETRY_HZ = 80, 10.0
TICK_S = 1 / TELEMETRY_HZ  # in-process tick: one telemetry sample per tick


class Killed(BaseException):
    """Raised from the hook: the device node dies there, in the middle of the goal. A
    BaseException, so nothing on the way out mistakes it for a device error."""


def granules(pid: str, items, doses: int = 1) -> dict:
    """A granule prescription: items are (medicine, grams per dose)."""
    return {"id": pid, "kind": "granules", "doses": doses, "prescriber": "Dr Lin",
            "items": [{"medicine": m, "amount": g, "unit": "g"} for m, g in items]}


class DeviceLog:
    """What the shelves' sequences log, as a shelf node's logger would print it, kept for the
    scenarios to check."""

    def __init__(self):
        self.lines: list[tuple[str, str]] = []

    def warning(self, text: str) -> None:
        self.lines.append(("warning", text))

    def error(self, text: str) -> None:
        self.lines.append(("error", text))


class PowderRig:
    """Submit prescriptions, `run()` the goals as the device nodes would, inject faults, read
    the outcome: statuses, dose records, stock, and the bowl's ground truth."""

    def __init__(self, state_dir: pathlib.Path, seed: int = 7, serial: bool = False,
                 rate: float = 100.0, reconnect_timeout_s: float = 3.0):
        self.state_dir = pathlib.Path(state_dir)
        self.state_dir.mkdir(parents=True, exist_ok=True)
        sim = load_sim_cell(SIM_CONFIG, seed)
        self.cell = sim.powder
        self.firmwares = {name: fw for name, fw in sim.firmwares.items() if name != "claw_cell"}
        self.reconnect_timeout_s = reconnect_timeout_s
        self.host = PtyHost(self.firmwares, rate=rate).start() if serial else None
        self.log = DeviceLog()
        self.lift = LiftDriver(self._backend("lift"))
        self.lift.open()
        self.lift.home()
        self.shelves = {n: self._activate_shelf(n) for n in SHELVES}
        self.sent, self.statuses, self.records = [], [], []
        self.deliveries: list[dict] = []  # every ground-truth entry: spoon, bowl, spill
        self.outcomes: dict = {}  # dose_id -> the sequence's DispenseOutcome, last run
        self.hook = None
        self.cancel = threading.Event()  # the goal in progress's cancel flag, for hooks to raise
        self.formulary = self.ledger = self.dispatcher = None
        self._open_master()

    # -- the master -----------------------------------------------------------------------
    def _open_master(self) -> None:
        self.formulary = Formulary(str(self.state_dir / "formulary.sqlite"))
        self.ledger = Ledger(str(self.state_dir / "ledger.sqlite"))
        self.dispatcher = Dispatcher(self.formulary, self.ledger, self.statuses.append,
                                     self.records.append, self.sent.append)

    def restart_master(self, finish_in_flight: bool = True) -> int:
        """The master dies and a new one starts on the same state directory. Goals it had
        sent still run on their devices (finish_in_flight) but their answers reach nobody.
        Returns how many doses the new master resumed."""
        if finish_in_flight:
            for goal in self.sent:
                self.execute(goal)
        self.sent.clear()
        self.formulary.close()
        self.ledger.close()
        self._open_master()
        return self.dispatcher.resume()

    def submit(self, order: dict):
        return self.dispatcher.submit(order)

    def step(self) -> None:
        """Serve the first goal the master has sent, and answer it."""
        goal = self.sent.pop(0)
        self.dispatcher.on_result(goal, self.execute(goal))

    def run(self) -> None:
        """Serve every goal the master sends until none is left, one at a time. A goal whose
        hook raises Killed is lost with its device node: the node restarts, and the master
        learns of it as it would from the restarted node."""
        while self.sent:
            goal = self.sent.pop(0)
            try:
                result = self.execute(goal)
            except Killed:
                self.restart_shelf(goal.shelf)
                self.dispatcher.device_lost(goal.queue, f"{goal.queue} restarted during {goal.dose_id}")
                continue
            self.dispatcher.on_result(goal, result)

    # -- the devices ----------------------------------------------------------------------
    def _backend(self, device: str):
        if self.host is None:
            # Long commands run on the controller's own clock whatever the tick, so a coarse
            # tick changes nothing but the cost (as in bench.powder).
            return SimBackend(self.firmwares[device], dt=TICK_S, label=device)
        return SerialBackend(self.host.ports[device], reconnect_timeout_s=self.reconnect_timeout_s)

    def _activate_shelf(self, n: int) -> DispenseSequence:
        """What the shelf weigher node does on start-up: open, identify, home, rates and
        telemetry. Homing comes first: it stops a controller still busy with the dose of a
        node that died, which would refuse RATE."""
        driver = ShelfWeigherDriver(self._backend(f"shelf_{n}"))
        driver.open()
        sequence = DispenseSequence(driver, shelf=n, slots=len(self.cell.shelves[n - 1].bases),
                                    journal=DoseJournal(self.state_dir / f"shelf_{n}.doses"), log=self.log,
                                    bring_bowl=lambda dose_id, pid, cancel: self.lift.move_to_shelf(n - 1),
                                    release_bowl=lambda dose_id, medicine, grams: self._at(dose_id, "released", grams))
        sequence.home()
        driver.set_rates(sps=SAMPLE_RATE_SPS, telemetry_hz=TELEMETRY_HZ)
        return sequence

    def restart_shelf(self, n: int) -> None:
        """The shelf's node starts again: a new session on the same controller, no memory but
        its journal on disk."""
        self.shelves[n].driver.close()
        self.shelves[n].journal.close()
        self.shelves[n] = self._activate_shelf(n)

    def _at(self, dose_id: str, point, grams: float) -> None:
        if self.hook is not None:
            self.hook(dose_id, point, grams)

    def execute(self, goal) -> DeviceResult:
        """One goal on its shelf, as the shelf weigher node's action does."""
        sequence = self.shelves[goal.shelf]
        request = DispenseRequest(
            dose_id=goal.dose_id, prescription_id=goal.prescription_id, medicine=goal.medicine,
            medicine_code=goal.medicine_code, slot=goal.slot, expected_tag=goal.expected_tag,
            target_g=goal.target_g, tolerance_g=goal.tolerance_g)
        self.cancel = threading.Event()
        try:
            out = sequence.run(request, lambda phase, name, grams: self._at(goal.dose_id, phase, grams),
                               self.cancel)
        finally:
            self._collect_truth()
        self.outcomes[goal.dose_id] = out
        return DeviceResult(
            error_code=out.error_code, error_msg=out.error_msg, measured_g=out.measured_g,
            discharge_time_s=out.discharge_time_s, device_time_s=out.device_time_s,
            container_tag=out.container_tag, device=f"/{goal.queue}",
            cancelled=out.error_code == errors.CANCELLED)

    def _collect_truth(self) -> None:
        for entry in self.call(self.cell.truth):
            self.deliveries.append(entry)
            if entry["destination"] == "bowl":  # what the master counts of /sim/ground_truth
                truth = self.dispatcher.truth
                truth[entry["dose"]] = truth.get(entry["dose"], 0.0) + entry["true_g"]

    def call(self, fn, *args, **kwargs):
        """Touch the simulation safely whichever way its controllers are served."""
        return fn(*args, **kwargs) if self.host is None else self.host.call(fn, *args, **kwargs)

    def inject(self, device: str, kind: str, **params) -> None:
        self.call(self.firmwares[device].inject, kind, **params)

    def link_stats(self, n: int) -> dict:
        return self.shelves[n].driver.backend.link.counts()

    # -- the outcome ----------------------------------------------------------------------
    def final(self, pid: str):
        """The prescription's final status, or None while it is not finished."""
        return next((s for s in reversed(self.statuses)
                     if s.prescription_id == pid and is_final(s)), None)

    def bowl(self) -> dict[str, float]:
        """True grams in the bowl per dose id."""
        return self.call(self.cell.bowl_contents)

    def spoon_g(self, n: int) -> float:
        """True powder in shelf n's spoon."""
        return self.call(lambda: self.cell.shelves[n - 1].spoon_g)

    @property
    def sim_s(self) -> float:
        """Simulated seconds, summed over the controllers."""
        return self.call(lambda: sum(fw.sim_time for fw in self.firmwares.values()))

    def close(self) -> None:
        for sequence in self.shelves.values():
            sequence.driver.close()
            sequence.journal.close()
        self.lift.close()
        if self.host is not None:
            self.host.stop()
        self.formulary.close()
        self.ledger.close()
