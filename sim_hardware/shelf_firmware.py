"""Firmware model of one shelf's automatic weighing controller (powder paper §2.2.2, Fig. 19):
guide motor, retractable platform, discharge (rotation) motor, spoon motor and the HX711 load
cell, with the gallipots of the shelf.

Slot 0 is position A in front of the lift; slots 1..n are the gallipots B, C, ... Long commands
(HOME, MOVE, EXTEND, RETRACT, TARE, DOSE, POUR) share one motion group: a second one while one
runs is refused with BUSY. DOSE runs a controller from shelf_weigher_node.discharge on the load
cell's samples at the HX711 rate, inside the controller, as the paper's Arduino does.
"""
import collections
import inspect
import math
from dataclasses import dataclass, replace

import numpy as np

from dispense_common import errors
from dispense_common.errors import FirmwareError
from dispense_common.protocol import Event
from shelf_weigher_node import discharge, motion
from sim_hardware.loadcell import HX711_RATES, POWDER_CELL, LoadCell, LoadCellParams
from sim_hardware.powder import GEOMETRY, POWDERS, GallipotBase, Powder
from sim_hardware.stepper import (EXTENDED, GUIDE, PLATFORM, RETRACTED, AxisJob, FirmwareCore, Job,
                                  StepperAxis, arg_choice, arg_float, arg_int)

FW_VERSION = "1.0.0"
# assumption: the spoon motor (200 steps/rev at 100 Hz, §4) turns the spoon half a turn to pour
# and half a turn back.
POUR_FLIP_S = 100 / 100.0
TARE_TIMEOUT_S = 5.0  # assumption: a reading that has not settled in 5 s is a fault
FINAL_SETTLE_MAX_S = 10.0  # assumption: longest wait for the settled reading a DOSE reports
EMPTY_GAIN_G = 0.05  # a rise smaller than this is not weight gain (several noise sigmas)
COUPLER_TOLERANCE_MM = 2.0  # powder paper §3.2: under 2 mm error the coupler drives the base
# What DOSE takes of CoarseFine's tuning (the host's InflightLearner sends the learnt ones), and
# the range each may take on the wire; one left out takes the controller's own default.
_COARSE_FINE_DEFAULTS = {k: v.default for k, v in inspect.signature(discharge.CoarseFine).parameters.items()}
_COARSE_FINE_RANGES = {"fine_hz": (1.0, GEOMETRY.max_step_hz), "fine_g": (0.0, 50.0), "lead_s": (0.0, 30.0),
                       "inflight_s": (0.0, 30.0), "fresh_g_per_s": (0.0, 50.0), "settle_s": (0.0, 30.0),
                       "tolerance_g": (0.0, 5.0)}


@dataclass
class SlotConfig:
    tag: str  # the gallipot's identity tag (medicine)
    powder: Powder | str
    stock_g: float


