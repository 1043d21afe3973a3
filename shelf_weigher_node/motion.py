"""Stepper speed profiles of the powder cell: trapezoid and the parabolic S-curve of the powder
paper (§2.2.2, eqs. 6-11), in closed form.

No node plans or times a move: each controller does its own (a MOVE names only the target and
the profile, docs/serial_protocol.md). The simulated controllers (sim_hardware.stepper) drive
their axes' physics with these profiles, and guide_move states the guide's calibration on the
paper's Tables 2 and 4, which the tests check. Units: steps, seconds, steps/s. Pure: no ROS, no
I/O.
"""
import math
from dataclasses import dataclass

import numpy as np

SCURVE = "scurve"
TRAPEZOID = "trapezoid"
PROFILES = (SCURVE, TRAPEZOID)

# --- the guide (transverse) axis, calibrated on the measured times of Tables 2 and 4 ---------
# powder paper §3.4: the constant-speed pulse rate of both profiles is 3.125 kHz.
GUIDE_STEP_HZ = 3125.0
# Both tables fit T = d / v + ramp with the same v = 283.1 mm/s (least squares over B..F, worst
# residual 3.8 %), i.e. 283.1 / 3125 mm per step. That matches eq. 11 with half steps
# (theta_e = 0.9 deg) on a 5.77 mm pulley radius (a GT2 18-tooth pulley, 36 mm per turn).
GUIDE_MM_PER_STEP = 283.1 / 3125.0
# Fitted intercepts: Table 2 (trapezoid) 0.464 s = v / a; Table 4 (S-curve) 0.664 s = t2 of
# eqs. 6-8. Both give a peak acceleration near 0.6 m/s^2 (trapezoid 0.61, S-curve 1.5 v / t2 =
# 0.64): the same torque budget spent on a gentler start.
GUIDE_RAMP_S = {TRAPEZOID: 0.464, SCURVE: 0.664}
# Gallipot positions from the start A: Table 2 times x Table 3 speeds (B 19.2 ... F 89.4 cm).
GALLIPOT_MM = (0.0, 192.0, 364.0, 547.0, 715.0, 894.0)
# assumption: a shelf with more gallipots continues at the mean spacing of B..F (~17.5 cm).
GALLIPOT_PITCH_MM = (GALLIPOT_MM[-1] - GALLIPOT_MM[1]) / (len(GALLIPOT_MM) - 2)


def slot_positions_mm(n_gallipots: int) -> list[float]:
    """Slot 0 (A, in front of the lift) and gallipots 1..n along the guide, in mm."""
    positions = list(GALLIPOT_MM[: n_gallipots + 1])
    while len(positions) < n_gallipots + 1:
        positions.append(positions[-1] + GALLIPOT_PITCH_MM)
    return positions


