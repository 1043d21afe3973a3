"""Stepper axes with position switches, and the controller plumbing the powder cell's shelf and
lift controllers share (long commands, the ESTOP latch, telemetry).

Physics of one axis (positions in mm, the firmware's counter in steps):
- A move follows a profile from shelf_weigher_node.motion, evaluated in closed form on a 0.5 ms
  grid, so a whole move costs a few numpy operations.
- Stall model: the motor's pull-out force falls with step rate, F(f) = F_hold / (1 + f / f_c)
  (assumption: the usual hyperbolic pull-out curve of a hybrid stepper). The rotor loses
  synchronism at the first instant the profile demands more than that, |m a + F_friction +
  F_extra| > F(f). From there the controller keeps pulsing and counting, but the carriage coasts
  to rest against friction.
- Overshoot model: when pulses stop abruptly at speed v (a switch stops the move early, an end
  switch, ESTOP) the holding torque brakes the carriage over 1/2 m v^2 / (2/pi F_hold +
  F_friction) (assumption: the sinusoidal detent force averages 2/pi of its peak); the rotor slips
  those steps uncounted.
- A position switch is closed while the carriage is within +-half_width of it; faults can hold
  one always closed or always open.

Positioning logic (powder paper Fig. 24): count the planned steps and watch the target switch.
Both agree: arrived. Switch first, with steps still to go: stop at once, overshoot, position
still right (the counter is re-synchronised on the switch). Steps done, no switch: STALL, unless
the carriage demonstrably travelled (it passed every intermediate switch on schedule), which
means the target switch is stuck open: LIMIT_SWITCH_FAULT.
"""
import math
from dataclasses import dataclass, field

import numpy as np

from dispense_common import errors
from dispense_common.errors import FirmwareError
from dispense_common.protocol import Event
from shelf_weigher_node import motion
from sim_hardware.telemetry import TelemetryRate

_GRID_S = 5e-4


@dataclass(frozen=True)
class AxisParams:
    name: str  # "guide" | "platform" | "lift": the AX telemetry's axis field
    mm_per_step: float
    step_hz: float  # cruise pulse rate
    ramp_s: dict  # profile -> ramp time
    switches_mm: tuple  # position switches (slots, shelves, platform ends), nominal mm
    end_mm: tuple  # end-of-travel switches (min, max)
    switch_half_width_mm: float
    mass_kg: float  # carriage plus the rotor inertia reflected to the carriage
    friction_n: float
    hold_force_n: float  # holding torque expressed as force at the carriage
    corner_hz: float  # step rate at which the pull-out force has halved
    home_hz: float
    early_mm: float  # switch seen this much before the window edge = arrived early

    def force_available(self, step_hz):
        return self.hold_force_n / (1.0 + np.abs(step_hz) / self.corner_hz)

    def brake_mm(self, v_mm_s: float) -> float:
        """Distance the carriage slides after pulses stop abruptly at v_mm_s."""
        v = v_mm_s / 1000.0
        return 1000.0 * 0.5 * self.mass_kg * v * v / (2.0 / math.pi * self.hold_force_n + self.friction_n)


# The shelf's guide: calibrated step size and ramps from motion (Tables 2 and 4).
GUIDE = AxisParams(
    name="guide",
    mm_per_step=motion.GUIDE_MM_PER_STEP,
    step_hz=motion.GUIDE_STEP_HZ,
    ramp_s=dict(motion.GUIDE_RAMP_S),
    switches_mm=tuple(motion.GALLIPOT_MM),
    end_mm=(-15.0, motion.GALLIPOT_MM[-1] + 30.0),  # assumption: end switches just outside A and F
    switch_half_width_mm=2.0,  # powder paper §3.2: the coupler engages within 2 mm
    mass_kg=2.2,  # assumption: three small motors, load cell, spoon, printed frame ~2 kg, + rotor
    friction_n=3.0,  # assumption: linear guide carriage and belt
    # assumption: NEMA-17 (0.45 N m holding) on the 5.77 mm pulley of motion.GUIDE_MM_PER_STEP
    hold_force_n=0.45 / 5.77e-3,
    corner_hz=800.0,  # assumption: pull-out torque halves near 2 rev/s (400 half steps per rev)
    home_hz=800.0,  # assumption: homing at ~7 cm/s, well below the pull-in rate
    early_mm=1.0,  # assumption: 1 mm beyond the switch window counts as an early switch
)

