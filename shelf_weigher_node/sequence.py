"""One spoonful, start to finish, over the shelf weigher driver. Pure: no ROS.

The steps follow the powder paper's system flow (Fig. 31) and guide positioning control
(Fig. 24): the guide moves to the gallipot and both the limit switch and the step count must
agree; a stall (steps done, no switch) homes the guide and retries once, then fails; an
overshoot (switch before the planned steps) is recorded, since the position is still right.
A guide that lost its home in an earlier failure is homed before it moves again.

The spoon must be empty before a dose starts and after it is poured: powder left in it by a
failed dose (or by a host that died mid-dose) would otherwise go into the next bowl unweighed,
and an empty spoon that does not read zero means the load cell drifted while it weighed.

Every step checks the cancel flag before it starts; a cancelled goal leaves the platform
retracted and the guide in front of the lift, with any powder still in the spoon reported.
A dose_id that has already finished is answered from memory, never dispensed twice.
"""
import dataclasses
import math
import threading
from typing import Callable

from dispense_common import errors
from dispense_common.errors import DeviceError
from dispense_common.journal import is_dose_id
from dispense_common.logs import log_at
from shelf_weigher_node import motion
from shelf_weigher_node.discharge import PAPER_RATE_HZ, CoarseFine, ConstantSpeed, InflightLearner
from shelf_weigher_node.learner_file import LearnerFile

# Mirrors dispense_msgs/action/DispenseFromGallipot.action.
PHASE_MOVING, PHASE_CHECKING_TAG, PHASE_EXTENDING, PHASE_DISCHARGING, PHASE_RETRACTING, \
    PHASE_RETURNING, PHASE_WAITING_FOR_LIFT, PHASE_POURING, PHASE_HOMING = range(9)
PHASE_NAMES = ["moving", "checking tag", "extending", "discharging", "retracting", "returning",
               "waiting for lift", "pouring", "homing"]
DEVICE_FAULT, LIFT_UNAVAILABLE, OUT_OF_TOLERANCE, INVALID_GOAL, OUTCOME_UNKNOWN = 50, 51, 52, 53, 55

LIFT_SLOT = 0  # position A, in front of the lifting platform (powder paper Table 2)
# Below this a spoon reading is load-cell noise, not powder (five times the 0.01 g resolution of
# powder paper §2.2.2).
SPOON_EMPTY_G = 0.05
# An empty spoon reads zero within this. Assumption: about 5 sigma of one reading's noise
# (HX711 datasheet: 90 nV rms at 80 SPS, 0.021 g on a 1 mV/V, 1 kg cell at 4.3 V) and half
# the powder paper's ±0.2 g dose tolerance (§1), so neither noise nor a harmless residue
# trips it.
EMPTY_SPOON_BAND_G = 0.1
LOAD_CELL_RESOLUTION_G = 0.01  # the spoon's load cell display step (powder paper §2.2.2)


class SequenceError(Exception):
    def __init__(self, code: int, text: str):
        super().__init__(text)
        self.code = code
        self.text = text


@dataclasses.dataclass(frozen=True)
class DispenseRequest:
    dose_id: str
    prescription_id: str
    medicine: str
    medicine_code: str
    slot: int
    expected_tag: str
    target_g: float
    tolerance_g: float
    controller: str = "ours"  # ours | paper
    profile: str = "scurve"


@dataclasses.dataclass
class DispenseOutcome:
    error_code: int = 0
    error_msg: str = ""
    measured_g: float = 0.0
    discharge_time_s: float = 0.0
    fine_from_s: float = 0.0  # the controller's last coarse-to-fine switch, seconds into the discharge
    device_time_s: float = 0.0  # simulated or real controller seconds, summed over the steps
    container_tag: str = ""
    overshoot: bool = False
    retries: int = 0
    poured: bool = False
    platform_in: bool = True  # False: the platform may still be out (making safe failed)


