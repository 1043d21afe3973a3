"""What `dispense watch` and `dispense submit --watch` show: the cell's progress as text. Pure.

A `Board` keeps the latest word on each prescription (/prescription_status), each device (its
action feedback) and the last few dose records; `rows()` turns it into lines. A `Screen` puts
them on the terminal in one of two ways:
  - redraw: on a terminal that understands cursor control, the whole board is redrawn in place;
  - lines: on a dumb terminal, or when stdout is a pipe or a file, a row is printed again only
    when it changes in a way worth a log line (a new state, dose count or phase; not every gram
    of a discharge), so the output stays a readable log of the run.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from master_node.safety import DUPLICATE_PRESCRIPTION

# dispense_msgs/msg/PrescriptionStatus constants, in value order.
STATE_NAMES = ("QUEUED", "ACCEPTED", "REJECTED", "IN_PROGRESS", "DONE", "FAILED")
TERMINAL_STATES = frozenset({"DONE", "REJECTED", "FAILED"})
# dispense_msgs/msg/DoseRecord OUTCOME_* constants, in value order.
OUTCOME_NAMES = ("OK", "OUT OF TOLERANCE", "FAILED", "CANCELLED")


def outcome_name(outcome: int) -> str:
    return OUTCOME_NAMES[outcome] if 0 <= outcome < len(OUTCOME_NAMES) else str(outcome)


NAME_WIDTH = 14
STATE_WIDTH = 18  # a prescription's state or a device's phase, so that the bars line up
BAR_WIDTH = 24
# Cursor home, then erase the screen (ECMA-48 CUP and ED): the redraw needs nothing else.
CLEAR = "\x1b[H\x1b[2J"


def about_a_copy(status) -> bool:
    """Whether a PrescriptionStatus answers a copy of a prescription, not the prescription. The
    master answers a copy of one it already has (a resend, a second submit) with REJECTED and
    this code under the same id; its state is the order's, which the answer must not replace."""
    return status.code == DUPLICATE_PRESCRIPTION


def reason_text(status) -> str:
    """A prescription status's code and reason as one line ("UNKNOWN_MEDICINE: Astragalus is not
    in the formulary"); either may be empty."""
    return ": ".join(s for s in (status.code, status.reason) if s)


def device_of(path: str) -> str:
    """A device as dose records and topics name it, by its whole namespace: a pharmacy's second
    cell has a shelf_1 too ('/powder_2/shelf_1' -> 'powder_2/shelf_1', '/shelf_1' -> 'shelf_1')."""
    return path.strip("/")


def state_name(state: int) -> str:
    return STATE_NAMES[state] if 0 <= state < len(STATE_NAMES) else f"STATE_{state}"


def is_final(status) -> bool:
    """Whether this is its prescription's final status (a copy's refusal is not)."""
    return state_name(status.state) in TERMINAL_STATES and not about_a_copy(status)


def has_ended(status, records_seen: int) -> bool:
    """Whether a prescription whose status this is has ended, seen whole by a client that has
    `records_seen` of its dose records: they come on another topic, which DDS does not order
    against the statuses, so the final status may come before the last records it counts."""
    return is_final(status) and records_seen >= status.done


def bar(fraction: float | None, width: int = BAR_WIDTH) -> str:
    """`[#######.......]` for a fraction in [0, 1]; a blank bar when there is no fraction."""
    if fraction is None:
        return "[" + " " * width + "]"
    filled = round(min(max(fraction, 0.0), 1.0) * width)
    return "[" + "#" * filled + "." * (width - filled) + "]"


@dataclass(frozen=True)
class Row:
    """One line of the board. `milestone` is what must change for the line mode to print it again."""

    key: str
    text: str
    milestone: tuple


@dataclass
class _Prescription:
    state: str
    done: int
    total: int
    code: str = ""
    reason: str = ""
    item: str = ""


@dataclass
class _Device:
    phase: str
    amount: float | None
    target: float | None
    unit: str
    grasps: int | None