# The retractable platform: 8 mm screw, 100 mm stroke, limit switch at each end (§2.1.3),
# driven by a small 200 steps/rev motor at 100 Hz (§4).
PLATFORM = AxisParams(
    name="platform",
    mm_per_step=8.0 / 200,  # assumption: 8 mm lead (the common 8 mm-diameter, 4-start screw)
    step_hz=100.0,  # powder paper §4
    ramp_s={motion.TRAPEZOID: 0.05, motion.SCURVE: 0.05},  # assumption: 100 Hz is near pull-in
    switches_mm=(0.0, 100.0),  # powder paper §2.1.3: stroke 100 mm, switches at both ends
    end_mm=(-3.0, 103.0),  # assumption: hard stops just past the switches
    switch_half_width_mm=1.0,  # assumption: a small snap-action switch closes within +-1 mm
    mass_kg=1.0,  # assumption: the platform's slide and spoon arm, with the rotor seen through the screw
    friction_n=5.0,  # assumption: screw friction
    hold_force_n=2 * math.pi * 0.15 / 8e-3 * 0.3,  # assumption: 0.15 N m motor, 30 % screw efficiency
    corner_hz=200.0,  # assumption: a small stepper's pull-in rate, where its torque starts to fall
    home_hz=100.0,  # powder paper §4: the platform's motor runs 200 steps/rev at 100 Hz
    early_mm=1.0,  # assumption: as the guide's, a switch 1 mm early is a fault
)

RETRACTED, EXTENDED = 0, 1  # platform switch indices


@dataclass
class _Segment:
    """One commanded move of an axis within a run, evaluated on its own time base."""

    t0: float  # start, seconds since the run started
    x0: float  # actual position at the start, mm
    steps0: int  # counter at the start
    direction: int
    move: motion.Move
    grid_t: np.ndarray = field(repr=False)
    grid_s: np.ndarray = field(repr=False)  # commanded steps
    grid_x: np.ndarray = field(repr=False)  # actual position, mm
    t_end: float = 0.0  # when pulsing ended (== move.duration unless stopped early)
    stop_kind: str = ""  # "" | "switch" | "end_min" | "end_max"