class DispenseSequence:
    def __init__(self, driver, shelf: int, slots: int, bring_bowl: Callable, release_bowl: Callable,
                 learner_file: LearnerFile | None = None, log=None, move_timeout_s: float = 60.0,
                 journal=None, spoon=None, finished: dict[str, DispenseOutcome] | None = None,
                 resolution_g: float = LOAD_CELL_RESOLUTION_G):
        self.driver = driver
        self.shelf = shelf
        self.slots = slots
        self.bring_bowl = bring_bowl
        self.release_bowl = release_bowl
        # The learner kept on disk (learner_file), or, without one, a fresh learner in memory.
        self.learner_file = learner_file
        self.learner = learner_file.learner if learner_file is not None else InflightLearner()
        self.log = log
        self.move_timeout_s = move_timeout_s
        self.journal = journal  # dispense_common.journal.DoseJournal, or None: memory only
        self.spoon = spoon  # shelf_weigher_node.spoon.SpoonWatch (the resting spoon's zero), or None
        # The outcome of each dose this node finished, by dose id; the node passes its own, so
        # that it outlives a re-activation, which builds a new sequence.
        self.finished = {} if finished is None else finished
        self.resolution_g = resolution_g  # a goal's tolerance finer than this, no weighing can check
        self.last_summary = ""
        self.weight_stable = True

    def home(self) -> float:
        """Home the guide and the platform. A controller still busy with, or stopped in, the
        work of a host that died (this node restarting) is stopped and reset first. A stall
        is retried once, as a stall on the way to a gallipot is; so is a stuck home switch,
        which is what a carriage jammed on the switch looks like."""
        state = self.driver.status().state
        if state == "busy":
            self.driver.estop()
        if state in ("busy", "estop"):
            self.driver.reset()
        try:
            return self.driver.home().t
        except DeviceError as exc:
            if exc.code not in (errors.STALL, errors.LIMIT_SWITCH_FAULT):
                raise
            if self.log is not None:
                self.log.warning(f"shelf {self.shelf}: homing failed ({exc}); homing again")
            return self.driver.home().t

    # -- the sequence -------------------------------------------------------------------
    def answered_before(self, req: DispenseRequest) -> DispenseOutcome | None:
        """The outcome of a dose id this shelf has begun already (a goal sent again), None for
        a new one. Moves nothing, so it holds even while the shelf could not start a dose."""
        if req.dose_id in self.finished:
            # Whether the platform is in was said when the dose ended (and raised then), and the
            # shelf may have been homed since.
            return dataclasses.replace(self.finished[req.dose_id], platform_in=True)
        if self.journal is not None and req.dose_id in self.journal:
            return DispenseOutcome(OUTCOME_UNKNOWN, f"{req.dose_id} was started before shelf "
                                   f"{self.shelf}'s node restarted; whether it reached the bowl is "
                                   "unknown, so it is not dispensed again: check the bowl")
        return None

    def run(self, req: DispenseRequest, feedback: Callable[[int, str, float], None],
            cancel: threading.Event) -> DispenseOutcome:
        before = self.answered_before(req)
        if before is not None:
            return before
        out = DispenseOutcome()
        step = _Steps(self, req, out, feedback, cancel)
        try:
            step.validate()
            if self.journal is not None:
                self.journal.start(req.dose_id)
            step.check_spoon_empty()
            step.move_to_gallipot()
            step.check_tag()
            step.extend()
            step.discharge()
            step.retract_and_return()
            step.pour()
            step.check_zero_after_pour()
        except SequenceError as exc:
            out.error_code, out.error_msg = exc.code, exc.text
        except DeviceError as exc:
            out.error_code = exc.code if exc.code < 50 else DEVICE_FAULT
            out.error_msg = f"shelf {self.shelf}, {PHASE_NAMES[step.phase]}: {exc}"
        except Exception as exc:  # a defect of ours, not the device's: still make it safe and answer
            out.error_code = DEVICE_FAULT
            out.error_msg = f"shelf {self.shelf}, {PHASE_NAMES[step.phase]}: internal error {exc!r}"
            if self.log is not None:
                self.log.error(out.error_msg)
        if out.error_code:
            out.platform_in = step.make_safe()
            if not out.platform_in:
                # The lift stays with this shelf, so that it does not drive the bowl into the
                # platform; its own check of the platform state (shelf_N/platform) keeps it there too.
                out.error_msg += (f"; the platform of shelf {self.shelf} may still be out"
                                  + (", over the lift, which stays here" if step.holding_bowl else "")
                                  + f": home shelf {self.shelf} (deactivate and activate it) once it is clear")
            elif step.give_back_bowl() is False and out.poured:
                out.error_code, out.error_msg = OUTCOME_UNKNOWN, out.error_msg + "; " + step.lapsed()
        self.finished[req.dose_id] = out
        self.last_summary = (f"{req.dose_id}: {out.measured_g:.2f} g of {req.target_g:.2f} g"
                             + (f", error {out.error_code} {out.error_msg}" if out.error_code else ""))
        return out


