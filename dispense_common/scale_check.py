"""A load cell checked against a certified test weight, as a pharmacy checks its balances, and
adjusted to it when it is off (its span set again).

USP <41> (Balances): a balance is accurate enough when it reads a test weight of 5 % to 100 % of
its capacity within 0.10 % of the weight's value. No reading is finer than the cell's display
step, so the tolerance is never below one step. USP <1251> (Weighing on an analytical balance)
has a balance's performance checked at intervals its user sets, from the risk of its use: a
device may be given one (`due`), after which it serves only with a recent passing check.
"""
import dataclasses
import json
import os
import pathlib
import time
from typing import Callable

from dispense_common.times import minute

ACCURACY_FRACTION = 0.001  # USP <41>: within 0.10 % of the test weight
MIN_CAPACITY_FRACTION = 0.05  # USP <41>: a test weight of at least 5 % of the capacity


@dataclasses.dataclass(frozen=True)
class ScaleCheck:
    reference_g: float  # the test weight's certified value
    reading_g: float  # what the cell read for it (after the adjustment, when one was made)
    tolerance_g: float
    operator_id: str
    adjusted_from_g: float | None = None  # the reading before the span was set again
    time: float = 0.0
    request_id: str = ""  # the operator's request, single-use when signed

    @property
    def passed(self) -> bool:
        return abs(self.reading_g - self.reference_g) <= self.tolerance_g + 1e-9

    def text(self) -> str:
        adjusted = (f"adjusted from {self.adjusted_from_g:.2f} g, now " if self.adjusted_from_g is not None
                    else "")
        return (f"test weight {self.reference_g:.2f} g read {adjusted}{self.reading_g:.2f} g "
                f"(within {self.tolerance_g:.2f} g): {'passed' if self.passed else 'FAILED'}")


def due(last: ScaleCheck | None, interval_h: float, now: float) -> str:
    """Why a check is due now under a schedule of one passing check every `interval_h` hours
    (0: no schedule), "" when none is. A failed last check is not "due": it is a fault of its own
    until a check passes."""
    if interval_h <= 0 or (last is not None and not last.passed):
        return ""
    if last is None:
        return f"no scale check on record, and one is due every {interval_h:g} h"
    if now - last.time <= interval_h * 3600.0:
        return ""
    return (f"the last scale check passed on {minute(last.time)}, "
            f"over {interval_h:g} h ago, and one is due every {interval_h:g} h")


def tolerance_g(reference_g: float, resolution_g: float) -> float:
    return max(ACCURACY_FRACTION * reference_g, resolution_g)


def run(weigh: Callable[[], float], set_span: Callable[[float], None], reference_g: float, adjust: bool,
        capacity_g: float, resolution_g: float, operator_id: str, clock: Callable[[], float] = time.time,
        request_id: str = "") -> ScaleCheck:
    """Check (and with `adjust`, first set the span to) the test weight now on the cell.
    `weigh()` is the settled reading of the empty-tared cell, `set_span(g)` sets the controller's
    span so that the load on it reads g. Raises ValueError for a test weight USP <41> does not take."""
    if not operator_id.strip():
        raise ValueError("a scale check names its operator")
    low = MIN_CAPACITY_FRACTION * capacity_g
    if not low <= reference_g <= capacity_g:
        raise ValueError(f"a test weight of {reference_g:g} g: take one of {low:g} to {capacity_g:g} g "
                         "(USP <41>: 5-100 % of the load cell's capacity)")
    tolerance = tolerance_g(reference_g, resolution_g)
    before = None
    if adjust:
        before = weigh()
        set_span(reference_g)
    return ScaleCheck(reference_g, weigh(), tolerance, operator_id, before, clock(), request_id)


class CheckLog:
    """The device's scale checks, one JSON line each, kept beside its dose journal."""

    def __init__(self, path: pathlib.Path):
        self.path = pathlib.Path(path)

    def add(self, check: ScaleCheck) -> None:
        line = json.dumps(dict(dataclasses.asdict(check), passed=check.passed), sort_keys=True)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(line + "\n")
            f.flush()
            os.fsync(f.fileno())

    def checks(self) -> list[ScaleCheck]:
        if not self.path.exists():
            return []
        out = []
        for line in self.path.read_text(encoding="utf-8").splitlines():
            if line.strip():
                fields = json.loads(line)
                fields.pop("passed", None)
                out.append(ScaleCheck(**fields))
        return out

    def last(self) -> ScaleCheck | None:
        checks = self.checks()
        return checks[-1] if checks else None

    def knows_request(self, request_id: str) -> bool:
        return any(c.request_id == request_id for c in self.checks())