class StepperAxis:
    """Physical axis plus the controller's counter and homed flag."""

    def __init__(self, params: AxisParams, start_mm: float = 0.0, switch_offsets_mm=None):
        self.p = params
        self.x = float(start_mm)  # actual position, mm (known to the simulation only)
        self.steps = 0  # controller counter
        self.homed = False
        offsets = switch_offsets_mm or [0.0] * len(params.switches_mm)
        # Where each switch really is (mounting error of a gallipot base, simulation only).
        self.switch_true_mm = [nominal + off for nominal, off in zip(params.switches_mm, offsets)]
        self.stuck: dict[int, bool] = {}  # switch index -> stuck closed (True) / open (False)
        self.extra_load_n = 0.0  # injected: obstruction or jam force
        self.extra_load_moves = 0

    # --- switches -----------------------------------------------------------------------
    def switch_at(self, k: int, x):
        """Switch k closed at actual position(s) x."""
        if k in self.stuck:
            return np.full(np.shape(x), self.stuck[k], dtype=bool)
        return np.abs(np.asarray(x) - self.switch_true_mm[k]) <= self.p.switch_half_width_mm

    def switches_closed(self, x: float | None = None) -> list[bool]:
        x = self.x if x is None else x
        return [bool(self.switch_at(k, x)) for k in range(len(self.p.switches_mm))]

    def end_hit(self, x: float) -> bool:
        return x <= self.p.end_mm[0] or x >= self.p.end_mm[1]

    def nominal_steps(self, k: int) -> int:
        return round(self.p.switches_mm[k] / self.p.mm_per_step)

    def counted_mm(self, steps: int | None = None) -> float:
        return (self.steps if steps is None else steps) * self.p.mm_per_step

    def counted_slot(self) -> int:
        """Index of the switch whose window holds the counted position, or -1."""
        for k, nominal in enumerate(self.p.switches_mm):
            if abs(self.counted_mm() - nominal) <= self.p.switch_half_width_mm:
                return k
        return -1

    # --- segments -----------------------------------------------------------------------
    def _segment(self, t0: float, x0: float, steps0: int, direction: int, move: motion.Move,
                 watch: int | None = None, early_steps: float = 0.0) -> _Segment:
        """Simulate one move: stall, then the first of watched switch / end switch."""
        p = self.p
        t, s = motion.table(move, _GRID_S)
        v_mm = move.velocity(t) * p.mm_per_step
        a_m = move.acceleration(t) * p.mm_per_step / 1000.0
        extra = self.extra_load_n
        demand = np.abs(p.mass_kg * a_m + p.friction_n + extra)
        slipped = np.nonzero(demand > p.force_available(move.velocity(t)))[0] if move.distance > 0 else []
        travelled = s * p.mm_per_step
        if len(slipped):
            i = slipped[0]
            decel = (p.friction_n + extra) / p.mass_kg * 1000.0  # mm/s^2
            tau = np.clip(t - t[i], 0.0, v_mm[i] / decel)
            travelled = np.where(t < t[i], travelled, travelled[i] + v_mm[i] * tau - 0.5 * decel * tau**2)
        x = x0 + direction * travelled
        seg = _Segment(t0, x0, steps0, direction, move, t, s, x, move.duration)
        stops = []
        if watch is not None:
            on = np.nonzero(self.switch_at(watch, x) & (move.distance - s > early_steps))[0]
            if len(on):
                stops.append((on[0], "switch"))
        # Only the end switch ahead stops a move: one backing off an end switch starts on it.
        end = "end_min" if direction < 0 else "end_max"
        ends = np.nonzero(x <= p.end_mm[0] if direction < 0 else x >= p.end_mm[1])[0]
        if len(ends):
            stops.append((ends[0], end))
        if stops:
            i, kind = min(stops)
            self._cut(seg, i, kind)
        return seg

    def _cut(self, seg: _Segment, i: int, kind: str) -> None:
        """Pulses stop abruptly at grid index i: the carriage brakes and slides on."""
        v = float(seg.move.velocity(seg.grid_t[i])) * self.p.mm_per_step
        seg.grid_t, seg.grid_s, seg.grid_x = seg.grid_t[: i + 1], seg.grid_s[: i + 1], seg.grid_x[: i + 1].copy()
        seg.grid_x[-1] += seg.direction * self.p.brake_mm(v)
        seg.t_end = float(seg.grid_t[-1])
        seg.stop_kind = kind

    def stop_segment(self, seg: _Segment, t_rel: float) -> None:
        """ESTOP at t_rel seconds into the segment."""
        if t_rel < seg.t_end:
            self._cut(seg, int(np.searchsorted(seg.grid_t, t_rel)), "estop")

    def segment_state(self, seg: _Segment, t_rel: float) -> tuple[int, float]:
        """(counter, actual mm) at t_rel seconds into the segment."""
        t = min(max(t_rel, 0.0), seg.t_end)
        s = float(np.interp(t, seg.grid_t, seg.grid_s))
        return seg.steps0 + seg.direction * round(s), float(np.interp(t, seg.grid_t, seg.grid_x))

    # --- runs ---------------------------------------------------------------------------
    def plan_move(self, k: int, profile: str, step_hz: float | None = None) -> "AxisRun":
        """Move to switch k with the Fig. 24 checks, cruising at step_hz (default: the axis')."""
        p = self.p
        if not self.homed:
            raise FirmwareError(errors.NOT_HOMED, f"{p.name} not homed")
        if not 0 <= k < len(p.switches_mm):
            raise FirmwareError(errors.OUT_OF_RANGE, f"{p.name} has no position {k}")
        run = AxisRun(self, profile)
        here = self.counted_slot()
        closed = self.switches_closed()
        for j, is_closed in enumerate(closed):
            if is_closed != (j == here):
                return run.fail(errors.LIMIT_SWITCH_FAULT, f"{p.name} switch {j} reads "
                                f"{'closed' if is_closed else 'open'} at {self.counted_mm():.1f} mm")
        target = self.nominal_steps(k)
        n = target - self.steps
        direction = 1 if n >= 0 else -1
        move = motion.plan_move(profile, abs(n), step_hz or p.step_hz, p.ramp_s[profile])
        early = (p.switch_half_width_mm + p.early_mm) / p.mm_per_step
        seg = self._segment(0.0, self.x, self.steps, direction, move, watch=k, early_steps=early)
        run.segments.append(seg)
        if seg.stop_kind.startswith("end"):
            return run.end_switch(seg)
        x_end = float(seg.grid_x[-1])
        if seg.stop_kind == "switch":
            return run.arrive(target, x_end, overshoot=True, expected=abs(n))
        if self.switch_at(k, x_end):
            others = [j for j in range(len(closed)) if j != k and self.switch_at(j, x_end)]
            if others:
                return run.fail(errors.LIMIT_SWITCH_FAULT, f"{p.name} switch {others[0]} stuck closed",
                                steps=target, x=x_end)
            return run.arrive(target, x_end, overshoot=False, expected=abs(n))
        return run.fail(self._stall_or_stuck(seg, here, k), steps=target, x=x_end, lost_home=True)

    def _stall_or_stuck(self, seg: _Segment, start: int, target: int) -> int:
        """Steps done without the target switch: did the carriage travel (switch stuck open)?"""
        p = self.p
        lo, hi = sorted((start, target))
        between = [j for j in range(len(p.switches_mm)) if lo < j < hi]
        tol = p.switch_half_width_mm + p.early_mm
        counted = seg.steps0 * p.mm_per_step + seg.direction * seg.grid_s * p.mm_per_step
        for j in between + ([start] if start >= 0 else []):
            seen = self.switch_at(j, seg.grid_x)
            expected_closed = np.abs(counted - p.switches_mm[j]) <= tol
            if j == start:  # leaving the start slot, its switch must open
                if seg.grid_x.size and bool(self.switch_at(j, seg.grid_x[-1])):
                    return errors.STALL
            elif not (seen & expected_closed).any() or (seen & ~expected_closed).any():
                # Passed on schedule means closed as the count reached it and open again as the
                # count left it: one still closed then is a carriage jammed on or just past it.
                return errors.STALL
        return errors.LIMIT_SWITCH_FAULT if between else errors.STALL

    def plan_home(self) -> "AxisRun":
        """Seek switch 0 from the positive side at home speed, then centre on it. An axis that
        reaches its min end switch first started past switch 0: it backs off through switch 0's
        window, no further (the platform must not run out over the lift), and seeks it from there."""
        p = self.p
        run = AxisRun(self, motion.TRAPEZOID, homing=True)
        ramp = {k: 0.02 for k in motion.PROFILES}  # assumption: home speed is below pull-in
        t, x, steps = 0.0, self.x, self.steps

        def leg(distance_mm: float, watch: int | None):
            nonlocal t, x, steps
            mv = motion.plan_move(motion.TRAPEZOID, abs(distance_mm) / p.mm_per_step, p.home_hz, ramp[motion.TRAPEZOID])
            seg = self._segment(t, x, steps, 1 if distance_mm >= 0 else -1, mv, watch=watch)
            run.segments.append(seg)
            steps, x = self.segment_state(seg, seg.t_end)
            t += seg.t_end
            return seg

        w = p.switch_half_width_mm
        if self.switch_at(0, x):
            seg = leg(2 * w + 2.0, None)
            if seg.stop_kind.startswith("end"):
                return run.end_switch(seg)
            if self.switch_at(0, x):
                return run.fail(errors.LIMIT_SWITCH_FAULT, f"{p.name} home switch stuck closed", steps=steps, x=x)
        travel = p.end_mm[1] - p.end_mm[0] + 10.0
        seg = leg(-travel, 0)
        if seg.stop_kind == "end_min":
            back_off = p.switches_mm[0] + w + p.early_mm - p.end_mm[0]
            seg = leg(back_off, 0)
            if seg.stop_kind != "switch":
                run.limit = "min"
                return run.fail(errors.LIMIT_SWITCH_FAULT, f"{p.name} home switch not found (backed off "
                                f"{back_off:.1f} mm from the min end switch)", steps=steps, x=x, lost_home=True)
        if seg.stop_kind.startswith("end"):
            return run.end_switch(seg, text=f"{p.name} home switch not found")
        if seg.stop_kind != "switch":
            return run.fail(errors.STALL, f"{p.name} never reached its home switch", steps=steps, x=x)
        # The switch closes at its window's edge; from there the centre is one half-width on.
        steps = self.nominal_steps(0) - seg.direction * round(w / p.mm_per_step)
        seg = leg(seg.direction * w, None)
        steps_end = self.nominal_steps(0)
        if not self.switch_at(0, x):
            return run.fail(errors.LIMIT_SWITCH_FAULT, f"{p.name} home switch open after homing", steps=steps_end, x=x)
        return run.arrive(steps_end, x, overshoot=False, expected=0)

    def commit(self, steps: int, x: float, homed: bool) -> None:
        self.steps, self.x, self.homed = int(steps), float(x), homed
        if self.extra_load_moves > 0:
            self.extra_load_moves -= 1
            if self.extra_load_moves == 0:
                self.extra_load_n = 0.0

    def inject_stall(self, extra_load_n: float = 200.0, moves: int = 1) -> None:
        """An obstruction resisting the next `moves` runs (default: a jam no motor can move)."""
        self.extra_load_n, self.extra_load_moves = float(extra_load_n), int(moves)

    def inject_stuck(self, k: int, closed: bool) -> None:
        self.stuck[k] = closed


