"""Between doses a shelf's spoon must read empty.

Powder left in the spoon (a dose that failed half-way, powder that landed after the pour) makes
every later dose of the shelf refuse to start, and only a person can mend it. So the shelf
watches its load cell while no dose runs: a stable reading off the empty spoon's for HOLD_S of
the controller's time turns the spoon dirty, which the shelf reports as a FAULT, and the master
moves or fails the work waiting for the shelf instead of sending it doses it will refuse. Once
the spoon reads empty for HOLD_S again (someone has emptied it), it is clean and the fault clears.

A load cell's zero also drifts while it rests (warm-up, temperature), slowly, where powder comes
in steps. As weighing instruments do (OIML R76-1 §4.5.7, zero-tracking), the watch follows what
changes no faster than ZERO_TRACK_G_PER_S as the empty spoon's reading (zero_g); a dose begins
with a tare, after which zero_g starts again from 0.
"""
from shelf_weigher_node.sequence import EMPTY_SPOON_BAND_G

# assumption: several times what a pour's ringing takes to fade (a spoon arm at 12 Hz with damping
# ratio 0.08 decays with a 0.17 s time constant, sim_hardware/loadcell.py) and the HX711's 400 ms
# settling at 10 SPS (datasheet), so one swing is no verdict.
HOLD_S = 2.0
# OIML R76-1 allows zero-tracking up to 0.5 e per second; a tenth of that at the powder cell's
# e = 0.01 g (powder paper §2.2.2) still follows a warm-up drift fifty times the simulated cell's
# (~0.04 g/h, sim_hardware/loadcell.py), while a spoonful of residue, which lands at once, stands.
ZERO_TRACK_G_PER_S = 0.0005


class SpoonWatch:
    def __init__(self, band_g: float = EMPTY_SPOON_BAND_G, hold_s: float = HOLD_S,
                 track_g_per_s: float = ZERO_TRACK_G_PER_S):
        self.band_g = band_g
        self.hold_s = hold_s
        self.track_g_per_s = track_g_per_s
        self.dirty = False
        self.zero_g = 0.0  # what the empty spoon reads now, drift included
        self._since: float | None = None  # controller time the reading crossed to the other side
        self._t_last: float | None = None  # last resting sample, for the tracking rate

    def tared(self) -> None:
        """The controller's zero was set again (each dose tares the spoon)."""
        self.zero_g, self._t_last = 0.0, None

    def push(self, t: float, grams: float, stable: bool, idle: bool) -> bool | None:
        """One weight sample (controller time t, s). True when the spoon has just turned dirty,
        False when it has just turned clean, None otherwise. Samples taken while a dose runs
        (idle False) or while the reading moves say nothing about a resting spoon."""
        if not idle or not stable:
            self._since = self._t_last = None
            return None
        if not self.dirty and self._t_last is not None:
            step = self.track_g_per_s * max(t - self._t_last, 0.0)
            self.zero_g += min(max(grams - self.zero_g, -step), step)
        self._t_last = t
        if (abs(grams - self.zero_g) > self.band_g) == self.dirty:
            self._since = None
            return None
        if self._since is None:
            self._since = t
        if t - self._since < self.hold_s:
            return None
        self.dirty, self._since = not self.dirty, None
        return self.dirty