class Board:
    """The latest progress of the cell; `prescription_id` narrows it to one prescription
    (devices are always shown: their feedback does not say whose dose it is)."""

    def __init__(self, prescription_id: str | None = None, records: int = 5, prescriptions: int = 8):
        self.prescription_id = prescription_id
        self._prescriptions: dict[str, _Prescription] = {}
        self._devices: dict[str, _Device] = {}
        self._records: deque = deque(maxlen=records)
        self._seen_doses: set[str] = set()  # latched records come again on every reconnect
        self._max_prescriptions = prescriptions

    def prescription(self, pid: str, state: str, done: int, total: int, code: str = "",
                     reason: str = "", item: str = "") -> None:
        if self.prescription_id is not None and pid != self.prescription_id:
            return
        self._prescriptions.pop(pid, None)  # re-inserted last: the most recently updated shows last
        self._prescriptions[pid] = _Prescription(state, done, total, code, reason, item)

    def device(self, name: str, phase: str, amount: float | None = None, target: float | None = None,
               unit: str = "g", grasps: int | None = None) -> None:
        self._devices[name] = _Device(phase, amount, target, unit, grasps)

    def dose(self, dose_id: str, prescription_id: str, medicine: str, target_g: float, measured_g: float,
             tolerance_g: float, outcome: int, device: str, error_text: str = "") -> None:
        if dose_id in self._seen_doses or (self.prescription_id is not None
                                           and prescription_id != self.prescription_id):
            return
        self._seen_doses.add(dose_id)
        outcome_text = outcome_name(outcome)
        if error_text and outcome_text != "OK":
            outcome_text += f" ({error_text})"
        text = (f"  {dose_id}  {medicine}  {measured_g:.2f} g of {target_g:.2f} ±{tolerance_g:.2f}  "
                f"{outcome_text}  {device}")
        self._records.append(Row(f"dose {dose_id}", text, (dose_id,)))

    def state_of(self, pid: str) -> str | None:
        p = self._prescriptions.get(pid)
        return p.state if p else None

    def reason_of(self, pid: str) -> str:
        p = self._prescriptions.get(pid)
        return reason_text(p) if p is not None else ""

    def summary(self, pid: str) -> str:
        p = self._prescriptions.get(pid)
        return f"{pid}: unknown to the master" if p is None else f"{pid}: {p.state}, {p.done}/{p.total} doses"

    def rows(self) -> list[Row]:
        rows = []
        shown = list(self._prescriptions.items())[-self._max_prescriptions:]
        if not shown and self.prescription_id is not None:
            rows.append(Row(f"rx {self.prescription_id}",
                            f"{self.prescription_id:<{NAME_WIDTH}} waiting for the master's status", ("waiting",)))
        for pid, p in shown:
            fraction = p.done / p.total if p.total else None
            text = f"{pid:<{NAME_WIDTH}} {p.state:<{STATE_WIDTH}} {bar(fraction)} {p.done}/{p.total} doses"
            why = reason_text(p)
            if why:
                text += f"  {why}" + (f" [{p.item}]" if p.item else "")
            # What it waits for is a milestone too: a log then shows its place in the queue move up.
            rows.append(Row(f"rx {pid}", text, (p.state, p.done, p.total, p.code, p.reason)))
        for name, d in sorted(self._devices.items()):
            fraction = d.amount / d.target if d.amount is not None and d.target else None
            text = f"{name:<{NAME_WIDTH}} {d.phase:<{STATE_WIDTH}} {bar(fraction)}"
            if d.amount is not None:
                text += f" {d.amount:.2f}" + (f"/{d.target:.2f}" if d.target is not None else "") + f" {d.unit}"
            if d.grasps is not None:
                text += f"  grasps {d.grasps}"
            rows.append(Row(f"device {name}", text, (d.phase,)))
        if self._records:
            rows.append(Row("records", "latest doses:", ()))
            rows.extend(self._records)
        return rows


def can_redraw(stream, environ) -> bool:
    """Whether the output can be redrawn in place: a terminal, and not TERM=dumb (or unset)."""
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty()) and environ.get("TERM", "dumb") not in ("", "dumb")


class Screen:
    def __init__(self, stream, redraw: bool):
        self.stream = stream
        self.redraw = redraw
        self._printed: dict[str, tuple] = {}

    def show(self, rows: list[Row], title: str = "") -> None:
        if self.redraw:
            lines = ([title] if title else []) + [r.text for r in rows]
            self.stream.write(CLEAR + "\n".join(lines) + "\n")
        else:
            for r in rows:
                if not r.milestone or self._printed.get(r.key) == r.milestone:
                    continue
                self._printed[r.key] = r.milestone
                self.stream.write(r.text.strip() + "\n")
        self.stream.flush()


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    """Rows of text as aligned columns under a header and a rule."""
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths)).rstrip(),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    return lines