class AxisRun:
    """A planned run of an axis: its segments, and the outcome the controller will report."""

    def __init__(self, axis: StepperAxis, profile: str, homing: bool = False):
        self.axis = axis
        self.profile = profile
        self.homing = homing
        self.segments: list[_Segment] = []
        self.error: int | None = None
        self.text = ""
        self.fields: dict[str, str] = {}
        self.end_steps = axis.steps
        self.end_x = axis.x
        self.homed_after = axis.homed
        self.limit: str | None = None  # end switch reached, for the LIMIT event

    @property
    def duration(self) -> float:
        return self.segments[-1].t0 + self.segments[-1].t_end if self.segments else 0.0

    def arrive(self, steps: int, x: float, overshoot: bool, expected: int) -> "AxisRun":
        self.end_steps, self.end_x, self.homed_after = steps, x, True
        travelled = sum(round(float(seg.grid_s[-1])) for seg in self.segments)
        self.fields = {"steps": str(travelled), "expected": str(expected), "switch": "1",
                       "overshoot": "1" if overshoot else "0"}
        return self

    def fail(self, code: int, text: str = "", steps: int | None = None, x: float | None = None,
             lost_home: bool = False) -> "AxisRun":
        self.error, self.text = code, text or errors.ERROR_TEXT[code]
        self.end_steps = self.axis.steps if steps is None else steps
        self.end_x = self.axis.x if x is None else x
        self.homed_after = self.axis.homed and not lost_home and code != errors.STALL
        travelled = sum(round(float(seg.grid_s[-1])) for seg in self.segments)
        self.fields = {"steps": str(travelled), "switch": "0"}
        return self

    def end_switch(self, seg: _Segment, text: str = "") -> "AxisRun":
        self.limit = "min" if seg.stop_kind == "end_min" else "max"
        steps, x = self.axis.segment_state(seg, seg.t_end)
        return self.fail(errors.LIMIT_SWITCH_FAULT if self.homing else errors.OUT_OF_RANGE,
                         text or f"{self.axis.p.name} end switch ({self.limit}) reached",
                         steps=steps, x=x, lost_home=True)

    def state_at(self, t_rel: float) -> tuple[int, float, bool]:
        """(counter, actual mm, moving) t_rel seconds after the run started."""
        if not self.segments or t_rel >= self.duration:
            return self.end_steps, self.end_x, False
        for seg in self.segments:
            if t_rel < seg.t0 + seg.t_end:
                steps, x = self.axis.segment_state(seg, t_rel - seg.t0)
                return steps, x, True
        return self.end_steps, self.end_x, False

    def stop(self, t_rel: float) -> None:
        """ESTOP: cut the running segment; the axis is left unhomed where it slid to."""
        for seg in self.segments:
            if t_rel < seg.t0 + seg.t_end:
                self.axis.stop_segment(seg, t_rel - seg.t0)
                self.end_steps, self.end_x = self.axis.segment_state(seg, seg.t_end)
                break
        self.homed_after = False
        self.error, self.text = errors.ESTOP, errors.ERROR_TEXT[errors.ESTOP]

    def commit(self) -> None:
        self.axis.commit(self.end_steps, self.end_x, self.homed_after)


