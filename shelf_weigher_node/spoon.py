"""Between doses a shelf's spoon must read empty.

Powder left in the spoon (a dose that failed half-way, powder that landed after the pour) or a
load cell that has drifted makes every later dose of the shelf refuse to start, and only a
person can mend it. So the shelf watches its load cell while no dose runs: a stable reading
outside the empty band for HOLD_S of the controller's time turns the spoon dirty, which the
shelf reports as a FAULT, and the master moves or fails the work waiting for the shelf instead
of sending it doses it will refuse. Once the spoon reads empty for HOLD_S again (someone has
emptied it), it is clean and the fault clears.
"""
from shelf_weigher_node.sequence import EMPTY_SPOON_BAND_G

# assumption: several times what a pour's ringing takes to fade (a spoon arm at 12 Hz with damping
# ratio 0.08 decays with a 0.17 s time constant, sim_hardware/loadcell.py) and the HX711's 400 ms
# settling at 10 SPS (datasheet), so one swing is no verdict.
HOLD_S = 2.0


class SpoonWatch:
    def __init__(self, band_g: float = EMPTY_SPOON_BAND_G, hold_s: float = HOLD_S):
        self.band_g = band_g
        self.hold_s = hold_s
        self.dirty = False
        self.grams = 0.0  # the reading that decided the last turn
        self._since: float | None = None  # controller time the reading crossed to the other side

    def push(self, t: float, grams: float, stable: bool, idle: bool) -> bool | None:
        """One weight sample (controller time t, s). True when the spoon has just turned dirty,
        False when it has just turned clean, None otherwise. Samples taken while a dose runs
        (idle False) or while the reading moves say nothing about a resting spoon."""
        if not idle or not stable or (abs(grams) > self.band_g) == self.dirty:
            self._since = None
            return None
        if self._since is None:
            self._since = t
        if t - self._since < self.hold_s:
            return None
        self.dirty, self.grams, self._since = not self.dirty, grams, None
        return self.dirty