class ShelfFirmware(FirmwareCore):
    device_kind = "shelf_weigher"

    def __init__(self, shelf: int, slots: list, seed: int, start_mm: float = 0.0,
                 switch_offsets_mm=None, loadcell: LoadCellParams = POWDER_CELL, telem_hz: float = 5.0):
        super().__init__(seed, telem_hz)
        self.shelf = int(shelf)
        configs = [s if isinstance(s, SlotConfig) else SlotConfig(**s) for s in slots]
        self.bases = [GallipotBase(POWDERS[c.powder] if isinstance(c.powder, str) else c.powder, c.stock_g)
                      for c in configs]
        self.tags = [c.tag for c in configs]
        self.placement = list(range(len(configs)))  # slot k >= 1 holds bases[placement[k - 1]]
        self.unreadable: set[int] = set()
        positions = motion.slot_positions_mm(len(configs))
        guide = replace(GUIDE, switches_mm=tuple(positions), end_mm=(GUIDE.end_mm[0], positions[-1] + 30.0))
        self.guide = StepperAxis(guide, start_mm, switch_offsets_mm)
        self.platform = StepperAxis(PLATFORM)
        self.axes = {"guide": self.guide, "platform": self.platform}
        self.cell = LoadCell(loadcell, np.random.default_rng([self.seed, 1]))
        self._cell_t = 0.0
        self._gate = discharge.StableReading()
        self.spoon_g = 0.0  # true powder in the spoon (simulation only)
        self.feeding: GallipotBase | None = None  # base whose pipe empties into the spoon
        self.pour_target = None  # callable(shelf) -> "bowl" | "spill"; set by the cell world
        self._truth: list[dict] = []
        self.commands.update({
            "ID": self._cmd_id, "STATUS": self._cmd_status, "HOME": self._cmd_home, "MOVE": self._cmd_move,
            "EXTEND": self._cmd_extend, "RETRACT": self._cmd_retract, "TARE": self._cmd_tare,
            "WEIGH": self._cmd_weigh, "SPAN": self._cmd_span, "DOSE": self._cmd_dose, "POUR": self._cmd_pour,
            "RATE": self._cmd_rate, "TAG": self._cmd_tag,
        })

    # --- state --------------------------------------------------------------------------
    def slot(self) -> int:
        """Slot the guide stands at (counted position within its switch window), else -1."""
        if not self.guide.homed or (self._job is not None and self.axis_state("guide")[2]):
            return -1
        return self.guide.counted_slot()

    def platform_extended(self) -> bool:
        return self.platform.homed and self.platform.switches_closed()[EXTENDED]

    def base_at(self, slot: int) -> GallipotBase | None:
        return self.bases[self.placement[slot - 1]] if 1 <= slot <= len(self.bases) else None

    def coupled_base(self) -> GallipotBase | None:
        """The base the coupler drives: platform out, carriage within 2 mm of the base."""
        k = self.slot()
        base = self.base_at(k)
        if base is None or not self.platform_extended():
            return None
        return base if abs(self.guide.x - self.guide.switch_true_mm[k]) <= COUPLER_TOLERANCE_MM else None

    def truth(self) -> list[dict]:
        out, self._truth = self._truth, []
        return out

    # --- the spoon and the load cell ----------------------------------------------------
    def feed_cell(self, t_to: float) -> None:
        """Step the load cell to t_to while the feeding base's powder lands in the spoon."""
        t0 = self._cell_t
        if t_to <= t0:
            return
        pieces, lumps = self.feeding.landings(t0, t_to) if self.feeding is not None else ([], [])
        impact = GEOMETRY.impact_m_s
        if not pieces and not lumps:
            self.cell.step(t_to - t0)
        else:
            marks = sorted({t0, t_to, *(min(max(a, t0), t_to) for a, _, _ in pieces),
                            *(min(max(b, t0), t_to) for _, b, _ in pieces), *(min(max(lt, t0), t_to) for lt, _ in lumps)})
            lumps = sorted(lumps)
            for ta, tb in zip(marks, marks[1:]):
                while lumps and lumps[0][0] <= ta:
                    self._land(lumps.pop(0)[1], impact)
                rate = 0.0
                for a, b, grams in pieces:
                    if b - a <= 1e-12:
                        if ta <= a < tb:
                            self._land(grams, 0.0)
                    elif a < tb and b > ta:
                        rate += grams / (b - a)
                self.cell.step(tb - ta, rate, impact)
                self.spoon_g += rate * (tb - ta)
            for _, grams in lumps:
                self._land(grams, impact)
        self._cell_t = t_to
        if self.cell.new_samples:
            self.cell.new_samples = 0
            self._gate.push(t_to, self.cell.sample()[1])

    def _land(self, grams: float, impact_m_s: float) -> None:
        self.cell.add_mass(grams, impact_m_s)
        self.spoon_g += grams

    def _flush_spoon_feed(self) -> None:
        """Powder already falling lands before the spoon moves off (simplification: at once)."""
        if self.feeding is not None:
            self._land(self.feeding.take_pending(), 0.0)

    def _advance(self, t: float) -> list[Event]:
        events = super()._advance(t)
        if not isinstance(self._job, _CellJob):
            self.feed_cell(t)
        return events

    def telemetry(self) -> list[Event]:
        counts, grams = self.cell.sample()
        events = [Event("telemetry", "W", {"grams": f"{grams:.2f}", "counts": str(counts),
                                           "stable": "1" if self._gate.stable else "0", "t": f"{self._t:.3f}"})]
        return events + super().telemetry()

    # --- commands -----------------------------------------------------------------------
    def _cmd_id(self, req_id, args):
        return {"device": self.device_kind, "fw": FW_VERSION, "proto": "1", "shelf": str(self.shelf),
                "slots": str(len(self.bases))}

    def _cmd_status(self, req_id, args):
        return {"state": self.state_name(), "slot": str(self.slot()), "steps": str(self.axis_state("guide")[0]),
                "platform": "extended" if self.platform_extended() else "retracted",
                "homed": "1" if self.guide.homed and self.platform.homed else "0",
                "grams": f"{self.cell.sample()[1]:.2f}", "err": str(self._last_error)}

    def _cmd_home(self, req_id, args):
        self._check_idle()

        def guide_home():
            return self.guide.plan_home()
        return self.start(AxisJob(req_id, "HOME", self._t, [self._retract_plan(home=True), guide_home],
                                  on_finish=self._after_axis))

    def _cmd_move(self, req_id, args):
        k = arg_int(args, "slot", lo=0, hi=len(self.bases))
        profile = arg_choice(args, "profile", motion.PROFILES, motion.SCURVE)
        if not self.guide.homed or not self.platform.homed:
            raise FirmwareError(errors.NOT_HOMED, "send HOME first")
        if self.platform_extended() or not self.platform.switches_closed()[RETRACTED]:
            raise FirmwareError(errors.BAD_ARGUMENT, "platform not retracted; RETRACT first")
        self._check_idle()
        return self.start(AxisJob(req_id, "MOVE", self._t, [lambda: self.guide.plan_move(k, profile)],
                                  {"slot": str(k)}, on_finish=self._after_axis))

    def _cmd_extend(self, req_id, args):
        self._check_idle()
        if not self.guide.homed or not self.platform.homed:
            raise FirmwareError(errors.NOT_HOMED, "send HOME first")
        hz = self._platform_hz(args)

        def plan():
            return self.platform.plan_move(EXTENDED, motion.TRAPEZOID, hz)

        def coupled(run):
            base = self.coupled_base()
            if run.error is None and base is not None:
                base.couple()
                self.feeding = base
            self._after_axis(run)
        return self.start(AxisJob(req_id, "EXTEND", self._t, [plan], on_finish=coupled))

    def _cmd_retract(self, req_id, args):
        self._check_idle()
        if not self.platform.homed:
            raise FirmwareError(errors.NOT_HOMED, "send HOME first")
        hz = self._platform_hz(args)
        return self.start(AxisJob(req_id, "RETRACT", self._t, [self._retract_plan(hz=hz)], on_finish=self._after_axis))

    def _retract_plan(self, home: bool = False, hz: float | None = None):
        def plan():
            self._flush_spoon_feed()
            self.feeding = None
            return self.platform.plan_home() if home else self.platform.plan_move(RETRACTED, motion.TRAPEZOID, hz)
        return plan

    def _platform_hz(self, args) -> float:
        return arg_float(args, "rate_hz", PLATFORM.step_hz, lo=1.0, hi=GEOMETRY.max_step_hz)

    def _after_axis(self, run) -> None:
        if run.error is not None and run.error != errors.ESTOP and run.error in FAULT_EVENT_CODES:
            self._queued.append(Event("event", "FAULT", {"code": str(run.error), "text": run.text,
                                                         "axis": run.axis.p.name}))

    def _cmd_tare(self, req_id, args):
        self._check_idle()
        return self.start(_TareJob(req_id, self, self.command_rng()))

    def _cmd_weigh(self, req_id, args):
        self._check_idle()
        return self.start(_WeighJob(req_id, self, self.command_rng()))

    def _cmd_span(self, req_id, args):
        reference = arg_float(args, "ref", lo=1.0, hi=self.cell.params.capacity_g)
        self._check_idle()
        return self.start(_SpanJob(req_id, self, self.command_rng(), reference))

    def _cmd_dose(self, req_id, args):
        target = arg_float(args, "target", lo=0.01, hi=200.0)
        mode = arg_choice(args, "mode", tuple(discharge.CONTROLLERS), discharge.ConstantSpeed.name)
        dose_id = args.get("dose")
        if not dose_id:
            raise FirmwareError(errors.BAD_ARGUMENT, "missing dose=")
        limit = GEOMETRY.max_step_hz
        if mode == discharge.ConstantSpeed.name:
            rate = arg_float(args, "rate_hz", discharge.PAPER_RATE_HZ, 1.0, limit)
            controller = discharge.ConstantSpeed(target, rate)
        else:
            tuning = {k: arg_float(args, k, _COARSE_FINE_DEFAULTS[k], lo, hi) for k, (lo, hi) in _COARSE_FINE_RANGES.items()}
            controller = discharge.CoarseFine(
                target, coarse_hz=arg_float(args, "rate_hz", limit, 1.0, limit), **tuning,
                max_topups=arg_int(args, "max_topups", _COARSE_FINE_DEFAULTS["max_topups"], 0, 50))
        # Named apart from the host side's timeout_s (how long the host waits for the reply).
        no_gain_s = arg_float(args, "no_gain_s", 10.0, 0.5, 600.0)
        max_s = arg_float(args, "max_s", 600.0, 1.0, 3600.0)
        self._check_idle()
        if not self.guide.homed or not self.platform.homed:
            raise FirmwareError(errors.NOT_HOMED, "send HOME first")
        slot = self.slot()
        if self.base_at(slot) is None or not self.platform_extended():
            raise FirmwareError(errors.BAD_ARGUMENT, "DOSE needs the platform extended at a gallipot")
        job = _DoseJob(req_id, self, self.command_rng(), controller, dose_id, target, slot, no_gain_s, max_s)
        return self.start(job)

    def _cmd_pour(self, req_id, args):
        dose_id = args.get("dose")
        if not dose_id:
            raise FirmwareError(errors.BAD_ARGUMENT, "missing dose=")
        self._check_idle()
        return self.start(_PourJob(req_id, self, dose_id))

    def _cmd_rate(self, req_id, args):
        sps = arg_int(args, "sps")
        if sps not in HX711_RATES:
            raise FirmwareError(errors.BAD_ARGUMENT, f"sps must be one of {HX711_RATES}")
        if isinstance(self._job, _CellJob):
            raise FirmwareError(errors.BUSY, f"busy with {self._job.name}")
        self.cell.set_rate(sps)
        self._gate.reset()
        return {"sps": str(sps)}

    def _cmd_tag(self, req_id, args):
        slot = self.slot()
        base = self.base_at(slot)
        if base is None:
            raise FirmwareError(errors.TAG_UNREADABLE, "no gallipot at this position")
        if slot in self.unreadable:
            raise FirmwareError(errors.TAG_UNREADABLE)
        return {"tag": self.tags[self.placement[slot - 1]], "slot": str(slot)}

    # --- faults (simulation only) -------------------------------------------------------
    def inject(self, kind: str, **params) -> None:
        axis = self.axes[params.get("axis", "guide")]
        if kind == "stall":
            axis.inject_stall(params.get("extra_load_n", 200.0), params.get("moves", 1))
        elif kind in ("switch_stuck_on", "switch_stuck_off"):
            axis.inject_stuck(int(params["switch"]), kind == "switch_stuck_on")
        elif kind == "loadcell_spike":
            self.cell.inject_spike(params.get("grams", 5.0), params.get("samples", 1))
        elif kind == "loadcell_drift":
            self.cell.inject_drift(params.get("g_per_s", 0.01))
        elif kind == "empty":
            self.base_at(int(params.get("slot", self.slot()))).empty(params.get("grams_left", 0.0))
        elif kind == "misplaced":
            a, b = int(params["a"]), int(params["b"])
            self.placement[a - 1], self.placement[b - 1] = self.placement[b - 1], self.placement[a - 1]
        elif kind == "tag_unreadable":
            self.unreadable.add(int(params.get("slot", self.slot())))
        elif kind == "loadcell_span":
            self.cell.inject_span(params.get("fraction", 0.01))
        elif kind == "test_weight":  # not a fault: a person puts a test weight on the spoon (< 0: takes it off)
            self.cell.add_mass(params["grams"])
        elif kind == "spoon_emptied":  # not a fault: a person empties the spoon by hand
            self._truth.append({"dose": "", "destination": "by hand", "true_g": self.spoon_g,
                                "shelf": self.shelf, "t": self.sim_time})
            self.cell.set_true_load(self.cell.params.dead_load_g)
            self.spoon_g = 0.0
        else:
            raise ValueError(f"unknown fault kind {kind!r}")