# --- controller plumbing -------------------------------------------------------------------

class Job:
    """A long command running on the controller. advance() runs it up to an absolute time and
    returns its events; `finished` is set once it has reported done or error."""

    def __init__(self, req_id: int, name: str, t_start: float):
        self.req_id, self.name, self.t_start = req_id, name, t_start
        self.finished = False

    def advance(self, t: float) -> list[Event]:
        raise NotImplementedError

    def abort(self, t: float) -> list[Event]:
        """ESTOP at time t: stop at once and report the error."""
        self.finished = True
        return [self.error(errors.ESTOP)]

    def done(self, fields: dict) -> Event:
        self.finished = True
        return Event("done", self.name, dict(fields), self.req_id)

    def error(self, code: int, text: str = "", fields: dict | None = None) -> Event:
        self.finished = True
        out = {"code": str(code), "text": text or errors.ERROR_TEXT.get(code, "error")}
        out.update(fields or {})
        return Event("error", self.name, out, self.req_id)


class AxisJob(Job):
    """MOVE / HOME / EXTEND / RETRACT: planned AxisRuns run back to back, each planned when the
    previous one has finished; the first failure ends the command."""

    def __init__(self, req_id: int, name: str, t_start: float, plans, extra_fields=None, on_finish=None):
        super().__init__(req_id, name, t_start)
        self._plans = list(plans)  # callables returning an AxisRun
        self.extra_fields = extra_fields or {}
        self.on_finish = on_finish  # called with the last run once the axes are committed
        self._t_run = t_start
        self.run = self._plans.pop(0)()

    def advance(self, t: float) -> list[Event]:
        while t - self._t_run >= self.run.duration:
            t_end = self._t_run + self.run.duration
            self.run.commit()
            if self.run.error is not None or not self._plans:
                return self._report(t_end)
            self._t_run = t_end
            self.run = self._plans.pop(0)()
        return []

    def _report(self, t_end: float) -> list[Event]:
        run = self.run
        if self.on_finish is not None:
            self.on_finish(run)
        events = []
        if run.limit is not None:
            events.append(Event("event", "LIMIT", {"axis": run.axis.p.name, "end": run.limit}))
        fields = dict(run.fields, t=f"{t_end - self.t_start:.3f}", **self.extra_fields)
        if run.error is None:
            events.append(self.done(fields))
        else:
            events.append(self.error(run.error, run.text, fields))
        return events

    def abort(self, t: float) -> list[Event]:
        self.run.stop(t - self._t_run)
        self.run.commit()
        self.finished = True
        return [self.error(errors.ESTOP)]

    def axis_state(self, t: float):
        return self.run.state_at(t - self._t_run)


