"""Firmware model of the lifting controller (powder paper §2.2.3, Fig. 29): a lead-screw stepper
raises or lowers the mixing bowl to a shelf, with a limit switch at each shelf height.

Shelf 0 is the lowest and the home position. Positioning follows the same step-count plus
switch logic as the shelf guide (Fig. 24); §3.3 reports the bowl within 2 mm of each shelf.
"""
import math
from dataclasses import replace

from dispense_common import errors
from dispense_common.errors import FirmwareError
from shelf_weigher_node import motion
from sim_hardware.stepper import AxisJob, AxisParams, FirmwareCore, StepperAxis, arg_choice, arg_int

FW_VERSION = "1.0.0"

LIFT = AxisParams(
    name="lift",
    mm_per_step=8.0 / 400,  # assumption: 8 mm lead screw, half-stepped 200 steps/rev motor
    step_hz=2000.0,  # assumption: 40 mm/s, a typical speed for a screw lift of this size
    ramp_s={motion.TRAPEZOID: 0.3, motion.SCURVE: 0.45},  # assumption: like the guide, S 1.5x longer
    switches_mm=(0.0,),  # replaced by the shelf heights
    end_mm=(-10.0, 10.0),  # replaced: 10 mm beyond the lowest and the highest shelf
    switch_half_width_mm=2.0,  # powder paper §3.3: the bowl must be within 2 mm
    mass_kg=5.0,  # assumption: platform and bowl plus the rotor inertia seen through the screw
    friction_n=20.0,  # assumption: the load's weight and screw friction
    hold_force_n=2 * math.pi * 0.45 / 8e-3 * 0.3,  # assumption: NEMA-17 0.45 N m, 30 % screw efficiency
    corner_hz=800.0,  # assumption, as for the guide motor
    home_hz=500.0,  # assumption: homing at 10 mm/s, a quarter of cruise
    early_mm=1.0,  # assumption: as the guide's, a switch 1 mm early is a fault
)


class LiftFirmware(FirmwareCore):
    device_kind = "lift"

    def __init__(self, shelf_heights_mm, seed: int, start_mm: float | None = None, telem_hz: float = 5.0):
        super().__init__(seed, telem_hz)
        heights = tuple(float(h) for h in shelf_heights_mm)
        if list(heights) != sorted(heights) or len(heights) < 1:
            raise ValueError("shelf heights must be given lowest first")
        params = replace(LIFT, switches_mm=heights, end_mm=(heights[0] - 10.0, heights[-1] + 10.0))
        self.axis = StepperAxis(params, heights[0] if start_mm is None else start_mm)
        self.axes = {"lift": self.axis}
        self.commands.update({"ID": self._cmd_id, "STATUS": self._cmd_status, "HOME": self._cmd_home,
                              "MOVE": self._cmd_move})

    def at_shelf(self) -> int | None:
        """The shelf the bowl really stands at, idle (simulation only; the cell world asks)."""
        if self._job is not None:
            return None
        for k, closed in enumerate(self.axis.switches_closed()):
            if closed and abs(self.axis.x - self.axis.switch_true_mm[k]) <= self.axis.p.switch_half_width_mm:
                return k
        return None

    def truth(self) -> list[dict]:
        return []  # the lift delivers nothing itself

    def _cmd_id(self, req_id, args):
        return {"device": self.device_kind, "fw": FW_VERSION, "proto": "1",
                "shelves": str(len(self.axis.p.switches_mm))}

    def _cmd_status(self, req_id, args):
        steps, _, moving = self.axis_state("lift")
        shelf = self.axis.counted_slot() if self.axis.homed and not moving else -1
        return {"state": self.state_name(), "shelf": str(shelf), "mm": f"{steps * self.axis.p.mm_per_step:.2f}",
                "steps": str(steps), "homed": "1" if self.axis.homed else "0", "err": str(self._last_error)}

    def _cmd_home(self, req_id, args):
        self._check_idle()
        return self.start(AxisJob(req_id, "HOME", self._t, [self.axis.plan_home]))

    def _cmd_move(self, req_id, args):
        k = arg_int(args, "shelf", lo=0, hi=len(self.axis.p.switches_mm) - 1)
        profile = arg_choice(args, "profile", motion.PROFILES, motion.SCURVE)
        self._check_idle()
        if not self.axis.homed:
            raise FirmwareError(errors.NOT_HOMED, "send HOME first")
        mm = self.axis.p.mm_per_step
        return self.start(AxisJob(req_id, "MOVE", self._t, [lambda: self.axis.plan_move(k, profile)],
                                  {"shelf": str(k), "mm": f"{self.axis.nominal_steps(k) * mm:.2f}"}))

    def inject(self, kind: str, **params) -> None:
        if kind == "stall":
            self.axis.inject_stall(params.get("extra_load_n", 500.0), params.get("moves", 1))
        elif kind in ("switch_stuck_on", "switch_stuck_off"):
            self.axis.inject_stuck(int(params["switch"]), kind == "switch_stuck_on")
        else:
            raise ValueError(f"unknown fault kind {kind!r}")
