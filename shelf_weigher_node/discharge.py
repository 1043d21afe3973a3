"""Discharge controllers of the powder cell, stepped once per load-cell sample. Pure.

Each controller takes update(t, grams) with the sample's time (s since the dose started) and
tared reading, and returns the Drive for the discharge motor until the next sample. The
controller runs inside the shelf controller (sim_hardware.shelf_firmware runs the same code);
the node chooses one and its parameters per dose, and keeps the InflightLearner.

- ConstantSpeed: the powder paper's weighing control (Fig. 27): turn at a constant rate until the
  reading reaches the target, then stop.
- CoarseFine: ours, as industrial batch weighers do it: fast until a learned cut-off before the
  target, slow until the target less the learned in-flight mass, motor off until the reading
  is stable, then short top-up bursts while short. A dose under SMALL_DOSE_G runs at
  SMALL_DOSE_HZ throughout.
"""
import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Drive:
    """Discharge motor command until the next sample: step rate (0 = stopped), and for a
    top-up burst the most steps it may still make."""

    rate_hz: float = 0.0
    steps: float = math.inf


STOP = Drive(0.0)


class StableReading:
    """Stable-reading gate: the newest window_s of samples is stable when the means of its older
    and newer halves differ by at most band_g (noise averages out, a trickle or a ring does not)."""

    def __init__(self, window_s: float = 0.4, band_g: float = 0.02):
        self.window_s = window_s
        self.band_g = band_g
        self._samples: deque = deque()

    def reset(self) -> None:
        self._samples.clear()

    def push(self, t: float, grams: float) -> bool:
        self._samples.append((t, grams))
        while self._samples and t - self._samples[0][0] > self.window_s:
            self._samples.popleft()
        return self.stable

    @property
    def stable(self) -> bool:
        s = self._samples
        if len(s) < 4 or s[-1][0] - s[0][0] < self.window_s * 0.95:
            return False
        values = [g for _, g in s]
        half = len(values) // 2
        older = sum(values[:half]) / half
        newer = sum(values[half:]) / (len(values) - half)
        return abs(newer - older) <= self.band_g

    @property
    def value(self) -> float:
        return sum(g for _, g in self._samples) / len(self._samples) if self._samples else math.nan


PAPER_RATE_HZ = 100.0  # powder paper §4: the discharge motor at 100 Hz
# What CoarseFine assumes of a powder before it has taught anything (InflightLearner's defaults):
# the safe side, cutting early. A long lead, and for the fresh rate the element's geometric
# maximum at the 400 Hz motor limit (assumption: 15 x 8 mm pocket, ~1.1 mm per tooth, 16 teeth/s,
# 0.7 g/mL).
COLD_LEAD_S, COLD_INFLIGHT_S, COLD_FRESH_G_PER_S = 3.0, 0.5, 1.5


class ConstantSpeed:
    """Powder paper Fig. 27: constant speed until the reading reaches the target."""

    name = "constant"

    def __init__(self, target_g: float, rate_hz: float = PAPER_RATE_HZ):
        self.target_g = target_g
        self.rate_hz = rate_hz
        self.done = False
        self.stop_g = math.nan

    def update(self, t: float, grams: float) -> Drive:
        if not self.done and grams >= self.target_g:
            self.done, self.stop_g = True, grams
        return STOP if self.done else Drive(self.rate_hz)

    def report(self) -> dict:
        return {"stop_g": self.stop_g}


