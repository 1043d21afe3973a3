"""The lifting platform's schedule and the mixing bowl's contents. Pure: no ROS.

Shelves ask for the bowl when their spoon is full; the lift serves them in the order they ask,
which is the order their weighing finished (powder paper §2.2.3: "on the basis of the
completion of the weighing procedure at different shelves"). After arriving it holds until
the shelf says it has poured, or until hold_timeout_s passes and the shelf's platform is seen
retracted: a shelf that went quiet with its platform out over the bowl keeps the lift, since
driving on would run the bowl into the platform. One bowl per prescription.
"""
import dataclasses
import threading
import time
from collections import deque
from typing import Callable

from dispense_common.contents import Contents


@dataclasses.dataclass
class Bowl(Contents):
    bowl_id: str = ""
    prescription_id: str = ""


class LiftSchedule:
    """platform_in(shelf) says whether that shelf's platform is known to be retracted."""

    def __init__(self, platform_in: Callable[[int], bool], hold_timeout_s: float = 120.0,
                 clock=time.monotonic):
        self.platform_in = platform_in
        self.hold_timeout_s = hold_timeout_s
        self.clock = clock
        self._cv = threading.Condition()
        self._waiting: deque = deque()
        self._held_by: int | None = None
        self._held_since = 0.0
        self._arrived = False  # the holder's hold runs only once the lift is there
        self.bowl: Bowl | None = None
        self._bowls = 0

    def wait_turn(self, shelf: int, prescription_id: str, cancelled=lambda: False,
                  blocked: Callable[[int], None] = lambda holder: None) -> int:
        """Block until the lift is free and this request is first in line; returns the number of
        requests that were ahead of it. Raises TimeoutError never; returns -1 when cancelled.
        blocked(holder) is called once if a hold past its time keeps the lift because the
        holder's platform is not seen retracted."""
        ticket = object()
        told = False
        with self._cv:
            ahead = len(self._waiting) + (self._held_by is not None)
            self._waiting.append(ticket)
            while self._waiting[0] is not ticket or self._held_by is not None:
                if cancelled():
                    self._waiting.remove(ticket)
                    self._cv.notify_all()
                    return -1
                holder = self._held_by
                if holder is not None and self._arrived and self.clock() - self._held_since > self.hold_timeout_s:
                    if self.platform_in(holder):
                        self._held_by = None  # the shelf never released: do not block the others
                    elif not told:
                        told = True
                        blocked(holder)
                self._cv.wait(0.05)
            self._waiting.popleft()
            self._held_by = shelf
            self._arrived = False
            if self.bowl is None or self.bowl.prescription_id not in ("", prescription_id):
                self._new_bowl()
            self.bowl.prescription_id = prescription_id  # a clean bowl is the next prescription's
            return ahead

    def exchanged(self, prescription_id: str) -> bool:
        """An operator took `prescription_id`'s bowl off and put a clean one on (the master's
        word): False if the bowl on the lift is not that prescription's."""
        with self._cv:
            if self.bowl is None or self.bowl.prescription_id != prescription_id or not prescription_id:
                return False
            self._new_bowl()
            return True

    def state(self) -> dict:
        """The bowl for the lift's state file (restore)."""
        with self._cv:
            return {"bowls": self._bowls, "bowl": self.bowl.to_dict() if self.bowl else None}

    def restore(self, state: dict) -> None:
        """The bowl on the lift as state() gave it before a restart; ValueError for anything else."""
        try:
            bowls, bowl = int(state["bowls"]), state["bowl"]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a lift's bowl: {state!r}") from exc
        bowl = None if bowl is None else Bowl.from_dict(bowl)
        with self._cv:
            self._bowls, self.bowl = bowls, bowl

    def _new_bowl(self) -> None:
        self._bowls += 1
        self.bowl = Bowl(bowl_id=f"bowl_{self._bowls}")

    def arrived(self, shelf: int) -> None:
        """The lift is at the shelf that holds it: its hold runs from now, not from its turn, so
        a long way there (a stall, homing again) neither cuts short the time the shelf has to pour
        nor hands the lift to another shelf while it is still on its way."""
        with self._cv:
            if self._held_by == shelf:
                self._held_since = self.clock()
                self._arrived = True

    def abandon(self, shelf: int) -> None:
        """The move to the shelf failed: give the lift to the next in line."""
        with self._cv:
            if self._held_by == shelf:
                self._held_by = None
                self._cv.notify_all()

    def release(self, shelf: int, dose_id: str, medicine: str, grams: float) -> bool:
        with self._cv:
            if self._held_by != shelf:
                return False
            if grams > 0 and self.bowl is not None:
                self.bowl.add(dose_id, medicine, grams)
            self._held_by = None
            self._cv.notify_all()
            return True

    @property
    def held_by(self) -> int | None:
        return self._held_by

    def queue_length(self) -> int:
        with self._cv:
            return len(self._waiting)