FAULT_EVENT_CODES = (errors.STALL, errors.LIMIT_SWITCH_FAULT, errors.OUT_OF_RANGE, errors.LOADCELL_FAULT)


class _CellJob(Job):
    """A job that reads the load cell on its own sample grid from its start."""

    def __init__(self, req_id: int, name: str, fw: ShelfFirmware, rng: np.random.Generator):
        super().__init__(req_id, name, fw.sim_time)
        self.fw = fw
        fw.cell.rng = rng
        fw.cell.restart_conversions()
        self.period = fw.cell.period
        self.k = 0  # samples taken

    def advance(self, t: float) -> list[Event]:
        events: list[Event] = []
        while not self.finished and self.t_start + (self.k + 1) * self.period <= t + 1e-9:
            t_q = self.t_start + self.k * self.period
            self.before_sample(t_q)
            self.fw.feed_cell(t_q + self.period)
            self.k += 1
            events += self.on_sample(self.k * self.period, *self.fw.cell.sample())
        return events

    def before_sample(self, t_q: float) -> None:
        """Actuate for the coming sample period."""

    def on_sample(self, t_rel: float, counts: int, grams: float) -> list[Event]:
        raise NotImplementedError


class _WeighJob(_CellJob):
    """WEIGH: the reading once it is stable; TARE and SPAN act on it."""

    name = "WEIGH"

    def __init__(self, req_id, fw, rng):
        super().__init__(req_id, self.name, fw, rng)
        self.gate = discharge.StableReading(window_s=0.5, band_g=0.02)

    def on_sample(self, t_rel, counts, grams):
        if self.gate.push(t_rel, grams):
            return self.settled(t_rel, self.gate.value)
        if t_rel >= TARE_TIMEOUT_S:
            return [self.error(errors.UNSTABLE_READING, fields={"grams": f"{grams:.2f}"})]
        return []

    def settled(self, t_rel: float, grams: float) -> list[Event]:
        res = self.fw.cell.params.resolution_g
        return [self.done({"grams": f"{round(grams / res) * res:.2f}", "t": f"{t_rel:.3f}"})]


