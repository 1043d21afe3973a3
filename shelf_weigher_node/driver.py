"""Driver of one shelf's weighing controller (guide, retractable platform, discharge, spoon,
HX711 load cell), over any backend (see dispense_common.device).

Slot 0 is position A in front of the lift, slots 1..n the gallipots. All long commands share
one motion group. The `t` of a completion is the command's own duration in seconds.
"""
from dataclasses import dataclass, field

from dispense_common.device import Device, parse_reply


@dataclass(frozen=True)
class ShelfStatus:
    state: str  # idle | busy | fault | estop
    slot: int  # -1 while moving or not homed
    steps: int  # guide motor step count
    platform: str  # extended | retracted
    homed: bool
    grams: float  # load-cell reading
    err: int  # code of the last failure, 0 after RESET
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class AxisResult:
    """HOME, MOVE, EXTEND, RETRACT: the step count against the limit switch (Fig. 24)."""

    steps: int  # steps the motor made
    switch: bool  # the target limit switch was reached
    t: float
    expected: int = 0  # steps planned
    overshoot: bool = False  # the switch stopped the move before the planned steps
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class TareResult:
    grams: float
    counts: int  # HX711 counts taken as the new zero
    t: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class WeighResult:
    grams: float
    t: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class DoseResult:
    grams: float  # the controller's settled load-cell reading, not the ground truth
    t: float  # discharge time until the controller stopped
    teeth: int  # discharge gear teeth turned
    extra: dict = field(default_factory=dict)  # dose, settle_t and the discharge controller's report


@dataclass(frozen=True)
class PourResult:
    dose: str
    t: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class TagReply:
    tag: str  # the gallipot's identity tag
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class WeightSample:
    grams: float
    counts: int
    stable: bool
    t: float
    extra: dict = field(default_factory=dict)


def weight_sample(event) -> WeightSample:
    """Typed view of a W telemetry event."""
    return parse_reply(WeightSample, event.fields, command="W")


class ShelfWeigherDriver(Device):
    kind = "shelf_weigher"

    def status(self) -> ShelfStatus:
        return self._request("STATUS", ShelfStatus)

    def home(self, cancel=None, timeout_s=None) -> AxisResult:
        return self._run("HOME", AxisResult, cancel=cancel, timeout_s=timeout_s)

    def move_to(self, slot: int, profile: str = "scurve", on_event=None, cancel=None,
                timeout_s=None) -> AxisResult:
        return self._run("MOVE", AxisResult, on_event, cancel, timeout_s, slot=slot, profile=profile)

    def extend(self, cancel=None, timeout_s=None, **params) -> AxisResult:
        """Push the platform out (couples the discharge drive to the gallipot's base)."""
        return self._run("EXTEND", AxisResult, cancel=cancel, timeout_s=timeout_s, **params)

    def retract(self, cancel=None, timeout_s=None, **params) -> AxisResult:
        return self._run("RETRACT", AxisResult, cancel=cancel, timeout_s=timeout_s, **params)

    def tare(self, cancel=None, timeout_s=None) -> TareResult:
        return self._run("TARE", TareResult, cancel=cancel, timeout_s=timeout_s)

    def weigh(self, cancel=None, timeout_s=None) -> WeighResult:
        """The load cell's reading once it is stable."""
        return self._run("WEIGH", WeighResult, cancel=cancel, timeout_s=timeout_s)

    def span(self, reference_g: float, cancel=None, timeout_s=None) -> WeighResult:
        """Set the load cell's span so that what is on it reads reference_g (a test weight)."""
        return self._run("SPAN", WeighResult, cancel=cancel, timeout_s=timeout_s, ref=f"{reference_g:.3f}")

    def dose(self, target_g: float, mode: str, dose_id: str, on_event=None, cancel=None,
             timeout_s=None, **params) -> DoseResult:
        """Discharge until the controller's weighing loop reaches target_g. `params` are the
        controller's tuning values (rate_hz, fine_hz, lead_s, ..., no_gain_s: the controller's own
        no-weight-gain watchdog), passed through; timeout_s is how long the host waits."""
        return self._run("DOSE", DoseResult, on_event, cancel, timeout_s,
                         target=f"{target_g:.3f}", mode=mode, dose=dose_id, **params)

    def pour(self, dose_id: str, cancel=None, timeout_s=None) -> PourResult:
        """Flip the spoon over whatever is below (the bowl, if the lift is there)."""
        return self._run("POUR", PourResult, cancel=cancel, timeout_s=timeout_s, dose=dose_id)

    def read_tag(self) -> str:
        """Tag of the gallipot at the current slot."""
        return self._request("TAG", TagReply).tag

    def set_rates(self, sps: int | None = None, telemetry_hz: float | None = None,
                  idle_telemetry_hz: float | None = None) -> None:
        """Load-cell sample rate (HX711 datasheet: 10 or 80 SPS) and telemetry rates."""
        if sps is not None:
            self.backend.request("RATE", sps=sps)
        if telemetry_hz is not None:
            self.set_telemetry(telemetry_hz, idle_telemetry_hz)
