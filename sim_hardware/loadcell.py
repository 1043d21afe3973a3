"""Strain-gauge load cell read through an HX711 24-bit ADC.

The cell and whatever rests on it form a lightly damped mass-spring system: a load step or a
falling lump makes the reading ring before it settles (powder paper refs [23, 25]: load cells
respond underdamped). The HX711 converts at 10 or 80 samples/s; each output is an average over
its last four conversion periods, white noise, creep and zero drift are added, and the result is
quantised to 24-bit counts. The firmware converts counts to grams with its calibration factor
and shows them at the cell's display resolution.
"""
import math
from dataclasses import dataclass

import numpy as np

from dispense_common import errors
from dispense_common.errors import FirmwareError

STANDARD_G = 9.80665  # m/s^2, standard gravity (3rd CGPM, 1901)
ADC_BITS = 24
# HX711 datasheet: channel A at gain 128 spans +-0.5 * AVDD / 128, i.e. 2^24 counts over
# AVDD / 128, so counts per volt of bridge output = 2^24 * 128 / AVDD.
HX711_GAIN = 128
# HX711 datasheet: output data rate 10 or 80 SPS (RATE pin); input noise at gain 128 is
# 50 nV rms at 10 SPS and 90 nV rms at 80 SPS.
HX711_RATES = (10, 80)
HX711_NOISE_V = {10: 50e-9, 80: 90e-9}
# HX711 datasheet: output settling time 400 ms at 10 SPS and 50 ms at 80 SPS, four conversion
# periods; modelled as a moving average over the last four periods.
HX711_SETTLING_PERIODS = 4
# assumption: typical HX711 breakout with its regulator set to AVDD = 4.3 V (datasheet example).
HX711_AVDD_V = 4.3
# Substeps per conversion period for the spring dynamics; enough to resolve ringing up to ~40 Hz
# at 10 SPS.
_SUBSTEPS = 8


@dataclass(frozen=True)
class LoadCellParams:
    capacity_g: float
    rated_output_mv_v: float  # bridge output at capacity per volt of excitation
    resolution_g: float  # display step of the firmware's reading
    natural_hz: float  # the cell plus its pan or spoon, as a spring-mass system
    damping_ratio: float
    dead_load_g: float  # pan or spoon resting on the cell, removed by TARE
    offset_counts: int  # bridge imbalance at no load
    creep_fraction: float  # reading rises by this fraction of a held load ...
    creep_tau_s: float  # ... with this time constant
    zero_drift_g_per_s: float

    @property
    def counts_per_g(self) -> float:
        volts_per_g = self.rated_output_mv_v * 1e-3 * HX711_AVDD_V / self.capacity_g
        return volts_per_g * 2**ADC_BITS * HX711_GAIN / HX711_AVDD_V

    def noise_g(self, sps: int) -> float:
        volts_per_g = self.rated_output_mv_v * 1e-3 * HX711_AVDD_V / self.capacity_g
        return HX711_NOISE_V[sps] / volts_per_g


# The powder cell's weighing element: 1 kg, shown at 0.01 g (powder paper §2.2.2).
# Its noise follows from the HX711 at 1 mV/V: 0.012 g rms at 10 SPS, 0.021 g at 80 SPS.
POWDER_CELL = LoadCellParams(
    capacity_g=1000.0,
    rated_output_mv_v=1.0,  # assumption: common 1 kg bar cell, 1.0 mV/V
    resolution_g=0.01,  # powder paper §2.2.2: "up to 1 kg, with a resolution of 0.01 g"
    natural_hz=12.0,  # assumption: 3D-printed spoon arm on a bar cell, tens of grams moving
    damping_ratio=0.08,  # assumption: undamped metal/printed structure, refs [23, 25] underdamped
    dead_load_g=20.0,  # assumption: the medicine spoon
    offset_counts=8000,  # assumption: bridge imbalance of a few uV
    creep_fraction=2.5e-4,  # assumption: OIML R60 class C3 creep, 0.025 % of load in 30 min
    creep_tau_s=600.0,  # assumption: creep mostly complete within the 30 min test window
    zero_drift_g_per_s=1e-5,  # assumption: ~0.04 g/h warm-up drift of a small bar cell
)

