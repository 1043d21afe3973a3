"""The master's order book: prescriptions in, device goals out, results into the ledger.

ROS-free. The node hands it received prescriptions and device results; it answers through
three callables: publish_status(StatusUpdate), publish_record(DoseRecord) and
send_goal(Goal). Each device queue has at most one goal in flight, because each device
serves one goal at a time; queues of different devices run in parallel.

Everything the cell must not lose is written to the ledger before anything is published or
sent: the prescription as received, its planned doses, each dispatch, each result.

A powder cell has one mixing bowl, which the lift brings to each shelf in turn, so granule
prescriptions take a cell's shelves one at a time, in the order they came: a shelf is not sent
the next prescription's dose while the bowl still waits for one of the current prescription's.
A prescription's bowl is its own from its first dose sent to a shelf. Once the prescription has
ended, the bowl must be taken off the lift and a clean one put in its place before the cell's
next prescription begins: an operator confirms that exchange (`exchange_bowl`). A herb cell's
packets on the turntable are a raw-herb prescription's in the same way: they are taken off, and
empty ones put in their place, before the next one begins (its packets would go into the same
holders), and the same confirmation says so. The ledger keeps each bowl's and each set of
packets' use, so a restart does not forget a full one.

A pharmacy may have several cells. Each prescription goes whole to one cell: of the online cells
that hold all of it, the one with the least work queued. A cell taken offline takes no new
prescriptions and finishes the ones it has begun; those it has not begun move to another cell
that can take them, and so do those waiting for a device of it that has gone out of service.

A dose whose device restarted while it was in flight is recorded as failed, never sent again:
the restarted device cannot tell whether it reached the bowl, and sending it again could
double it.
"""
import contextlib
import dataclasses
import json
import math
import sqlite3
import threading
from collections import deque
from typing import Callable, Iterable

from dispense_common import errors
from dispense_common.ledger import (OUTCOME_CANCELLED, OUTCOME_FAILED, OUTCOME_OK,
                                    OUTCOME_OUT_OF_TOLERANCE, DoseRecord, Ledger)
from master_node.account import Account, account
from master_node.formulary import LOT_SEPARATOR, Formulary, FormularyError
from master_node.planning import Goal, PlanConfig, plan
from master_node.validation import MAX_ID_LENGTH, Prescription, validate

# PrescriptionStatus.msg states.
QUEUED, ACCEPTED, REJECTED, IN_PROGRESS, DONE, FAILED = range(6)
LEDGER_UNAVAILABLE = "LEDGER_UNAVAILABLE"  # PrescriptionStatus.code: the ledger could not record it
# What a prescription's doses go into, per kind: a powder cell's mixing bowl on its lift, a herb
# cell's packets on its turntable. A final status that says READY[kind] tells that they wait to
# be taken away; a prescription that waits for them meanwhile has the code WAITING_FOR[kind].
RECEPTACLE = {"granules": "bowl", "raw_herbs": "packets"}
READY = {"granules": "bowl ready", "raw_herbs": "packets ready"}
WAITING_FOR = {"granules": "WAITING_FOR_BOWL", "raw_herbs": "WAITING_FOR_PACKETS"}
_LEDGER_STATE = {ACCEPTED: "accepted", REJECTED: "rejected", IN_PROGRESS: "in_progress",
                 DONE: "done", FAILED: "failed"}


@dataclasses.dataclass
class StatusUpdate:
    prescription_id: str
    state: int
    code: str = ""
    reason: str = ""
    item: str = ""
    done: int = 0
    total: int = 0
    cell: str = ""


@dataclasses.dataclass
class DeviceResult:
    """What a device action returned for one goal (both actions fit this)."""

    error_code: int
    error_msg: str = ""
    measured_g: float = 0.0
    discharge_time_s: float = 0.0
    fine_from_s: float = 0.0
    device_time_s: float = 0.0
    grasps: int = 0
    container_tag: str = ""
    device: str = ""
    start: float = 0.0
    end: float = 0.0
    cancelled: bool = False


@dataclasses.dataclass
class Backlog:
    """What the order book holds at one moment (for the master's diagnostics)."""

    in_progress: int  # prescriptions accepted that still owe doses
    waiting: dict[str, int]  # queue -> doses waiting to be sent to its device
    in_flight: set[str]  # queues whose device has a dose now
    out_of_service: dict[str, str]  # queue -> why its device cannot serve
    offline_cells: list[str]
    bowls_waiting: dict[str, str] = dataclasses.field(default_factory=dict)  # cell -> whose bowl (packets) waits


@dataclasses.dataclass
class _Order:
    prescription_id: str
    total: int
    done: int = 0
    failed: list = dataclasses.field(default_factory=list)  # (item label, error text)
    cell: str = ""
    kind: str = ""  # granules | raw_herbs
    cancelled: str = ""  # by whom and why, once an operator has cancelled it (cancel)


