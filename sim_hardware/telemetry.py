"""How often a controller sends its periodic telemetry: `TELEM hz=<f> [idle_hz=<f>]`.

While a command runs the controller reports at `hz`. At rest nothing moves and the load cell
reads the same but for its noise, so it reports at `idle_hz` (default `hz`) and the link carries
what is news: a host of a dozen controllers, or a simulation running 60 times faster than real
time, otherwise spends most of its idle time on frames that say nothing new. The frames keep
`hz`'s grid, so the physics between them is stepped as before.
"""
import math


class TelemetryRate:
    def __init__(self, hz: float):
        self.hz = self.idle_hz = hz
        self._last = -math.inf  # controller time of the last frame sent

    def set(self, hz: float, idle_hz: float | None = None) -> dict[str, str]:
        """Apply a TELEM command (rates already range-checked); returns its ACK fields."""
        self.hz = hz
        self.idle_hz = hz if idle_hz is None else min(idle_hz, hz)
        self._last = -math.inf
        return {"hz": f"{self.hz:g}", "idle_hz": f"{self.idle_hz:g}"}

    def due(self, t: float, busy: bool) -> bool:
        """Whether the frame of grid point `t` is sent; a sent frame restarts the idle period."""
        if not busy and (self.idle_hz <= 0 or t - self._last < 1.0 / self.idle_hz - 1e-9):
            return False
        self._last = t
        return True