class FirmwareCore:
    """What every powder-cell controller does alike: one long command at a time, the ESTOP
    latch, per-command random streams and periodic telemetry. Subclasses register commands in
    `commands` (name -> method(req_id, args) -> ACK fields) and report axes in `axes`."""

    device_kind = ""
    ALWAYS = ("ID", "STATUS", "ESTOP", "RESET", "TELEM")  # accepted while ESTOP is latched

    def __init__(self, seed: int, telem_hz: float = 5.0):
        self.seed = int(seed)
        self._t = 0.0
        self._job: Job | None = None
        self._estop = False
        self._last_error = 0
        self._n_commands = 0
        self._telem_rate = TelemetryRate(telem_hz)
        self._telem_k = 1
        self._queued: list[Event] = []  # reported at the next tick (ESTOP's aborted job, faults)
        self.axes: dict[str, StepperAxis] = {}
        self.commands = {"ESTOP": self._cmd_estop, "RESET": self._cmd_reset, "TELEM": self._cmd_telem}

    @property
    def sim_time(self) -> float:
        return self._t

    @property
    def busy(self) -> bool:
        return self._job is not None

    def command_rng(self) -> np.random.Generator:
        """A fresh stream per command, so results do not depend on how time was ticked."""
        self._n_commands += 1
        return np.random.default_rng([self.seed, self._n_commands])

    def handle(self, req_id: int, name: str, args: dict[str, str]) -> dict[str, str]:
        command = self.commands.get(name.upper())
        if command is None:
            raise FirmwareError(errors.UNKNOWN_COMMAND, f"unknown command {name!r}")
        if self._estop and name.upper() not in self.ALWAYS:
            raise FirmwareError(errors.ESTOP)
        return command(req_id, args)

    def _check_idle(self) -> None:
        """BUSY while a long command runs. A command calls it before it builds its job too: planning
        a job can act on the mechanism (planning a platform move stops the gallipot's feed)."""
        if self._job is not None:
            raise FirmwareError(errors.BUSY, f"busy with {self._job.name}")

    def start(self, job: Job) -> dict[str, str]:
        self._check_idle()
        self._job = job
        return {}

    def tick(self, dt: float) -> list[Event]:
        end = self._t + dt
        events, self._queued = self._queued, []
        while True:
            t_telem = self._telem_k / self._telem_rate.hz if self._telem_rate.hz > 0 else math.inf
            t = min(end, t_telem)
            events += self._advance(t)
            events, self._queued = events + self._queued, []
            self._t = t
            if t >= t_telem:
                if self._telem_rate.due(t, busy=self._job is not None):
                    events += self.telemetry()
                self._telem_k += 1
            if t >= end:
                return events

    def _advance(self, t: float) -> list[Event]:
        """Run the job (and any idle physics) up to time t."""
        if self._job is None:
            return []
        events = self._job.advance(t)
        for event in events:
            if event.kind == "error":
                self._last_error = int(event.fields["code"])
        if self._job.finished:
            self._job = None
        return events

    def telemetry(self) -> list[Event]:
        events = []
        for name, axis in self.axes.items():
            steps, x, moving = self.axis_state(name)
            lim = any(axis.switches_closed(x)) or axis.end_hit(x)
            events.append(Event("telemetry", "AX", {
                "axis": name, "steps": str(steps), "mm": f"{steps * axis.p.mm_per_step:.2f}",
                "moving": "1" if moving else "0", "lim": "1" if lim else "0", "homed": "1" if axis.homed else "0"}))
        return events

    def axis_state(self, name: str) -> tuple[int, float, bool]:
        job = self._job
        if isinstance(job, AxisJob) and job.run.axis is self.axes[name]:
            return job.axis_state(self._t)
        axis = self.axes[name]
        return axis.steps, axis.x, False

    def state_name(self) -> str:
        if self._estop:
            return "estop"
        if self._job is not None:
            return "busy"
        return "fault" if self._last_error in FAULT_CODES else "idle"

    def _cmd_estop(self, req_id, args):
        self._estop = True
        if self._job is not None:
            self._queued += self._job.abort(self._t)
            self._job = None
        return {}

    def _cmd_reset(self, req_id, args):
        self._estop = False
        self._last_error = 0
        return {}

    def _cmd_telem(self, req_id, args):
        hz = arg_float(args, "hz", lo=0.0, hi=100.0)
        idle_hz = arg_float(args, "idle_hz", default=hz, lo=0.0, hi=100.0)
        self._telem_k = math.floor(self._t * hz) + 1 if hz > 0 else 1
        return self._telem_rate.set(hz, idle_hz)