class Dispatcher:
    def __init__(self, formulary: Formulary, ledger: Ledger, publish_status: Callable,
                 publish_record: Callable, send_goal: Callable, plan_config: PlanConfig = PlanConfig(),
                 authenticate: Callable[[object], StatusUpdate | None] | None = None,
                 on_stock_low: Callable[[str, float], None] | None = None,
                 confirm_bowl_exchange: bool = True, repeat_window_s: float = 0.0):
        self.formulary = formulary
        self.ledger = ledger
        self._held: list | None = None  # (emit, what) held until the ledger has committed
        self.publish_status = self._after_commit(publish_status)
        self.publish_record = self._after_commit(publish_record)
        self.send_goal = self._after_commit(send_goal)
        self.plan_config = plan_config
        self.authenticate = authenticate
        self.on_stock_low = on_stock_low
        self.truth: dict[str, float] = {}  # dose_id -> true grams, when a simulation tells
        self._lock = threading.RLock()
        self._queues: dict[str, deque[Goal]] = {}
        self._in_flight: dict[str, Goal] = {}
        self._orders: dict[str, _Order] = {}
        self._out_of_service: dict[str, str] = {}  # queue -> why its device cannot serve
        self._sent_before_restart: set[str] = set()  # dose ids a device may have begun unrecorded
        self._offline_cells: set[str] = set()
        self._dispatching = True  # False once the master is stopping (stop_dispatching)
        self._queue_cell = {box.queue: box.cell for box in formulary.containers()}
        self._cell_kind = {box.cell: box.form for box in formulary.containers()}
        # Off only where something outside the cell takes each bowl (packets) away on its own.
        self.confirm_bowl_exchange = confirm_bowl_exchange
        self.repeat_window_s = repeat_window_s
        self._full_bowls: dict[str, str] = ledger.bowls_waiting() if confirm_bowl_exchange else {}
        self._bowls_begun: set[str] = set()  # prescriptions whose bowl use this master has written
        # prescription -> what it was last told it waits for, or that it is being dispensed (_tell)
        self._told: dict[str, tuple] = {}

    def _after_commit(self, emit: Callable) -> Callable:
        def call(what):
            if self._held is None:
                emit(what)
            else:
                self._held.append((emit, what))
        return call

    @contextlib.contextmanager
    def _one_commit(self):
        """The ledger writes of the block in one transaction (one fsync, not one per write);
        what the block publishes or sends goes out once that has committed, or not at all."""
        self._held = []
        try:
            with self.ledger.atomic():
                yield
            held = self._held
        finally:
            self._held = None
        for emit, what in held:
            emit(what)

    # -- prescriptions ------------------------------------------------------------------
    def submit(self, raw) -> StatusUpdate:
        """Validate a received prescription and queue its doses, or reject it. The
        prescription, its doses and the first dispatches are one ledger commit. A prescription
        the ledger cannot take (locked by another program, disk full) is refused with
        LEDGER_UNAVAILABLE, so that it is sent again rather than lost: the cell dispenses
        nothing it has not recorded."""
        with self._lock:
            try:
                return self._submit(raw)
            except sqlite3.Error as exc:
                return self._not_recorded(raw, exc)

    def _submit(self, raw) -> StatusUpdate:
        with self._one_commit():
            if self.authenticate is not None:
                refusal = self.authenticate(raw)
                if refusal is not None:
                    self.publish_status(refusal)
                    return refusal
            verdict = validate(raw, self.formulary, is_known=self.ledger.holds,
                               reserved=self.ledger.reserved_grams(), cell_load=self.cell_load,
                               tolerance_g=self.plan_config.tolerance_g())
            if not verdict.accepted:
                update = StatusUpdate(verdict.prescription_id, REJECTED, verdict.code,
                                      verdict.reason, verdict.item)
                self._remember_rejection(raw, verdict.prescription_id, update)
                self.publish_status(update)
                return update
            order_plan = plan(verdict, self.plan_config)
            pid = verdict.prescription.id
            reason = "; ".join(verdict.warnings + self._repeats(verdict))
            # The warnings are kept with it for a restarted master to tell again (resume).
            self.ledger.add_prescription(pid, verdict.prescription.to_dict(), state="accepted", reason=reason)
            self.ledger.add_doses(pid, order_plan.goals)
            goals = order_plan.goals
            order = self._orders[pid] = _Order(pid, total=len(goals), cell=goals[0].cell, kind=order_plan.kind)
            update = self._accepted(order, reason=reason)
            self.publish_status(update)
            self._queue(goals)
            self._pump()
            return update

    def _repeats(self, verdict) -> list[str]:
        """Warnings for a prescription whose patient had one of the same medicines accepted
        within repeat_window_s: a hospital system that sends an order again under a new id
        would otherwise have it dispensed twice. A repeat may be meant (a refill), so it is
        said, not refused; the status and the ledger keep the warning."""
        patient = verdict.prescription.patient
        if not patient or self.repeat_window_s <= 0:
            return []
        medicines = {item.medicine_code for item in verdict.items}
        return [f"{patient} had {earlier['id']} of the same medicines accepted "
                f"{_ago(earlier['age_s'])} ago: check it is not one prescription sent twice"
                for earlier in self.ledger.for_patient(patient, self.repeat_window_s)
                if earlier["medicines"] == medicines]

    def cancel(self, prescription_id: str, operator_id: str, reason: str, unsent: Iterable[Goal] = ()) -> str:
        """An operator stops a prescription: its doses not yet sent are recorded as cancelled,
        not dispensed; those a device has begun finish and are recorded as they come, since a
        spoon or a claw stopped half-way would hold powder or herbs no record accounts for.
        `unsent`: goals handed to send_goal that no device has received yet (waiting for their
        server), which are withdrawn too. It then ends FAILED, code CANCELLED. Raises ValueError
        naming why it cannot be cancelled.
        A restarted master finds the cancellation in the operator requests the ledger keeps."""
        if not operator_id.strip():
            raise ValueError("name the operator who cancels it (operator_id)")
        if not reason.strip():
            raise ValueError("say why it is cancelled (reason): it goes into every cancelled dose's record")
        with self._lock, self._one_commit():
            order = self._orders.get(prescription_id)
            if order is None or not self._owes(prescription_id):
                known = self.ledger.prescription(prescription_id)
                state = f" (it is {known['state']})" if known else ""
                raise ValueError(f"{prescription_id!r} is not being dispensed{state}: nothing to cancel")
            if order.cancelled:
                raise ValueError(f"{prescription_id} is being cancelled already ({order.cancelled}); "
                                 "the doses its devices have begun finish first")
            order.cancelled = f"cancelled by {operator_id}: {reason}"
            queued = [g for g in self._queued() if g.prescription_id == prescription_id]
            for goal in queued:
                self._queues[goal.queue].remove(goal)
            withdrawn = [g for g in unsent if g.prescription_id == prescription_id and g in self._in_flight.values()]
            doomed = queued + withdrawn
            results = [self.unsent_result(goal, order.cancelled) for goal in doomed]
            results = [dataclasses.replace(r, error_code=errors.CANCELLED, cancelled=True)
                       if r.error_code == errors.DEVICE_FAULT else r for r in results]  # no device can have begun it
            reached = {d["dose_id"] for d in self.ledger.doses(prescription_id) if d["state"] != "planned"}
            reached -= {goal.dose_id for goal, r in zip(doomed, results) if r.cancelled}
            if not reached and self.ledger.bowl_unused(prescription_id):
                # Every dose sent is withdrawn before a device had it: its bowl (packets) holds
                # nothing of it, and the next prescription may have them without an exchange.
                self._bowls_begun.discard(prescription_id)
            for goal, result in zip(doomed, results):
                self._give_up(goal, result)
            begun = sum(g.prescription_id == prescription_id for g in self._in_flight.values())
            if not doomed:
                self._report(order)
            self._pump()
            return (f"{prescription_id} {order.cancelled}: {len(doomed)} dose(s) not dispensed"
                    + (f", {begun} begun at a device finishing" if begun else ""))

    def _not_recorded(self, raw, exc: sqlite3.Error) -> StatusUpdate:
        """The ledger rolled the prescription back; forget what memory holds of it too, which
        leaves the order book as it was before (its goals were planned, maybe marked in flight,
        but never sent: sending waits for the commit)."""
        pid = raw.get("id") if isinstance(raw, dict) else getattr(raw, "id", "")
        pid = pid if isinstance(pid, str) else ""
        try:
            held = bool(pid) and self.ledger.holds(pid)
        except sqlite3.Error:  # the ledger cannot even be read: it took nothing of this one either
            held = False
        if pid and not held:
            self._orders.pop(pid, None)
            self._bowls_begun.discard(pid)
            self._told.pop(pid, None)
            for goals in self._queues.values():
                for goal in [g for g in goals if g.prescription_id == pid]:
                    goals.remove(goal)
            for queue in [q for q, g in self._in_flight.items() if g.prescription_id == pid]:
                del self._in_flight[queue]
        update = StatusUpdate(pid[:MAX_ID_LENGTH], REJECTED, LEDGER_UNAVAILABLE,
                              f"the dose ledger could not record it ({exc}); nothing of it is dispensed: "
                              "send it again once the ledger can be written (another program may hold "
                              "it, or the disk may be full)")
        self.publish_status(update)
        return update

    def _remember_rejection(self, raw, prescription_id: str, update: StatusUpdate) -> None:
        """Keep rejected orders in the ledger too (an audit needs them), unless the id is
        unusable (empty, or too long to store for every hostile message) or an accepted order's
        (a duplicate must not overwrite the original). A rejected order may be sent again under
        its id once what it was refused for is put right."""
        if (not prescription_id or len(prescription_id) > MAX_ID_LENGTH
                or self.ledger.holds(prescription_id)):
            return
        try:
            received = Prescription.from_mapping(raw).to_dict()
            self.ledger.add_prescription(prescription_id, received, state="rejected",
                                         reason=update.reason)
        except ValueError:  # malformed, or holding what JSON cannot write (a 5000-digit integer)
            self.ledger.add_prescription(prescription_id, {"id": prescription_id}, state="rejected",
                                         reason=update.reason)

    def resume(self) -> int:
        """After a restart: queue every dose the ledger still owes, the unresolved ones first.

        A dose that was dispatched before the restart is sent again with the same dose_id;
        the device nodes answer a dose_id they have finished with its recorded result instead
        of dispensing it again, so nothing is dispensed twice and nothing is lost. An order
        whose last dose was recorded just before the restart gets its final status now.

        The statuses the old master published (latched) went with its process, so each order
        still owing doses is told again what it was last told, and so is each finished one whose
        bowl (packets) still waits to be taken away: that is what the cell is in the middle of.

        The ledger and the formulary's stock are two databases: a master that stopped between
        recording a dose and taking it off the stock takes it off now, and sets a container a
        dose found empty to nothing (the stock moves are keyed by dose id, so one already made
        is not made twice)."""
        with self._lock:
            for record in self.ledger.records():
                if record.measured_g > 0:
                    self.formulary.decrement(record.container, record.measured_g, record.dose_id)
                if record.error_code == errors.EMPTY:
                    self._found_empty(record.container, record.dose_id)
            count = 0
            resumed = []
            cancelled = self._cancellations()
            open_orders = [(rx["id"], self.ledger.doses(rx["id"]))
                           for state in ("in_progress", "accepted") for rx in self.ledger.prescriptions(state)]
            # The prescriptions a device has begun go first, in any state: a cell's bowl already
            # holds the begun one's powders, and a shelf may still be weighing its dose, so no
            # other prescription may be sent to that cell before it. (One moved to a cell goes
            # behind the cell's own, so the order received alone could put it first.)
            open_orders.sort(key=lambda order: all(d["state"] == "planned" for d in order[1]))
            for pid, doses in open_orders:
                unresolved = self.ledger.unresolved(pid)
                self._sent_before_restart.update(g["dose_id"] for g in unresolved)
                owed = [Goal(**g) for g in unresolved + self.ledger.pending(pid)]
                order = self._orders[pid] = self._ledger_order(pid, doses, owed, cancelled.get(pid, ""))
                resumed.append((order, doses))
                self._queue(owed)
                count += len(owed)
            for pid in self._full_bowls.values():
                if pid not in self._orders:  # finished before the restart
                    self.publish_status(self._progress(self._ledger_order(pid, self.ledger.doses(pid), [],
                                                                          cancelled.get(pid, ""))))
            for order, doses in resumed:
                if self._owes(order.prescription_id):
                    self.publish_status(self._told_before_restart(order, doses))
                else:
                    self._report(order)
            for cell in sorted(self._offline_cells):  # taken offline before the orders were back
                self._move_off(cell)
            self._pump()
            return count

    def _ledger_order(self, pid: str, doses: list[dict], owed: list[Goal], cancelled: str) -> _Order:
        """An order as the ledger holds it (owed: the goals it still owes; cancelled: what its
        cancellation said, see _cancellations), for a restarted master.
        Its failures are the ones the master counted (_account), in the order they came, so that
        its final status says what it said, or would have said, before the restart."""
        return _Order(pid, total=len(doses), done=sum(d["state"] in ("done", "failed") for d in doses),
                      failed=[_failure(r) for r in self.ledger.records(pid, as_recorded=True)
                              if r.outcome != OUTCOME_OK and not _dropped(r)],
                      cell=owed[0].cell if owed else self._cell_of(doses),
                      kind=self.ledger.prescription(pid)["received"].get("kind", ""),
                      cancelled=cancelled)

    def _cancellations(self) -> dict[str, str]:
        """Per prescription, what an operator's cancellation of it said (cancel), from the
        operator requests the ledger keeps with their answers: a dose its devices had begun may be
        answered only after the restart, and its final status is still the cancellation's."""
        found = {}
        for request in self.ledger.requests("cancel"):
            fields = json.loads(request["received"])
            if request["accepted"]:
                found[fields["prescription_id"]] = f"cancelled by {fields['operator_id']}: {fields['reason']}"
        return found

    def _told_before_restart(self, order: _Order, doses: list[dict]) -> StatusUpdate:
        """The last status of an order that still owes doses, as far as the ledger keeps it: its
        progress once a dose is recorded; before that, accepted with its warnings, or moved to its
        cell. That it waits for a bowl (packets) or a cell, the pump and _move_off tell it again
        after this, as they told it before."""
        if order.done:
            return self._progress(order)
        return self._as_accepted(order, doses[0]["dose_id"])

    def _as_accepted(self, order: _Order, dose_id: str) -> StatusUpdate:
        """An order accepted and not yet begun, as it was told: moved to its cell, or accepted
        with its warnings. `dose_id` is one of its doses."""
        # Ledger.replan keeps each move as a transition from planned to planned, with its note.
        moves = [t["note"] for t in self.ledger.transitions(dose_id) if t["from_state"] == t["to_state"]]
        if moves:
            return self._accepted(order, "MOVED", moves[-1])
        return self._accepted(order, reason=self.ledger.prescription(order.prescription_id)["reason"])

    def _cell_of(self, doses: list[dict]) -> str:
        """The cell of a prescription that owes nothing any more, from its planned doses."""
        return self.formulary.container(doses[0]["container"]).cell if doses else ""

    # -- cells --------------------------------------------------------------------------
    def cell_load(self, cell: str) -> float | None:
        """Doses a cell still owes, or None while it is offline. A full bowl (or packets) waiting
        to be taken away counts as one dose more, so an idle cell with a clean one goes first. A cell with a
        device out of service ranks behind every healthy one, so it gets work only no other cell
        can take."""
        if cell in self._offline_cells:
            return None
        owed = sum(1 for g in self._owed() if g.cell == cell)
        broken = sum(1 for q in self._out_of_service if self._queue_cell.get(q) == cell)
        return owed + (cell in self._full_bowls) + 1e6 * broken

    def cells(self) -> list[str]:
        return sorted(set(self._queue_cell.values()))

    def is_online(self, cell: str) -> bool:
        return cell not in self._offline_cells

    def set_cell_online(self, cell: str, online: bool) -> None:
        """Take a cell offline (it finishes what it has begun; what it has not begun moves to
        another cell that can take it) or bring it back."""
        with self._lock:
            if online:
                self._offline_cells.discard(cell)
            else:
                self._offline_cells.add(cell)
                self._move_off(cell)
            self._pump()

    def _move_off(self, cell: str) -> None:
        """Move the prescriptions an offline cell has not begun to another cell, or say why they wait."""
        for pid in [pid for pid, order in self._orders.items() if order.cell == cell]:
            if not self._move(pid, f"cell {cell!r} was taken offline") and not self._started(pid) \
                    and self._owes(pid):
                self.publish_status(StatusUpdate(
                    pid, ACCEPTED, "WAITING_FOR_CELL", f"cell {cell!r} is offline and no online cell "
                    f"holds all of it; it waits until {cell!r} is back", "", 0,
                    self._orders[pid].total, cell))

    def _queue(self, goals) -> None:
        for goal in goals:
            self._queues.setdefault(goal.queue, deque()).append(goal)

    def _queued(self):
        for goals in self._queues.values():
            yield from goals

    def _owed(self):
        yield from self._in_flight.values()
        yield from self._queued()

    def _started(self, pid: str) -> bool:
        """A device has begun it: a dose is recorded or in flight, or was sent before a restart
        (it is queued again, but its device may have weighed it; the lift may hold its bowl)."""
        return (self._orders[pid].done > 0
                or any(g.prescription_id == pid for g in self._in_flight.values())
                or any(g.prescription_id == pid and g.dose_id in self._sent_before_restart for g in self._queued()))

    def _move(self, pid: str, why: str) -> bool:
        """Move a prescription that has not begun to another cell that holds all of it; False
        if it has begun or no other online cell can take it (then it stays where it is)."""
        order = self._orders[pid]
        goals = [g for g in self._queued() if g.prescription_id == pid]
        if not goals or self._started(pid):
            return False
        received = self.ledger.prescription(pid)["received"]
        away = order.cell

        def elsewhere(cell):
            return None if cell == away else self.cell_load(cell)
        verdict = validate(received, self.formulary, reserved=self.ledger.reserved_grams(),
                           cell_load=elsewhere, tolerance_g=self.plan_config.tolerance_g())
        if not verdict.accepted:
            return False
        moved = plan(verdict, self.plan_config).goals
        if sorted(g.dose_id for g in moved) != sorted(g.dose_id for g in goals):
            return False  # a different plan: the ledger's doses must stay the ones planned
        if any(g.queue in self._out_of_service for g in moved):
            return False  # that cell's device is out too (it would be moved back, and sent there)
        for goal in goals:
            self._queues[goal.queue].remove(goal)
        # At the back of the new cell's queues and so of the order of arrival too: a cell's
        # bowl goes to its prescriptions in the order its shelves' queues hold them.
        self._orders[pid] = self._orders.pop(pid)
        order.cell = moved[0].cell
        note = f"moved to cell {order.cell!r}: {why}"
        self.ledger.replan(pid, moved, note)
        self._queue(moved)
        self.publish_status(self._accepted(order, "MOVED", note))
        return True

    def _accepted(self, order: _Order, code: str = "", reason: str = "") -> StatusUpdate:
        """The status of an order accepted, no dose of which is recorded yet."""
        return StatusUpdate(order.prescription_id, ACCEPTED, code, reason, "", order.done, order.total, order.cell)

    # -- devices ------------------------------------------------------------------------
    def _lines(self) -> dict[str, list[str]]:
        """Per cell, the prescriptions that still owe it doses in their order of arrival. The
        first is the one its bowl (packets) is for. Every queue holds a cell's prescriptions in
        that same order (a moved one goes to the back of all), so the first one's doses are never
        stuck behind another prescription's."""
        owing: dict[str, str] = {}  # prescription -> cell
        for goal in self._owed():
            owing[goal.prescription_id] = goal.cell
        lines: dict[str, list[str]] = {}
        for pid in self._orders:
            if pid in owing:
                lines.setdefault(owing[pid], []).append(pid)
        return lines

    @property
    def dispatching(self) -> bool:
        return self._dispatching

    def stop_dispatching(self) -> None:
        """The master is stopping: send no more goals. Their doses stay planned in the ledger for
        the next start to send, and the answers to goals in flight are still recorded. Goals
        sent to devices that are stopping too would be refused, and recorded as failed."""
        with self._lock:
            self._dispatching = False

    def _pump(self) -> None:
        if not self._dispatching:
            return
        doomed = []
        for queue in self._out_of_service:
            goals = self._queues.get(queue)
            for pid in dict.fromkeys(g.prescription_id for g in goals or ()):
                self._move(pid, self._out_of_service[queue])
            while goals:
                doomed.append((queue, goals.popleft()))
        for queue, goal in doomed:
            self._give_up(goal, self.unsent_result(goal, self._out_of_service[queue]))
        lines = self._lines()
        holders = {cell: line[0] for cell, line in lines.items()}
        for cell, line in lines.items():
            if cell in self._offline_cells:
                continue  # what waits there was told it waits for the cell (_move_off)
            for place, pid in enumerate(line[1:], start=1):
                self._tell_queued(pid, cell, line[0], place)
        for queue, goals in self._queues.items():
            if queue in self._in_flight or not goals:
                continue
            if goals[0].prescription_id != holders.get(goals[0].cell):
                continue  # the bowl (packets) is another prescription's
            if goals[0].cell in self._offline_cells and not self._started(goals[0].prescription_id):
                continue  # an offline cell begins nothing new (and it was told so: _move_off)
            if goals[0].cell in self._full_bowls:
                self._tell_bowl_wait(goals[0])
                continue  # the last prescription's bowl (packets) is still on the cell
            goal = goals.popleft()
            if self.ledger.dose_state(goal.dose_id) == "planned":
                self.ledger.dispatch(goal.dose_id)
            elif self.ledger.dose_state(goal.dose_id) != "dispatched":
                continue  # finished already
            if self._out_of_date(goal):
                self._pump()  # its prescription's end may hand the cell to the next one
                return
            self._in_flight[queue] = goal
            if self.confirm_bowl_exchange and goal.prescription_id not in self._bowls_begun:
                self.ledger.bowl_begun(goal.cell, goal.prescription_id)
                self._bowls_begun.add(goal.prescription_id)
            self.send_goal(goal)
            self._tell_dispensing(goal)  # after the goal: the status is not on the dose's way

    def _out_of_date(self, goal: Goal) -> bool:
        """A dose about to be sent whose container's lot expired since its prescription was
        accepted (it waited past midnight in a queue) is recorded as not dispensed, begun
        prescription or not: nothing past its expiry date is dispensed. One sent before a restart
        goes on: its device may have weighed it, and answers from its journal."""
        box, today = self.formulary.container(goal.container), self.formulary.today()
        if goal.dose_id in self._sent_before_restart or not box.expired(today):
            return False
        self._give_up(goal, DeviceResult(errors.EXPIRED, f"not dispensed: {box.expiry_text(today)}; "
                                         "empty it and refill it from an unexpired lot", device=""))
        return True

    def on_result(self, goal: Goal, result: DeviceResult) -> DoseRecord:
        """Record a device's answer to a goal and send the next goal of that queue. A late
        answer to a goal already recorded (see device_lost) changes nothing."""
        with self._lock:
            record = self._take(goal, result)
            self._pump()
            return record

    def _give_up(self, goal: Goal, result: DeviceResult) -> None:
        """Record a goal that no device will answer (planned, or withdrawn before sending) as
        `result`, without sending anything (_take)."""
        if self.ledger.dose_state(goal.dose_id) == "planned":
            self.ledger.dispatch(goal.dose_id)
        self._take(goal, result)

    def _take(self, goal: Goal, result: DeviceResult) -> DoseRecord:
        """Record an answer and account for it, without sending anything: a caller recording
        several doses at once pumps after the last, once their prescription's end (and its bowl
        waiting) is known, so no other prescription's dose goes into that bowl meanwhile."""
        record = self._record(goal, result)
        in_flight = self._in_flight.get(goal.queue)
        if in_flight is not None and in_flight.dose_id == goal.dose_id:
            del self._in_flight[goal.queue]
        if self.ledger.record(record):
            self.publish_record(record)
            self._account(goal, record)
        return record

    def device_lost(self, queue: str, reason: str) -> DoseRecord | None:
        """The device serving `queue` restarted (or vanished) with a goal in flight. Nobody
        can tell whether that dose reached the bowl, so it is recorded as failed with the
        reason; the rest of its item stops as after any failure, the queue moves on."""
        with self._lock:
            goal = self._in_flight.get(queue)
            if goal is None:
                return None
            return self.on_result(goal, _outcome_unknown(goal, reason))

    def unsent_result(self, goal: Goal, reason: str, sent: bool = False) -> DeviceResult:
        """The result of a goal given up before its device answered it (reason: why). Only a goal
        no device can have begun is "not dispensed": not one sent already (`sent`), nor one sent
        before the master restarted."""
        if sent or goal.dose_id in self._sent_before_restart:
            return _outcome_unknown(goal, reason)
        return DeviceResult(errors.DEVICE_FAULT, f"not dispensed: {reason}", device=f"/{goal.queue}")

    def out_of_service(self, queue: str, reason: str | None) -> None:
        """The device serving `queue` says it cannot serve (reason: why), or can again (None).
        Meanwhile the doses queued for it fail with the reason rather than wait for a device
        that may never come back; a goal in flight is still answered by the device."""
        with self._lock:
            if reason is None:
                self._out_of_service.pop(queue, None)
            else:
                self._out_of_service[queue] = reason
                self._pump()

    def refill(self, container: str, grams: float, lot: str, operator: str, expires: str,
               medicine_code: str | None = None, emptied: bool = False):
        """An operator's refill (Formulary.refill), refused while a device is dispensing from
        the container: its dose is recorded with the lot the container holds when the dose ends,
        and a refill poured in meanwhile would name the new lot for powder of the old."""
        with self._lock:
            self._not_dispensing_from(container, "refill")
            return self.formulary.refill(container, grams, lot, operator, expires, medicine_code=medicine_code,
                                         emptied=emptied)

    def count_stock(self, container: str, grams: float, operator: str, reason: str,
                    medicine_code: str | None = None) -> float:
        """An operator's stock count (Formulary.count), refused while a device is dispensing
        from the container: the count may see the dose's grams gone, and its record would take
        them off the book once more. Returns the book's stock before."""
        with self._lock:
            self._not_dispensing_from(container, "count")
            return self.formulary.count(container, grams, operator, reason, medicine_code=medicine_code)

    def _not_dispensing_from(self, container: str, what: str) -> None:
        busy = [g.dose_id for g in self._in_flight.values() if g.container == container]
        if busy:
            raise FormularyError(f"{container} is being dispensed from (dose {busy[0]}); {what} it once that "
                                 "dose is done")

    def trace_lot(self, lot: str) -> list[tuple[DoseRecord, str, float]]:
        """Every dose weighed from `lot`, with its patient and when it was recorded
        (Ledger.records_with_lot)."""
        with self._lock:
            return self.ledger.records_with_lot(lot, LOT_SEPARATOR)

    def account(self, prescription_id: str) -> Account | None:
        """The ledger's account of a prescription (master_node.account), None if never received."""
        with self._lock:
            return account(self.ledger, prescription_id, self._receptacle)

    def _receptacle(self, cell: str) -> str:
        """What `cell` fills: "bowl" (a powder cell's) or "packets" (a herb cell's)."""
        return RECEPTACLE.get(self._cell_kind.get(cell), "bowl")

    def queue_busy(self, queue: str) -> bool:
        with self._lock:
            return queue in self._in_flight or bool(self._queues.get(queue))

    def idle(self) -> bool:
        with self._lock:
            return not self._in_flight and not any(self._queues.values())

    def backlog(self) -> Backlog:
        with self._lock:
            return Backlog(in_progress=len({g.prescription_id for g in self._owed()}),
                           waiting={queue: len(goals) for queue, goals in self._queues.items()},
                           in_flight=set(self._in_flight), out_of_service=dict(self._out_of_service),
                           offline_cells=sorted(self._offline_cells), bowls_waiting=dict(self._full_bowls))

    def _record(self, goal: Goal, result: DeviceResult) -> DoseRecord:
        if not math.isfinite(result.measured_g):
            result = dataclasses.replace(
                result, error_code=errors.LOADCELL_FAULT, measured_g=0.0,
                error_msg=f"{result.device or goal.queue} reported {result.measured_g!r} g for {goal.dose_id} "
                          f"({result.error_msg or 'no error'}); what reached the bowl is unknown: check the bowl")
        # Timings only describe the dose: one the device could not give must not cost its record.
        result = dataclasses.replace(result, **{name: 0.0 for name in _TIMINGS
                                                if not math.isfinite(getattr(result, name))})
        within = (result.error_code == errors.OK
                  and abs(result.measured_g - goal.target_g) <= goal.tolerance_g + 1e-9)
        if result.cancelled:
            outcome = OUTCOME_CANCELLED
        elif result.error_code != errors.OK:
            outcome = OUTCOME_FAILED
        else:
            outcome = OUTCOME_OK if within else OUTCOME_OUT_OF_TOLERANCE
        container = self.formulary.container(goal.container)
        return DoseRecord(
            dose_id=goal.dose_id, prescription_id=goal.prescription_id,
            item_index=goal.item_index, packet_index=goal.packet_index, medicine=goal.medicine,
            container=goal.container, device=result.device, target_g=goal.target_g,
            measured_g=result.measured_g, tolerance_g=goal.tolerance_g, within_tolerance=within,
            outcome=outcome, true_g=self.truth.get(goal.dose_id),
            container_tag=result.container_tag, lot=container.lot, grasps=result.grasps,
            discharge_time_s=result.discharge_time_s, fine_from_s=result.fine_from_s,
            device_time_s=result.device_time_s,
            start=result.start, end=result.end, error_code=result.error_code,
            error_text=result.error_msg)

    def _account(self, goal: Goal, record: DoseRecord) -> None:
        """Stock, progress and the prescription's state after one recorded dose."""
        if record.measured_g > 0:
            left = self.formulary.decrement(goal.container, record.measured_g, goal.dose_id)
            container = self.formulary.container(goal.container)
            if container.low and self.on_stock_low is not None:
                self.on_stock_low(goal.container, left)
        if record.error_code == errors.EMPTY:
            self._found_empty(goal.container, goal.dose_id)
            if self.on_stock_low is not None:
                self.on_stock_low(goal.container, 0.0)
        order = self._orders.setdefault(goal.prescription_id, _Order(goal.prescription_id, 0))
        order.done += 1
        if record.outcome in (OUTCOME_FAILED, OUTCOME_CANCELLED, OUTCOME_OUT_OF_TOLERANCE):
            order.failed.append(_failure(record))
            if record.outcome != OUTCOME_OUT_OF_TOLERANCE:
                self._drop_remaining(goal)
        self._report(order)

    def _found_empty(self, container: str, dose_id: str) -> None:
        """The container is empty whatever the book said. The stock move is made even when the
        book says nothing is left: a restart replays this for the dose, and finding no move then
        would take a refill made since off the book."""
        self.formulary.decrement(container, self.formulary.stock(container), dose_id + "/empty")

    def _report(self, order: _Order) -> None:
        """Record and publish an order's progress, or its final state once nothing is owed."""
        update = self._progress(order)
        self.ledger.set_prescription_state(order.prescription_id, _LEDGER_STATE[update.state],
                                           self._why_failed(order) if update.state == FAILED else "")
        self.publish_status(update)

    @staticmethod
    def _why_failed(order: _Order) -> str:
        """Why an ended order failed: its cancellation, or its failed doses. The ledger keeps
        this; the status adds what to do with its bowl (packets), which does not stay true."""
        if order.cancelled:
            return f"{order.cancelled}; {order.done - len(order.failed)} of {order.total} doses dispensed"
        return "; ".join(f"{i}: {t}" for i, t in order.failed)

    def _progress(self, order: _Order) -> StatusUpdate:
        """An order's status once a dose of it is recorded: its progress, or its final state once
        nothing is owed."""
        finished = order.done >= order.total and not self._owes(order.prescription_id)
        if not finished and order.cancelled:
            return StatusUpdate(order.prescription_id, IN_PROGRESS, "CANCELLED",
                                f"{order.cancelled}; the doses its devices have begun finish first", "",
                                order.done, order.total, order.cell)
        if not finished:
            return StatusUpdate(order.prescription_id, IN_PROGRESS, done=order.done, total=order.total,
                                cell=order.cell)
        if order.cancelled or order.failed:
            reason = "; ".join(r for r in (self._why_failed(order), self._bowl_full(order)) if r)
            code, item = ("CANCELLED", "") if order.cancelled else ("DOSE_FAILED", order.failed[0][0])
            return StatusUpdate(order.prescription_id, FAILED, code, reason, item, order.done, order.total,
                                order.cell)
        return StatusUpdate(order.prescription_id, DONE, reason=self._bowl_full(order), done=order.done,
                            total=order.total, cell=order.cell)

    def exchange_bowl(self, cell: str, prescription_id: str, operator_id: str) -> str:
        """An operator has taken `prescription_id`'s bowl off `cell`'s lift and put a clean one
        in its place (a herb cell: its packets off the turntable, empty ones in their place): the
        cell's next prescription may begin. Raises ValueError, naming the prescription whose bowl
        (packets) waits, when that is not the one the cell waits to have taken."""
        what = self._receptacle(cell)
        s = "" if what == "packets" else "s"  # "the bowl holds", "the packets hold"
        if not operator_id.strip():
            raise ValueError(f"name the operator who took the {what} away (operator_id)")
        with self._lock, self._one_commit():
            waiting = self._full_bowls.get(cell)
            if waiting is None:
                held = ", ".join(f"{c}: {p}" for c, p in sorted(self._full_bowls.items())) or "none"
                raise ValueError(f"no {what} wait{s} to be taken off cell {cell!r} (waiting: {held})")
            if waiting != prescription_id:
                raise ValueError(f"the {what} on cell {cell!r} hold{s} {waiting!r}, not {prescription_id!r}: "
                                 f"check the label of the {what} taken away")
            if not self.ledger.bowl_exchanged(cell, prescription_id, operator_id):
                raise ValueError(f"the ledger has no {what} of {prescription_id!r} waiting on cell {cell!r}")
            self._full_bowls = self.ledger.bowls_waiting()
            self._pump()
            if what == "packets":
                return f"packets of {prescription_id} taken off cell {cell!r}; empty packets are on the turntable"
            return f"bowl of {prescription_id} taken off cell {cell!r}; a clean bowl is on the lift"

    def bowls_waiting(self) -> dict[str, str]:
        with self._lock:
            return dict(self._full_bowls)

    def _bowl_full(self, order: _Order) -> str:
        """An order has ended: its bowl (packets), if a dose of it went to a cell, waits to be
        taken away. What to tell the operator ("" if nothing)."""
        if not self.confirm_bowl_exchange:
            return ""
        cell = self.ledger.bowl_ready(order.prescription_id)
        if cell is None:
            return ""  # nothing of it went to a device: the cell's bowl (packets) is as it was
        self._full_bowls.setdefault(cell, order.prescription_id)
        confirm = f"confirm (exchange_bowl {cell} {order.prescription_id})"
        if self._cell_kind.get(cell) == "raw_herbs":
            return (f"{READY['raw_herbs']}: take its packets off the turntable of cell {cell!r}, put empty "
                    f"ones in their place and {confirm}")
        return f"{READY['granules']}: take it off the lift of cell {cell!r}, put a clean one in its place and {confirm}"

    def _tell(self, pid: str, what: tuple, update: StatusUpdate) -> None:
        """Publish what a prescription waits for, or that its dispensing has begun, once: the
        pump finds the same state again on every answer."""
        if self._told.get(pid) != what:
            self._told[pid] = what
            self.publish_status(update)

    def _tell_queued(self, pid: str, cell: str, first: str, place: int) -> None:
        """It waits on the cell behind `place` prescriptions, `first` of them being dispensed:
        said after what its acceptance said (its warnings, or why it moved), which stays."""
        if self._told.get(pid) == ("queued", first, place):
            return  # no ledger reads on every pump
        what = self._receptacle(cell)
        more = f" and {place - 1} more" if place > 1 else ""
        queued = (f"queued on cell {cell!r} behind {first}{more}: its {what} "
                  f"{'take' if what == 'packets' else 'takes'} one prescription at a time")
        dose_id = next(g.dose_id for g in self._owed() if g.prescription_id == pid)
        told = self._as_accepted(self._orders[pid], dose_id)
        told.reason = "; ".join(r for r in (told.reason, queued) if r)
        self._tell(pid, ("queued", first, place), told)

    def _tell_dispensing(self, goal: Goal) -> None:
        """Its first dose has gone to a device (again, after a restart): IN_PROGRESS from then on,
        not only from its first dose recorded, since an ACCEPTED that said it waits would stand
        until then."""
        order = self._orders[goal.prescription_id]
        if order.done == 0:
            self._tell(goal.prescription_id, ("dispensing",), StatusUpdate(
                goal.prescription_id, IN_PROGRESS, done=0, total=order.total, cell=goal.cell))

    def _tell_bowl_wait(self, goal: Goal) -> None:
        """It waits for the bowl (packets) of the prescription that `item` names to be taken away."""
        order = self._orders[goal.prescription_id]
        waiting = self._full_bowls[goal.cell]
        confirm = f"(exchange_bowl {goal.cell} {waiting})"
        if goal.kind == "raw_herbs":
            why = (f"waits for the packets of {waiting} to be taken off the turntable of cell {goal.cell!r} and "
                   f"empty ones put in their place {confirm}")
        else:
            why = (f"waits for the bowl of {waiting} to be taken off cell {goal.cell!r} and a clean one put "
                   f"on the lift {confirm}")
        self._tell(goal.prescription_id, ("bowl", waiting), StatusUpdate(
            goal.prescription_id, ACCEPTED, WAITING_FOR[goal.kind], why, waiting, order.done, order.total, goal.cell))

    def _drop_remaining(self, failed: Goal) -> None:
        """A failed dose stops the rest of its item (same medicine, same container): later
        spoonfuls or packets of it would repeat the failure. They are recorded as failed."""
        queue = self._queues.get(failed.queue, deque())
        for goal in [g for g in queue if g.prescription_id == failed.prescription_id
                     and g.item_index == failed.item_index]:
            queue.remove(goal)
            self.ledger.dispatch(goal.dose_id)
            record = self._record(goal, DeviceResult(
                errors.CANCELLED, f"not dispensed: an earlier dose of this item failed ({failed.dose_id})",
                device=""))
            record.outcome = OUTCOME_FAILED
            if self.ledger.record(record):
                self.publish_record(record)
                self._orders[goal.prescription_id].done += 1

    def _owes(self, prescription_id: str) -> bool:
        return any(g.prescription_id == prescription_id for g in self._owed())


_TIMINGS = ("discharge_time_s", "fine_from_s", "device_time_s", "start", "end")


def _ago(seconds: float) -> str:
    minutes = max(0, round(seconds / 60))
    return f"{minutes} min" if minutes < 120 else f"{minutes / 60:.1f} h"


def _failure(record: DoseRecord) -> tuple[str, str]:
    """(item, why) of a dose that failed or missed its tolerance, for the order's reason."""
    return record.medicine, record.error_text or (
        f"{record.measured_g:.2f} g outside {record.target_g:.2f} ± {record.tolerance_g:.2f} g")


def _dropped(record: DoseRecord) -> bool:
    """A dose _drop_remaining recorded as failed after an earlier dose of its item failed: the one
    record with the error CANCELLED whose outcome is not OUTCOME_CANCELLED (a device that cancels
    answers with both: device_result, _record)."""
    return record.error_code == errors.CANCELLED and record.outcome == OUTCOME_FAILED


def _outcome_unknown(goal: Goal, reason: str) -> DeviceResult:
    return DeviceResult(errors.DISCONNECTED, f"{reason}; whether {goal.dose_id} reached the bowl is "
                        "unknown, so it is not dispensed again: check the bowl", device=f"/{goal.queue}")