class _Steps:
    """The state of one run of the sequence; each method is one phase."""

    def __init__(self, seq: DispenseSequence, req: DispenseRequest, out: DispenseOutcome,
                 feedback, cancel: threading.Event):
        self.seq, self.req, self.out = seq, req, out
        self.driver = seq.driver
        self.feedback, self.cancel = feedback, cancel
        self.phase = PHASE_MOVING
        self.extended = False
        self.grams = 0.0
        self.holding_bowl = False

    def enter(self, phase: int) -> None:
        self.phase = phase
        self.feedback(phase, PHASE_NAMES[phase], self.grams)
        if self.cancel.is_set():
            raise SequenceError(errors.CANCELLED, f"cancelled before {PHASE_NAMES[phase]}")

    def took(self, seconds: float) -> None:
        self.out.device_time_s += seconds

    def validate(self) -> None:
        r = self.req
        if not is_dose_id(r.dose_id):
            raise SequenceError(INVALID_GOAL, f"dose id {r.dose_id!r} is not one non-empty line")
        if not 1 <= r.slot <= self.seq.slots:
            raise SequenceError(INVALID_GOAL, f"slot {r.slot} is not on shelf {self.seq.shelf} "
                                              f"(1..{self.seq.slots})")
        if not (math.isfinite(r.target_g) and r.target_g > 0):
            raise SequenceError(INVALID_GOAL, f"target {r.target_g!r} g is not a positive weight")
        if not (math.isfinite(r.tolerance_g) and r.tolerance_g >= self.seq.resolution_g):
            raise SequenceError(INVALID_GOAL, f"tolerance {r.tolerance_g!r} g is finer than the spoon's load cell "
                                              f"reads ({self.seq.resolution_g:g} g)")
        if r.controller not in ("ours", "paper"):
            raise SequenceError(INVALID_GOAL, f"controller {r.controller!r}: use ours or paper")
        if r.profile not in motion.PROFILES:
            raise SequenceError(INVALID_GOAL, f"profile {r.profile!r}: use {' or '.join(motion.PROFILES)}")

    def move(self, slot: int) -> None:
        """Move the guide; a stall, or a guide that lost its home in an earlier failure, homes
        and retries once (powder paper Fig. 24)."""
        for attempt in (0, 1):
            try:
                result = self.driver.move_to(slot, self.req.profile, cancel=self.cancel,
                                             timeout_s=self.seq.move_timeout_s)
            except DeviceError as exc:
                if exc.code not in (errors.STALL, errors.NOT_HOMED) or attempt == 1:
                    raise
                why = "stall" if exc.code == errors.STALL else "guide not homed"
                self._log("warning", f"shelf {self.seq.shelf}: {why} moving to slot {slot}; homing and retrying")
                self.out.retries += 1
                self.rehome(exc, slot)
                continue
            self.took(result.t)
            if result.overshoot:
                self.out.overshoot = True
                self._log("warning", f"shelf {self.seq.shelf}: overshoot at slot {slot} "
                                     f"({result.steps} of {result.expected} steps); position confirmed by switch")
            return

    def rehome(self, cause: DeviceError, slot: int) -> None:
        resumed = self.phase  # moving to a gallipot or returning to the lift
        self.enter(PHASE_HOMING)
        try:
            self.took(self.driver.home(cancel=self.cancel).t)
        except DeviceError as exc:
            # A carriage jammed on the home switch cannot leave it, which the controller
            # reads as a stuck switch: after a stall, that is the same jam.
            if cause.code == errors.STALL and exc.code in (errors.STALL, errors.LIMIT_SWITCH_FAULT):
                raise SequenceError(errors.STALL, f"shelf {self.seq.shelf}: the guide stalled moving to "
                                                  f"slot {slot} and homing failed too ({exc})") from exc
            raise
        self.enter(resumed)

    def check_spoon_empty(self) -> None:
        grams = self.driver.status().grams - (self.seq.spoon.zero_g if self.seq.spoon is not None else 0.0)
        if abs(grams) > EMPTY_SPOON_BAND_G:
            raise SequenceError(DEVICE_FAULT, f"shelf {self.seq.shelf}: the spoon should be empty but the load "
                                              f"cell reads {grams:+.2f} g off its zero (powder left by an earlier "
                                              "dose, a scale check's test weight, or load-cell drift); empty the "
                                              "spoon and check the load cell")

    def check_zero_after_pour(self) -> None:
        grams = self.driver.status().grams
        if abs(grams) > EMPTY_SPOON_BAND_G:
            raise SequenceError(errors.LOADCELL_FAULT, f"shelf {self.seq.shelf}: after pouring, the empty spoon "
                                                       f"reads {grams:+.2f} g: the load cell drifted, so the "
                                                       f"{self.out.measured_g:.2f} g weighed may be off by as much")

    def move_to_gallipot(self) -> None:
        self.enter(PHASE_MOVING)
        self.move(self.req.slot)

    def check_tag(self) -> None:
        self.enter(PHASE_CHECKING_TAG)
        found = self.driver.read_tag()
        self.out.container_tag = found
        if self.req.expected_tag and found != self.req.expected_tag:
            raise SequenceError(errors.TAG_MISMATCH,
                                f"shelf {self.seq.shelf} slot {self.req.slot}: expected gallipot tag "
                                f"{self.req.expected_tag!r} ({self.req.medicine}), found {found!r}")

    def extend(self) -> None:
        self.enter(PHASE_EXTENDING)
        self.extended = True
        self.took(self.driver.extend(cancel=self.cancel).t)
        self.took(self.driver.tare(cancel=self.cancel).t)
        if self.seq.spoon is not None:
            self.seq.spoon.tared()

    def discharge(self) -> None:
        self.enter(PHASE_DISCHARGING)
        code = self.req.medicine_code
        if self.req.controller == "paper":
            mode, params = ConstantSpeed.name, {"rate_hz": PAPER_RATE_HZ}
        else:
            mode, params = CoarseFine.name, self.seq.learner.params(code)

        def on_event(event):
            if event.name == "W":
                self.grams = float(event.fields.get("grams", self.grams))
                self.seq.weight_stable = event.fields.get("stable") == "1"
                self.feedback(PHASE_DISCHARGING, PHASE_NAMES[PHASE_DISCHARGING], self.grams)

        try:
            result = self.driver.dose(self.req.target_g, mode, self.req.dose_id, on_event=on_event,
                                      cancel=self.cancel, **params)
        except DeviceError as exc:
            if exc.code == errors.EMPTY:
                raise SequenceError(errors.EMPTY, f"{self.req.medicine} (shelf {self.seq.shelf} slot "
                                                  f"{self.req.slot}) is out of stock: {exc.text}") from exc
            raise
        self.grams = self.out.measured_g = result.grams
        self.out.discharge_time_s = result.t
        cut_s = float(result.extra.get("cut_s", "nan"))
        self.out.fine_from_s = cut_s if math.isfinite(cut_s) else 0.0
        self.took(result.t + float(result.extra.get("settle_t", 0.0)))
        if mode == CoarseFine.name:
            self.seq.learner.update(code, result.extra)
            if self.seq.learner_file is not None:
                self.seq.learner_file.save()

    def retract_and_return(self) -> None:
        self.enter(PHASE_RETRACTING)
        self.took(self.driver.retract(cancel=self.cancel).t)
        self.extended = False
        self.enter(PHASE_RETURNING)
        self.move(LIFT_SLOT)

    def pour(self) -> None:
        self.enter(PHASE_WAITING_FOR_LIFT)
        self.seq.bring_bowl(self.req.dose_id, self.req.prescription_id, self.cancel)
        self.holding_bowl = True
        # Powder paper §3: with the bowl in place, the platform extends over it and the spoon flips.
        self.enter(PHASE_POURING)
        self.extended = True
        self.took(self.driver.extend(cancel=self.cancel).t)
        try:
            self.took(self.driver.pour(self.req.dose_id).t)
        except DeviceError as exc:
            if exc.code not in (errors.DISCONNECTED, errors.TIMEOUT):
                raise  # refused or failed at the controller: the powder is still in the spoon
            # The answer was lost, not the command: the spoon may have flipped (the controller
            # finishes a POUR it has begun), so neither "in the bowl" nor "in the spoon" holds.
            raise SequenceError(OUTCOME_UNKNOWN, f"shelf {self.seq.shelf}, pouring: {exc}; whether the spoon "
                                "emptied into the bowl is unknown: check the bowl and the spoon") from None
        self.out.poured = True
        self.grams = 0.0
        self.took(self.driver.retract().t)
        self.extended = False
        if self.give_back_bowl() is False:
            raise SequenceError(OUTCOME_UNKNOWN, self.lapsed())

    def give_back_bowl(self) -> bool | None:
        """Release the lift, once the platform is in (after make_safe, on a failure): released
        before, the lift would drive to the next shelf past a platform still out over it.
        False when the lift refused the release, no longer counting this shelf as its holder."""
        if not self.holding_bowl:
            return None
        self.holding_bowl = False
        return self.seq.release_bowl(self.req.dose_id, self.req.medicine,
                                     self.out.measured_g if self.out.poured else 0.0)

    def lapsed(self) -> str:
        return (f"shelf {self.seq.shelf}: the lift no longer counted this shelf as holding it (its hold "
                "lapsed), so the bowl may have left before the spoon flipped: check the bowl")

    def make_safe(self) -> bool:
        """After a failure or cancel: platform in, guide back in front of the lift. Whether the
        platform is known to be in."""
        platform_in = False
        try:
            if not self.driver.status().homed:
                # A cancel stops a running axis by ESTOP, which loses its position (the platform
                # may stand half out): homing resets the controller and retracts the platform
                # before the guide moves.
                self.took(self.seq.home())
            elif self.extended:
                self.driver.retract()
            platform_in = True
            self.driver.move_to(LIFT_SLOT, self.req.profile, timeout_s=self.seq.move_timeout_s)
        except DeviceError as exc:
            self._log("error", f"shelf {self.seq.shelf}: could not make the mechanism safe: {exc}")
        if self.grams > SPOON_EMPTY_G and not self.out.poured and self.out.error_code != OUTCOME_UNKNOWN:
            self.out.error_msg += f"; {self.grams:.2f} g left in the spoon, to be emptied by hand"
        return platform_in

    def _log(self, level: str, text: str) -> None:
        log_at(self.seq.log, level, text)