FAULT_CODES = (errors.STALL, errors.LIMIT_SWITCH_FAULT, errors.OUT_OF_RANGE, errors.LOADCELL_FAULT,
               errors.UNSTABLE_READING, errors.EMPTY, errors.INTERNAL)


def _parsed(args: dict, key: str, default, cast, noun: str):
    """(the text given, its value) of key=, or (None, default) when key= is absent."""
    raw = args.get(key)
    if raw is None:
        if default is None:
            raise FirmwareError(errors.BAD_ARGUMENT, f"missing {key}=")
        return None, default
    try:
        return raw, cast(raw)
    except ValueError:
        raise FirmwareError(errors.BAD_ARGUMENT, f"{key}={raw!r} is not {noun}") from None


def arg_float(args: dict, key: str, default: float | None = None, lo: float = -math.inf,
              hi: float = math.inf) -> float:
    raw, value = _parsed(args, key, default, float, "a number")
    if raw is not None and (not (lo <= value <= hi) or math.isnan(value)):
        raise FirmwareError(errors.OUT_OF_RANGE, f"{key}={raw} outside [{lo:g}, {hi:g}]")
    return value


def arg_int(args: dict, key: str, default: int | None = None, lo: int = -(2**31), hi: int = 2**31) -> int:
    raw, value = _parsed(args, key, default, int, "an integer")
    if raw is not None and not lo <= value <= hi:
        raise FirmwareError(errors.OUT_OF_RANGE, f"{key}={raw} outside [{lo}, {hi}]")
    return value


def arg_choice(args: dict, key: str, choices, default: str | None = None) -> str:
    raw = args.get(key, default)
    if raw is None:
        raise FirmwareError(errors.BAD_ARGUMENT, f"missing {key}=")
    if raw not in choices:
        raise FirmwareError(errors.BAD_ARGUMENT, f"{key} must be one of {'|'.join(choices)}, not {raw!r}")
    return raw