class _TareJob(_WeighJob):
    name = "TARE"

    def settled(self, t_rel, grams):
        cell = self.fw.cell
        zero = cell.counts_of(grams)
        cell.tare(zero)
        return [self.done({"grams": "0.00", "counts": f"{zero:.0f}", "t": f"{t_rel:.3f}"})]


class _SpanJob(_WeighJob):
    """SPAN ref=: the test weight of `reference` grams on the tared spoon sets the calibration
    factor, so that it reads `reference` (what a service engineer does after a failed check)."""

    name = "SPAN"

    def __init__(self, req_id, fw, rng, reference: float):
        super().__init__(req_id, fw, rng)
        self.reference = reference

    def settled(self, t_rel, grams):
        try:
            self.fw.cell.adjust_span(grams, self.reference)
        except FirmwareError as exc:
            return [self.error(exc.code, exc.text, {"grams": f"{grams:.2f}"})]
        return [self.done({"grams": f"{self.reference:.2f}", "was": f"{grams:.2f}", "t": f"{t_rel:.3f}"})]


class _DoseJob(_CellJob):
    def __init__(self, req_id, fw, rng, controller, dose_id, target, slot, no_gain_s, max_s):
        super().__init__(req_id, "DOSE", fw, rng)
        self.rng = rng
        self.controller = controller
        self.dose_id, self.target, self.slot = dose_id, target, slot
        self.no_gain_s, self.max_s = no_gain_s, max_s
        self.base = fw.coupled_base()  # None: the coupler missed the base, nothing will turn
        self.spoon_start = fw.spoon_g + (fw.feeding.pending_g() if fw.feeding is not None else 0.0)
        self.steps0 = self.base.steps_total if self.base is not None else 0.0
        self.drive = controller.update(0.0, fw.cell.sample()[1])
        self.t_done = math.nan  # controller finished at this time (s since start)
        self.final_gate = discharge.StableReading(window_s=0.5, band_g=0.02)
        self.motor_s = 0.0
        # Weight gain is judged on the mean of the last second, so a lump's ringing is no gain.
        self.recent: collections.deque = collections.deque(maxlen=max(1, round(1.0 / self.period)))
        self.ref_g = fw.cell.sample()[1]
        self.gain_motor_s = 0.0

    def before_sample(self, t_q):
        if self.base is not None:
            steps = self.base.drive(t_q, self.period, self.drive.rate_hz, self.rng, self.drive.steps)
            if steps > 0:
                self.motor_s += steps / self.drive.rate_hz

    def on_sample(self, t_rel, counts, grams):
        if math.isnan(self.t_done):
            self.recent.append(grams)
            mean = sum(self.recent) / len(self.recent)
            if mean > self.ref_g + EMPTY_GAIN_G:
                self.ref_g, self.gain_motor_s = mean, self.motor_s
            if self.motor_s - self.gain_motor_s > self.no_gain_s:
                return self._fail(errors.EMPTY, f"no weight gain in {self.no_gain_s:g} s of discharge")
            if t_rel > self.max_s:
                return self._fail(errors.TIMEOUT, f"dose not finished in {self.max_s:g} s")
            self.drive = self.controller.update(t_rel, grams)
            if self.controller.done:
                self.t_done = t_rel
            return []
        self.drive = discharge.STOP
        if self.final_gate.push(t_rel, grams) or t_rel - self.t_done > FINAL_SETTLE_MAX_S:
            return self._finish(t_rel)
        return []

    def _delivered(self) -> float:
        fw = self.fw
        pending = fw.feeding.pending_g() if fw.feeding is not None else 0.0
        return fw.spoon_g + pending - self.spoon_start

    def _record(self) -> None:
        fw = self.fw
        fw._truth.append({"dose": self.dose_id, "destination": "spoon", "true_g": self._delivered(),
                          "target_g": self.target, "shelf": fw.shelf, "slot": self.slot,
                          "medicine": fw.tags[fw.placement[self.slot - 1]], "t": fw.sim_time})

    def _stop_motor(self) -> None:
        if self.base is not None:
            self.base.drive(self.t_start + self.k * self.period, self.period, 0.0, self.rng)

    def _fail(self, code, text):
        self._stop_motor()
        self._record()
        return [self.error(code, text, {"grams": f"{self.fw.cell.sample()[1]:.2f}"})]

    def _finish(self, t_rel):
        self._record()
        if not self.final_gate.stable:
            return [self.error(errors.UNSTABLE_READING, fields={"grams": f"{self.fw.cell.sample()[1]:.2f}"})]
        steps = (self.base.steps_total - self.steps0) if self.base is not None else 0.0
        fields = {"grams": f"{self.final_gate.value:.2f}", "t": f"{self.t_done:.3f}",
                  "teeth": str(round(steps / GEOMETRY.steps_per_tooth)), "dose": self.dose_id,
                  "settle_t": f"{t_rel - self.t_done:.3f}"}
        for key, value in self.controller.report().items():
            fields[key] = f"{value:.3f}" if isinstance(value, float) else str(value)
        return [self.done(fields)]

    def abort(self, t):
        self._stop_motor()
        self._record()
        self.finished = True
        return [self.error(errors.ESTOP)]