class _Window:
    """The readings of the last window_s, fitted by least squares around the newest sample:
    rates free of the noise of single samples, and a smoothed reading free of the bias of
    acting on the first sample that happens to cross a threshold."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._samples: deque = deque()

    def push(self, t: float, grams: float) -> None:
        self._samples.append((t, grams))
        while t - self._samples[0][0] > self.window_s:
            self._samples.popleft()

    @property
    def span_s(self) -> float:
        return self._samples[-1][0] - self._samples[0][0] if self._samples else 0.0

    def median(self) -> float:
        return float(np.median([g for _, g in self._samples]))

    def fit(self) -> tuple[float, float]:
        """(reading, rate) of the least-squares line at the newest sample; NaNs if too few."""
        if len(self._samples) < 3:
            return math.nan, math.nan
        data = np.asarray(self._samples, dtype=float)
        rate, level = np.polyfit(data[:, 0] - data[-1, 0], data[:, 1], 1)
        return float(level), float(rate)


def fit_breakpoint(samples: list, t0: float, step_s: float = 0.05, margin_s: float = 0.75) -> float:
    """Time after t0 at which the readings' rate drops (a continuous two-slope least-squares fit
    over a grid of breakpoints, each at least margin_s from the data's ends); NaN unless the
    rate after the bend is under half the rate before it."""
    if len(samples) < 8:
        return math.nan
    data = np.asarray(samples, dtype=float)
    tau, g = data[:, 0] - t0, data[:, 1]
    best, best_sse, best_coef = math.nan, math.inf, None
    for brk in np.arange(margin_s, tau[-1] - margin_s, step_s):
        basis = np.column_stack([np.ones_like(tau), np.minimum(tau, brk), np.maximum(tau - brk, 0.0)])
        coef, *_ = np.linalg.lstsq(basis, g, rcond=None)
        sse = float(np.sum((basis @ coef - g) ** 2))
        if sse < best_sse:
            best, best_sse, best_coef = float(brk), sse, coef
    if best_coef is None or not best_coef[1] > 2.0 * max(best_coef[2], 0.0):
        return math.nan
    return best


class CoarseFine:
    """Coarse/fine feeding with learned in-flight compensation, a stable-reading gate and top-ups.

    Powder leaving the element reaches the spoon lead_s later (pipe, fall, reading lag), so when
    the coarse feed is cut, coarse_rate x lead_s is still on its way: the cut comes that much
    plus fine_g below the target. Until the coarse stream has landed for a whole window, all
    that was released counts as in flight at the learned fresh rate (safe side). Once the coarse
    stream has landed, the fine feed stops when the smoothed reading is fine_rate x inflight_s
    below the target: what the pipe still lets through after the stop; a fine phase that finds
    itself far short goes back to coarse. lead_s, inflight_s and fresh_g_per_s are learned per
    powder (InflightLearner); rates are measured from the readings, so the compensation follows
    the powder's slow-down during a dose. After the stop the motor stays off until the reading
    is stable and lead_s has passed (the pipe's slide after a stop), settle_s at least; a settled
    reading more than tolerance_g short gets a top-up burst sized by the same model.

    Part of the cut's margin is not fine_g: the lead learnt from the bend after the cut runs long
    (1.9 s on average against the reference powder's 1.7 s transit in the simulation), so at a
    cut on a measured landing rate the in-flight estimate is about 0.15 g high. An unbiased lead
    needs that margin named instead (bench/powder.py, the counted make-up tried).
    """

    name = "coarse_fine"
    # A dose smaller than what the pipe holds of the fine stream, plus the first tenth of a
    # second of the coarse one, is overdosed by the pipe's contents landing after the stop
    # (0.3 g doses ended 0.52-0.71 g in the pharmacy benchmark, docs/performance.md). Under a
    # gram the whole dose runs at a slow rate, so the pipe holds little at the stop: 0.3 g doses
    # of the reference powder (12 over seeds 11, 0, 1, 2, dosed as bench.powder doses) came out
    # +0.055 g on average and +0.155 g at worst at 25 Hz, +0.031 g and +0.062 g at 12.5 Hz, in
    # 2.5 s more. Such a dose says so in its report (`small`); the learner, whose figures are
    # the coarse stream's, leaves it out.
    SMALL_DOSE_G, SMALL_DOSE_HZ = 1.0, 12.5
    RESUME_G = 0.1  # a fine phase this much further short than fine_g goes back to coarse
    COARSE_WINDOW_S = 2.0  # long enough to average over the clumps of a sticky powder
    MIN_BURST_S, MAX_BURST_S = 0.2, 2.0

    def __init__(self, target_g: float, coarse_hz: float = 400.0, fine_hz: float = 25.0,
                 fine_g: float = 0.15, lead_s: float = COLD_LEAD_S, inflight_s: float = COLD_INFLIGHT_S,
                 fresh_g_per_s: float = COLD_FRESH_G_PER_S, settle_s: float = 0.3, tolerance_g: float = 0.03,
                 max_topups: int = 4, window_s: float = 0.6, band_g: float = 0.02):
        self.target_g = target_g
        self.small = target_g < self.SMALL_DOSE_G
        if self.small:
            coarse_hz = fine_hz = min(fine_hz, self.SMALL_DOSE_HZ)
        self.coarse_hz, self.fine_hz = coarse_hz, fine_hz
        self.fine_g, self.lead_s, self.inflight_s = fine_g, lead_s, inflight_s
        self._release_g_per_s = fresh_g_per_s
        self.settle_s, self.tolerance_g = settle_s, tolerance_g
        self.max_topups = max_topups
        self.gate = StableReading(window_s, band_g)
        self._coarse = _Window(self.COARSE_WINDOW_S)
        self._fine = _Window(1.0)
        self._recent = _Window(0.3)
        self._since_cut: list = []  # readings after the cut, for the lead fit
        self.phase = "coarse"
        self.done = False
        self.topups = 0
        self.fresh_seen_g_per_s = math.nan  # average landing rate of a first run cut blind
        self.coarse_g_per_s = math.nan  # at the cut-off
        self.fine_g_per_s = math.nan  # once the coarse stream has landed
        self.lead_seen_s = math.nan  # cut-off to the bend where the coarse stream ends landing
        self.stop_g = math.nan  # smoothed reading when the fine feed stopped
        self.stop_s = math.nan
        self.first_settled_g = math.nan  # settled reading before any top-up
        self.settled_g = math.nan
        self._t_coarse = 0.0  # the coarse feed (re)started
        self._coarse_from_g = 0.0  # smoothed reading then
        self._t_cut = math.nan
        self._t_quiet = 0.0
        self._burst_left = 0.0
        self._t_prev = 0.0

    def update(self, t: float, grams: float) -> Drive:
        dt, self._t_prev = t - self._t_prev, t
        if self.phase == "coarse":
            self._coarse.push(t, grams)
            if self._smoothed(t, grams) < self.target_g - self.fine_g - self._coarse_in_flight(t):
                return Drive(self.coarse_hz)
            self.coarse_g_per_s = self._coarse.fit()[1]
            self.phase, self._t_cut, self._since_cut = "fine", t, []
            self._fine = _Window(1.0)
        if self.phase == "fine":
            return self._fine_feed(t, grams)
        if self.phase == "burst":
            self._burst_left -= self.fine_hz * dt
            if self._burst_left > 0:
                return Drive(self.fine_hz, self._burst_left)
            return self._quiet(t)
        if self.phase == "settle" and t - self._t_quiet >= self.settle_s and self.gate.push(t, grams):
            # After a stop the pipe slides on for up to its whole transit time, and a fine-feed
            # trickle is too slow for the gate's band to see: until lead_s has passed, a stable
            # reading may still grow, and a top-up or "done" decided on it would be misjudged.
            if t - self._t_quiet >= self.lead_s:
                return self._decide()
        return STOP

    def _smoothed(self, t: float, grams: float) -> float:
        """Median of the last few tenths of a second, carried forward by the coarse rate (a
        falling lump rings the spoon; neither one ringing sample nor a glitch may end a phase,
        and a long line would run ahead of a stream that is slowing down)."""
        self._recent.push(t, grams)
        if self._recent.span_s < 0.5 * self._recent.window_s:
            return grams
        rate = self._coarse.fit()[1] if self._coarse.span_s >= 0.5 * self._coarse.window_s else 0.0
        return self._recent.median() + max(rate, 0.0) * 0.5 * self._recent.span_s

    def _coarse_in_flight(self, t: float) -> float:
        """Grams the coarse stream still has on its way: its landing rate times lead_s, once it
        has been landing for a whole window; before that, all released so far at the fresh rate
        that has not yet landed."""
        running = t - self._t_coarse
        if running < self.lead_s + self._coarse.window_s:
            # Released so far at the prior rate, less what has landed of it: once the stream lands
            # a blind run need not count all of the last lead_s as still on its way. (After a
            # resume the first landings are the fine feed's, at most fine rate x lead_s, about
            # 0.08 g on the reference powder: inside the fine_g margin.)
            landed = max(self._recent.median() - self._coarse_from_g, 0.0)
            return min(self._release_g_per_s * min(running, self.lead_s),
                       max(self._release_g_per_s * running - landed, 0.0))
        rate = self._coarse.fit()[1]
        self._release_g_per_s = max(rate, 0.0)  # the best guess should the coarse feed resume
        return self._release_g_per_s * self.lead_s

    def _fine_feed(self, t: float, grams: float) -> Drive:
        since_cut = t - self._t_cut
        self._since_cut.append((t, grams))
        if since_cut < self.lead_s:
            # The coarse stream is still landing: only the target itself stops the feed.
            self._coarse.push(t, grams)
            level = self._smoothed(t, grams)
            if level < self.target_g:
                return Drive(self.fine_hz)
        else:
            self._fine.push(t, grams)
            level = grams
            if self._fine.span_s >= 0.5 * self._fine.window_s:
                level, slope = self._fine.fit()
                self.fine_g_per_s = max(slope, 0.0)
                if self.target_g - level > self.fine_g + self.RESUME_G:
                    self._learn_lead(since_cut)
                    # The coarse run's stream has landed: its average rate bounds the next run's.
                    self._release_g_per_s = min(self._release_g_per_s, self._run_yield(level))
                    self.phase, self._t_coarse, self._coarse_from_g = "coarse", t, level
                    self._coarse = _Window(self.COARSE_WINDOW_S)
                    return Drive(self.coarse_hz)
            inflight = self.fine_g_per_s * self.inflight_s if math.isfinite(self.fine_g_per_s) else 0.0
            if level < self.target_g - inflight:
                return Drive(self.fine_hz)
        self.stop_g, self.stop_s = level, t
        self._learn_lead(since_cut)
        return self._quiet(t)

    def _run_yield(self, level: float) -> float:
        """Average landing rate of the coarse run just ended, once its stream has landed. The bed
        only compacts while the element turns, so the release rate does not rise during a dose
        and this bounds the next run's. A first run cut before its landing rate was measured
        ran on the fresh-rate prior: its average is what that prior should have been."""
        coarse_s = self._t_cut - self._t_coarse
        rate = max(level - self._coarse_from_g, 0.0) / coarse_s if coarse_s > 0 else math.nan
        blind = coarse_s < self.lead_s + self._coarse.window_s
        if self._t_coarse == 0.0 and blind and math.isnan(self.fresh_seen_g_per_s):
            self.fresh_seen_g_per_s = rate
        return rate

    def _learn_lead(self, since_cut: float) -> None:
        if since_cut >= self.lead_s:
            self._run_yield(self._since_cut[-1][1])
        if since_cut >= self.lead_s + 0.45:  # enough fine-rate readings to locate the bend
            self.lead_seen_s = fit_breakpoint(self._since_cut, self._t_cut)

    def _quiet(self, t: float) -> Drive:
        self.phase, self._t_quiet = "settle", t
        self.gate.reset()
        return STOP

    def _decide(self) -> Drive:
        self.settled_g = self.gate.value
        if math.isnan(self.first_settled_g):
            self.first_settled_g = self.settled_g
        deficit = self.target_g - self.settled_g
        if deficit <= self.tolerance_g or self.topups >= self.max_topups:
            self.done, self.phase = True, "done"
            return STOP
        # A burst moves the pipe on for its own length plus the slide after it, at the fine rate.
        run_s = 0.0
        if self.fine_g_per_s > 0:
            run_s = (deficit - 0.5 * self.tolerance_g) / self.fine_g_per_s - self.inflight_s
        self.topups += 1
        self.phase = "burst"
        self._burst_left = min(max(run_s, self.MIN_BURST_S), self.MAX_BURST_S) * self.fine_hz
        return Drive(self.fine_hz, self._burst_left)

    def report(self) -> dict:
        return {"cut_s": self._t_cut, "stop_s": self.stop_s, "stop_g": self.stop_g,
                "first_settled_g": self.first_settled_g, "fresh_g_per_s": self.fresh_seen_g_per_s,
                "coarse_g_per_s": self.coarse_g_per_s, "fine_g_per_s": self.fine_g_per_s,
                "lead_seen_s": self.lead_seen_s, "topups": self.topups, "small": int(self.small)}


CONTROLLERS = {ConstantSpeed.name: ConstantSpeed, CoarseFine.name: CoarseFine}


class InflightLearner:
    """Per powder: what CoarseFine needs to know about the powder's way to the spoon, learned by
    exponential averaging from each dose's report: the transport delay lead_s, the after-stop
    in-flight time inflight_s (settled result against the reading at the stop, per g/s of fine
    flow) and the fresh coarse rate. to_dict/from_dict for the node's storage
    (shelf_weigher_node.learner_file)."""

    def __init__(self, gain: float = 0.3, default_lead_s: float = COLD_LEAD_S,
                 default_inflight_s: float = COLD_INFLIGHT_S, default_fresh_g_per_s: float = COLD_FRESH_G_PER_S):
        self.gain = gain
        self.default = {"lead_s": default_lead_s, "inflight_s": default_inflight_s,
                        "fresh_g_per_s": default_fresh_g_per_s}
        self.table: dict[str, dict] = {}

    def params(self, powder: str) -> dict:
        entry = self.table.get(powder, {})
        return {key: entry.get(key, value) for key, value in self.default.items()}

    def update(self, powder: str, report: dict) -> dict:
        """Learn from one CoarseFine report (values as numbers or wire strings; other fields of a
        DOSE reply are ignored; a small dose, run slow throughout, teaches nothing of the coarse
        stream). Returns the powder's new parameters."""
        if str(report.get("small", "0")) == "1":
            return self.params(powder)
        r = {key: float(report.get(key, math.nan)) for key in ("lead_seen_s", "fine_g_per_s", "stop_g",
                                                               "first_settled_g", "fresh_g_per_s")}
        current = self.params(powder)
        entry = dict(self.table.get(powder, {"n": 0}))

        def learn(key, observed, replaces_default=False):
            # One dose moves a value by at most a quarter of itself, so a misread dose cannot
            # derail it. The transport delay and the fresh rate are read directly off a dose,
            # so their first reading replaces the generic, deliberately slow default.
            if not (math.isfinite(observed) and observed > 0):
                return
            if replaces_default and key not in entry:
                entry[key] = observed
                return
            step = self.gain * (observed - current[key])
            entry[key] = current[key] + max(-0.25 * current[key], min(0.25 * current[key], step))

        learn("lead_s", r["lead_seen_s"], replaces_default=True)
        learn("fresh_g_per_s", r["fresh_g_per_s"], replaces_default=True)
        if r["fine_g_per_s"] > 0 and math.isfinite(r["stop_g"]) and math.isfinite(r["first_settled_g"]):
            learn("inflight_s", max(0.0, r["first_settled_g"] - r["stop_g"]) / r["fine_g_per_s"])
        entry["n"] = entry.get("n", 0) + 1
        self.table[powder] = entry
        return self.params(powder)

    def to_dict(self) -> dict:
        """What was learned, per powder; the gain and the defaults are the code's, not state."""
        return {"table": {k: dict(v) for k, v in self.table.items()}}

    @classmethod
    def from_dict(cls, data, **settings) -> "InflightLearner":
        """A learner with what to_dict() gave; ValueError, naming the entry, for anything else
        (a learned value that is not a positive number would drive the discharge wrongly)."""
        table = data.get("table") if isinstance(data, dict) else None
        if not isinstance(table, dict):
            raise ValueError("no table of powders")
        learner = cls(**settings)
        for powder, entry in table.items():
            if not isinstance(entry, dict) or not set(entry) <= {*learner.default, "n"}:
                raise ValueError(f"{powder}: {entry!r} is not a powder's learned parameters")
            for key, value in entry.items():
                number = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                if not number or value < 0 or (value == 0 and key != "n"):
                    raise ValueError(f"{powder}: {key} {value!r} is not a positive number")
            learner.table[powder] = dict(entry)
        return learner