# The herb pan's TAL220 5 kg cell (herb paper §2.1) on the same HX711.
TAL220_5KG = LoadCellParams(
    capacity_g=5000.0,
    rated_output_mv_v=1.0,  # TAL220 datasheet: rated output 1.0 +- 0.15 mV/V
    resolution_g=0.1,  # assumption: shown to 0.1 g, the herb paper's checking scale (§3.2)
    natural_hz=6.0,  # assumption: heavier pan (~200 g) on a stiffer 5 kg bar
    damping_ratio=0.05,  # assumption: aluminium pan, no damper
    dead_load_g=200.0,  # assumption: the weighing pan
    offset_counts=8000,  # assumption: as the powder cell's, a bridge imbalance of a few uV
    creep_fraction=5e-4,  # assumption: TAL220 datasheet creep 0.05 % F.S. over 30 min, as of load
    creep_tau_s=600.0,  # assumption: as the powder cell's, creep mostly complete within 30 min
    zero_drift_g_per_s=5e-5,  # assumption: the powder cell's drift scaled by capacity (5 kg / 1 kg)
)


class LoadCell:
    """One load cell + HX711. Time advances only through step(); all randomness comes from rng."""

    def __init__(self, params: LoadCellParams, rng: np.random.Generator, sps: int = 10):
        self.params = params
        self.rng = rng
        self.calibration = params.counts_per_g  # the firmware's factor; calibrated exactly
        self.span = 1.0  # the cell's sensitivity over the one it was calibrated at (see inject_span)
        self._omega = 2 * math.pi * params.natural_hz
        self._load = params.dead_load_g  # true static mass on the cell (g)
        self._y = self._load  # spring output, grams-equivalent
        self._yd = 0.0
        self._creep = params.creep_fraction * self._load
        self._drift = 0.0
        self._drift_rate = params.zero_drift_g_per_s
        self._spike_g = 0.0
        self._spike_left = 0
        self._zero = float(params.offset_counts + (self._load + self._creep) * self.calibration)
        self.set_rate(sps)
        self._counts = self._to_counts(self._y)

    # --- configuration ------------------------------------------------------------------
    def set_rate(self, sps: int) -> None:
        if sps not in HX711_RATES:
            raise ValueError(f"HX711 runs at {HX711_RATES} samples/s, not {sps}")
        self.sps = sps
        self.period = 1.0 / sps
        self._h = self.period / _SUBSTEPS
        self._transition = _underdamped_transition(self._omega, self.params.damping_ratio, self._h)
        self.restart_conversions()

    def restart_conversions(self) -> None:
        """Start a fresh conversion on the current signal (what pulsing PD_SCK does), so a
        command can run on its own sample grid."""
        self._phase = 0.0
        self._acc = 0.0
        self._window = [self._y] * HX711_SETTLING_PERIODS
        self.new_samples = 0

    # --- loads --------------------------------------------------------------------------
    @property
    def true_load(self) -> float:
        """True static mass on the cell, grams (dead load included)."""
        return self._load

    def set_true_load(self, grams: float) -> None:
        self._load = float(grams)

    def add_mass(self, grams: float, impact_m_s: float = 0.0) -> None:
        """Put `grams` on the cell at once; a lump landing at impact_m_s also kicks the spring."""
        self._load += grams
        self._yd += self._omega**2 * grams * impact_m_s / STANDARD_G

    # --- faults (simulation only) -------------------------------------------------------
    def inject_spike(self, grams: float, samples: int = 1) -> None:
        """Add `grams` to the next `samples` conversions (an electrical glitch)."""
        self._spike_g, self._spike_left = grams, samples

    @property
    def spike_pending(self) -> int:
        """Conversions an injected spike has still to reach."""
        return self._spike_left

    def inject_span(self, fraction: float) -> None:
        """The cell now gives `fraction` more output per gram than when it was calibrated (an
        overload, a knock or ageing of the gauges), so every load reads that much heavy."""
        self.span *= 1.0 + fraction

    def adjust_span(self, reading_g: float, reference_g: float) -> None:
        """The firmware's span calibration (SPAN): the load now read as reading_g is a test weight
        of reference_g, so the factor is scaled to read it so. Raises FirmwareError OUT_OF_RANGE for
        a reading so far off (assumption: 20 %) that the cell is broken or holds no test weight."""
        if not 0.8 <= reading_g / reference_g <= 1.2:
            raise FirmwareError(errors.OUT_OF_RANGE, f"reads {reading_g:.2f} g for a {reference_g:g} g test weight: "
                                                     "not adjusted")
        self.calibration *= reading_g / reference_g

    def inject_drift(self, g_per_s: float) -> None:
        self._drift_rate = self.params.zero_drift_g_per_s + g_per_s

    # --- time ---------------------------------------------------------------------------
    def step(self, dt: float, inflow_g_per_s: float = 0.0, impact_m_s: float = 0.0) -> None:
        """Advance dt seconds while powder lands at a steady inflow (its impact pushes too)."""
        force_g = inflow_g_per_s * impact_m_s / STANDARD_G
        while dt > 1e-12:
            h = min(dt, self._h, self.period - self._phase)
            self._substep(h, inflow_g_per_s, force_g)
            dt -= h

    def _substep(self, h: float, inflow: float, force_g: float) -> None:
        p = self.params
        self._load += inflow * h
        target = self._load + force_g - 0.5 * inflow * h  # input held at the substep's midpoint
        y0 = self._y
        e, ed = y0 - target, self._yd
        if e * e + ed * ed > 1e-18:
            k, c, s, sigma, wd = self._transition if h == self._h else _underdamped_transition(
                self._omega, p.damping_ratio, h)
            b = (ed + sigma * e) / wd
            self._y = target + k * (e * c + b * s)
            self._yd = k * (ed * c - (sigma * b + e * wd) * s)
        self._creep += (p.creep_fraction * self._load - self._creep) * (1.0 - math.exp(-h / p.creep_tau_s))
        self._drift += self._drift_rate * h
        self._acc += 0.5 * (y0 + self._y) * h
        self._phase += h
        if self._phase >= self.period - 1e-12:
            self._convert()

    def _convert(self) -> None:
        self._window.pop(0)
        self._window.append(self._acc / self._phase)
        self._acc = 0.0
        self._phase = 0.0
        value = sum(self._window) / len(self._window) + self._creep + self._drift
        value += self.rng.normal(0.0, self.params.noise_g(self.sps))
        if self._spike_left > 0:
            value += self._spike_g
            self._spike_left -= 1
        self._counts = self._to_counts(value)
        self.new_samples += 1

    def _to_counts(self, grams: float) -> int:
        raw = round(self.params.offset_counts + grams * self.params.counts_per_g * self.span)
        return int(min(max(raw, -(2 ** (ADC_BITS - 1))), 2 ** (ADC_BITS - 1) - 1))

    # --- readout ------------------------------------------------------------------------
    def sample(self) -> tuple[int, float]:
        """Latest conversion: (raw counts, grams after tare at the display resolution)."""
        res = self.params.resolution_g
        grams = (self._counts - self._zero) / self.calibration
        return self._counts, round(round(grams / res) * res, 6)

    def tare(self, counts: float | None = None) -> None:
        """Zero the reading at `counts` (e.g. a settled average) or at the latest conversion."""
        self._zero = float(self._counts if counts is None else counts)

    def counts_of(self, grams: float) -> float:
        """Counts that read `grams` with the present tare."""
        return self._zero + grams * self.calibration


def _underdamped_transition(omega: float, zeta: float, h: float):
    """Exact free response of e'' + 2 zeta omega e' + omega^2 e = 0 over h, as the factors
    (decay, cos, sin, sigma, omega_d) used in LoadCell._substep."""
    sigma = zeta * omega
    wd = omega * math.sqrt(1.0 - zeta**2)
    return math.exp(-sigma * h), math.cos(wd * h), math.sin(wd * h), sigma, wd