class _PourJob(Job):
    """Flip the spoon: at the half-way point its contents fall to whatever is below."""

    def __init__(self, req_id, fw: ShelfFirmware, dose_id: str):
        super().__init__(req_id, "POUR", fw.sim_time)
        self.fw, self.dose_id = fw, dose_id
        self.poured = None

    def advance(self, t):
        if self.poured is None and t - self.t_start >= POUR_FLIP_S:
            self._pour()
        if t - self.t_start >= 2 * POUR_FLIP_S:
            return [self.done({"dose": self.dose_id, "t": f"{2 * POUR_FLIP_S:.3f}"})]
        return []

    def _pour(self):
        fw = self.fw
        fw._flush_spoon_feed()
        if fw.pour_target is not None:
            destination = fw.pour_target(fw)
        else:
            destination = "bowl" if fw.slot() == 0 and fw.platform_extended() else "spill"
        self.poured = fw.spoon_g
        fw._truth.append({"dose": self.dose_id, "destination": destination, "true_g": fw.spoon_g,
                          "shelf": fw.shelf, "t": fw.sim_time})
        fw.cell.set_true_load(fw.cell.params.dead_load_g)
        fw.spoon_g = 0.0

    def abort(self, t):
        self.finished = True
        return [self.error(errors.ESTOP)]