@dataclass(frozen=True)
class Move:
    """One planned point-to-point move of `distance` steps (>= 0).

    The acceleration and the deceleration phase each last `ramp_s`; between them the axis
    cruises at `v_peak` for `cruise_s`. For the S-curve, ramp_s is t2 of eq. 6, t3 = ramp_s +
    cruise_s and t5 = t3 + ramp_s.
    """

    kind: str
    distance: float
    v_peak: float
    ramp_s: float
    cruise_s: float

    @property
    def duration(self) -> float:
        return 2.0 * self.ramp_s + self.cruise_s if self.distance > 0 else 0.0

    def _phases(self, t):
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        t3 = self.ramp_s + self.cruise_s
        return t, t3, t - t3

    def acceleration(self, t):
        """Steps/s^2 at time t (scalar or array)."""
        t, t3, u = self._phases(t)
        if self.distance <= 0:
            return np.zeros_like(t)
        if self.kind == TRAPEZOID:
            a = self.v_peak / self.ramp_s
            return np.where(t < self.ramp_s, a, np.where(t < t3, 0.0, -a))
        alpha, beta = self._alpha_beta()
        return np.where(t <= self.ramp_s, -alpha * t**2 + beta * t,  # eq. 6
                        np.where(t <= t3, 0.0, alpha * u**2 - beta * u))

    def velocity(self, t):
        """Steps/s at time t: the pulse rate, eq. 10 divided by A."""
        t, t3, u = self._phases(t)
        if self.distance <= 0:
            return np.zeros_like(t)
        v = self.v_peak
        if self.kind == TRAPEZOID:
            a = v / self.ramp_s
            return np.where(t < self.ramp_s, a * t, np.where(t < t3, v, v - a * u))
        alpha, beta = self._alpha_beta()
        return np.where(t <= self.ramp_s, -alpha / 3 * t**3 + beta / 2 * t**2,  # eq. 7
                        np.where(t <= t3, v, alpha / 3 * u**3 - beta / 2 * u**2 + v))

    def position(self, t):
        """Steps travelled at time t."""
        t, t3, u = self._phases(t)
        if self.distance <= 0:
            return np.zeros_like(t)
        v, r = self.v_peak, self.ramp_s
        if self.kind == TRAPEZOID:
            a = v / r
            return np.where(t < r, 0.5 * a * t**2,
                            np.where(t < t3, 0.5 * v * r + v * (t - r), v * (t3 - 0.5 * r) + v * u - 0.5 * a * u**2))
        alpha, beta = self._alpha_beta()
        s_t2 = -alpha / 12 * r**4 + beta / 6 * r**3
        s2 = v * (t3 - r) + s_t2  # eq. 9
        return np.where(t <= r, -alpha / 12 * t**4 + beta / 6 * t**3,  # eq. 8
                        np.where(t <= t3, v * (t - r) + s_t2,
                                 alpha / 12 * u**4 - beta / 6 * u**3 + v * u + s2))

    def _alpha_beta(self) -> tuple[float, float]:
        # Eqs. 6-7 with beta = alpha t2: v(t2) = alpha t2^3 / 6 must equal the cruise speed.
        alpha = 6.0 * self.v_peak / self.ramp_s**3
        return alpha, alpha * self.ramp_s


def plan_move(kind: str, distance: float, v_max: float, ramp_s: float) -> Move:
    """Plan a move of `distance` steps that cruises at `v_max` steps/s after a `ramp_s` ramp.

    A move too short to reach v_max keeps the same peak acceleration and never cruises:
    both profiles then peak at sqrt(distance * v_max / ramp_s) with a proportionally shorter ramp.
    """
    if kind not in PROFILES:
        raise ValueError(f"profile must be one of {PROFILES}, not {kind!r}")
    if v_max <= 0 or ramp_s <= 0:
        raise ValueError("v_max and ramp_s must be positive")
    distance = abs(float(distance))
    if distance == 0:
        return Move(kind, 0.0, 0.0, 0.0, 0.0)
    # A full ramp up and down covers v * ramp for either profile (the S-curve's is symmetric).
    if distance >= v_max * ramp_s:
        return Move(kind, distance, v_max, ramp_s, distance / v_max - ramp_s)
    v_peak = math.sqrt(distance * v_max / ramp_s)
    return Move(kind, distance, v_peak, ramp_s * v_peak / v_max, 0.0)


def guide_move(kind: str, distance_mm: float) -> Move:
    """A move of the shelf's guide axis over distance_mm, as the controller runs it."""
    return plan_move(kind, abs(distance_mm) / GUIDE_MM_PER_STEP, GUIDE_STEP_HZ, GUIDE_RAMP_S[kind])


def table(move: Move, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Time-position table (seconds, steps) sampled every dt, ending exactly at the move's end:
    what a pulse generator needs to emit the move, and the grid of the simulated axes."""
    if dt <= 0:
        raise ValueError("dt must be positive")
    n = max(2, int(math.ceil(move.duration / dt)) + 1)
    t = np.linspace(0.0, move.duration, n)
    return t, move.position(t)
