"""A gallipot on its base: stock, gear-push discharge element, discharge pipe and the fall into
the medicine spoon (powder paper §2.1.2).

Per tooth of the gear-push element a pocket of the element's cross-section (15 mm x 8 mm) is
filled from the hopper chute and pushed over the lip into the discharge pipe. What reaches the
spoon, and when:
- pocket load = swept volume x bulk density x fill x slow-down x supply, with a per-tooth spread;
  pockets fill less when they pass the inlet faster (fill = 1 - exp(-t_pass / fill_time));
- slow-down: the powder bed above the element compacts as teeth turn, so the grams per tooth
  fall towards a floor (Table 6: 0.27 g/s at 3 g down to 0.19 g/s at 15 g); coupling the
  element (EXTEND) loosens the bed again;
- a sticky fraction clings to the pipe wall and breaks off as a clump that lands as one lump;
- the pipe holds powder for `pipe_s` on its way down; when the element stops, the pipe goes on
  sliding for a random part of `pipe_s` and then sticks, keeping the rest until the element
  turns again (after-flow after the motor stops);
- everything falls `fall_mm` from the outlet into the spoon.
The true mass delivered to the spoon is always known: it is the ground truth of a dose.
"""
import math
from dataclasses import dataclass

import numpy as np

from sim_hardware.loadcell import STANDARD_G

# Table 6 as a dead time plus a saturating slow-down at the paper's 100 Hz: t = d + t_flow with
# m(t_flow) = q0 (r t + (1 - r) tau (1 - exp(-t / tau))). With d = 1.0 s (the pipe and the
# reading lag, as this simulation shows) least squares over 3/5/10/15 g gives q0 = 0.445 g/s
# fresh, r = 0.40, tau = 5.0 s, i.e. 20 teeth at 4 teeth/s; predicted 11.3/21.7/49.7/77.8 s
# against 11.27/22.63/44.73/80.5 s measured.
TABLE6_FRESH_G_PER_S = 0.445
TABLE6_FLOOR = 0.40
TABLE6_TEETH = 20.0
PAPER_STEP_HZ = 100.0  # powder paper §4: discharge motor 200 steps/rev at 100 Hz


@dataclass(frozen=True)
class Powder:
    name: str
    bulk_density_g_cm3: float
    cohesion: float  # 0 free-flowing ... 1 very cohesive
    fill_time_s: float  # time constant for a pocket to fill under gravity
    tooth_cv: float  # relative spread of the grams per tooth
    pipe_s: float  # time powder spends sliding down the discharge pipe
    slowdown_floor: float = TABLE6_FLOOR
    slowdown_teeth: float = TABLE6_TEETH

    @property
    def stick_fraction(self) -> float:
        # assumption: up to 30 % of the stream of a very cohesive powder clings to the wall
        # (powder paper §4: particles adhere to the bases and spoons).
        return 0.3 * self.cohesion

    @property
    def clump_g(self) -> float:
        # assumption: mean clump up to 0.2 g (a few teeth' worth) for a very cohesive powder.
        return 0.2 * self.cohesion


# The paper's test powder (not named there): its slow-down is Table 6's; its pipe time is the
# one value calibrated on the paper's weighing error (bench.calibration_powder: the paper's
# constant-speed controller gives 0.17 g mean absolute error over 3..21 g, §3.1).
REFERENCE = Powder(
    name="reference",
    bulk_density_g_cm3=0.55,  # assumption: granulated concentrated extract, 0.5-0.6 g/mL
    cohesion=0.3,  # assumption: granules with some fines
    fill_time_s=0.05,  # assumption: a 1 mm pocket fills in tens of ms (free fall of 1 mm: 14 ms)
    tooth_cv=0.25,  # assumption: 3D-printed pockets, irregular granules
    pipe_s=1.6,  # calibrated: the paper's controller then gives §3.1's 0.17 g mean absolute error
)

POWDERS = {
    "reference": REFERENCE,
    # assumption: free-flowing coarse granules: denser, faster pipe, bed compacts less.
    "granule": Powder("granule", 0.62, 0.1, 0.03, 0.15, pipe_s=0.6 * REFERENCE.pipe_s, slowdown_floor=0.7),
    # assumption: fine, cohesive extract powder: lighter, sticky, slow in the pipe, arches more.
    "fine_extract": Powder("fine_extract", 0.45, 0.6, 0.08, 0.35, pipe_s=1.5 * REFERENCE.pipe_s,
                           slowdown_floor=0.45),
}


@dataclass(frozen=True)
class DischargeGeometry:
    steps_per_rev: int = 200  # powder paper §4
    teeth_per_rev: int = 8  # assumption: small printed gear
    element_area_mm2: float = 15.0 * 8.0  # powder paper §2.1.2: the element pushes 15 mm x 8 mm
    fall_mm: float = 60.0  # assumption: pipe outlet to spoon, the spoon sits under the base
    low_stock_g: float = 5.0  # assumption: below this the 20 mm hopper chute no longer keeps pockets full
    # assumption: the discharge motor's limit. A small 200 steps/rev motor turning the coupler and
    # the powder-loaded gear keeps its pull-out margin up to about 2 rev/s; the paper runs 0.5
    # rev/s and says faster motors would discharge faster (§4). The same limit binds every
    # controller.
    max_step_hz: float = 400.0

    @property
    def steps_per_tooth(self) -> float:
        return self.steps_per_rev / self.teeth_per_rev

    @property
    def fall_s(self) -> float:
        return math.sqrt(2.0 * self.fall_mm / 1000.0 / STANDARD_G)

    @property
    def impact_m_s(self) -> float:
        return math.sqrt(2.0 * STANDARD_G * self.fall_mm / 1000.0)

    def fill(self, powder: Powder, step_hz: float) -> float:
        t_pass = self.steps_per_tooth / step_hz
        return 1.0 - math.exp(-t_pass / powder.fill_time_s)

    @property
    def swept_mm_per_tooth(self) -> float:
        """Depth swept per tooth, calibrated so the reference powder at 100 Hz starts at Table 6's
        fresh rate."""
        teeth_per_s = PAPER_STEP_HZ / self.steps_per_tooth
        g_per_tooth = TABLE6_FRESH_G_PER_S / teeth_per_s
        g_per_mm = self.element_area_mm2 / 1000.0 * REFERENCE.bulk_density_g_cm3
        return g_per_tooth / (g_per_mm * self.fill(REFERENCE, PAPER_STEP_HZ))


GEOMETRY = DischargeGeometry()


class GallipotBase:
    """One gallipot of powder on its base. Times are the owning controller's seconds."""

    def __init__(self, powder: Powder, stock_g: float, geometry: DischargeGeometry = GEOMETRY):
        self.powder = powder
        self.stock_g = float(stock_g)
        self.geometry = geometry
        self._pocket_g = geometry.element_area_mm2 / 1000.0 * geometry.swept_mm_per_tooth * powder.bulk_density_g_cm3
        self._teeth_run = 0.0  # teeth turned since the element was last coupled
        self._tooth_left = 0.0  # fraction of the current tooth still to pass the lip
        self._tooth_g = 0.0  # load of the current tooth
        self._layer_g = 0.0  # powder clinging to the pipe wall
        self._break_g = math.inf  # the layer breaks off when it reaches this
        self._parcels: list[list[float]] = []  # [land_start, land_end, grams], uniform in time
        self._lumps: list[tuple[float, float]] = []  # (land time, grams)
        self._running = False
        self._slide_end: float | None = None  # after a stop, landings past this are held back
        self.steps_total = 0.0

    # --- element ------------------------------------------------------------------------
    def couple(self) -> None:
        """The coupler engages (EXTEND): the jolt loosens the compacted bed."""
        self._teeth_run = 0.0

    def drive(self, t0: float, dt: float, step_hz: float, rng: np.random.Generator,
              max_steps: float = math.inf) -> float:
        """Turn the element at step_hz for up to dt seconds (or max_steps); returns steps made."""
        g = self.geometry
        steps = min(step_hz * dt, max_steps) if step_hz > 0 else 0.0
        if steps <= 0:
            self._stop(t0, rng)
            return 0.0
        self._restart(t0)
        t_run = steps / step_hz
        teeth = steps / g.steps_per_tooth
        released = 0.0
        fill = g.fill(self.powder, step_hz)
        while teeth > 1e-12:
            if self._tooth_left <= 1e-12:
                self._tooth_g = self._draw_tooth(fill, rng)
                self._tooth_left = 1.0
            part = min(teeth, self._tooth_left)
            released += self._tooth_g * part
            self._tooth_left -= part
            self._teeth_run += part
            teeth -= part
        self.steps_total += steps
        stick = released * self.powder.stick_fraction
        self._layer_g += stick
        delay = self.powder.pipe_s + g.fall_s
        if released - stick > 0:
            self._parcels.append([t0 + delay, t0 + t_run + delay, released - stick])
        if self._layer_g >= self._break_g:
            self._lumps.append((t0 + t_run + g.fall_s, self._layer_g))
            self._layer_g = 0.0
            self._break_g = math.inf
        if self._break_g == math.inf and self.powder.clump_g > 0:
            self._break_g = rng.exponential(self.powder.clump_g)
        if t_run < dt - 1e-12:
            self._stop(t0 + t_run, rng)
        return steps

    def _draw_tooth(self, fill: float, rng: np.random.Generator) -> float:
        p, g = self.powder, self.geometry
        slowdown = p.slowdown_floor + (1.0 - p.slowdown_floor) * math.exp(-self._teeth_run / p.slowdown_teeth)
        supply = min(1.0, self.stock_g / g.low_stock_g)
        load = self._pocket_g * fill * slowdown * supply * max(0.0, 1.0 + p.tooth_cv * rng.standard_normal())
        load = min(load, self.stock_g)
        self.stock_g -= load
        return load

    def _restart(self, t: float) -> None:
        if self._running:
            return
        self._running = True
        if self._slide_end is not None and t > self._slide_end:
            # The pipe stuck at _slide_end; what it still held moves on from now.
            shift = t - self._slide_end
            moved = []
            for a, b, grams in self._parcels:
                if b > self._slide_end and a < self._slide_end:
                    frac = (self._slide_end - a) / (b - a)
                    moved.append([a, self._slide_end, grams * frac])
                    a, grams = self._slide_end, grams * (1.0 - frac)
                moved.append([a + shift, b + shift, grams] if b > self._slide_end else [a, b, grams])
            self._parcels = sorted(moved)
        self._slide_end = None

    def _stop(self, t: float, rng: np.random.Generator) -> None:
        if not self._running:
            return
        self._running = False
        # Landing times already include the fall, so the slide ends fall_s later in landing time.
        self._slide_end = t + self.powder.pipe_s * rng.random() + self.geometry.fall_s

    # --- what lands in the spoon --------------------------------------------------------
    def landings(self, t0: float, t1: float) -> tuple[list[tuple[float, float, float]], list[tuple[float, float]]]:
        """Powder landing in (t0, t1]: stream pieces (start, end, grams) and lumps (time, grams),
        removed from the pipe as they are returned."""
        limit = t1 if self._slide_end is None else min(t1, self._slide_end)
        pieces = []
        keep = []
        for a, b, grams in self._parcels:
            if a >= limit:
                keep.append([a, b, grams])
                continue
            end = min(b, limit)
            frac = 1.0 if b <= limit else (end - a) / (b - a)
            pieces.append((max(a, t0), end, grams * frac))
            if frac < 1.0:
                keep.append([end, b, grams * (1.0 - frac)])
        self._parcels = keep
        lumps = [lump for lump in self._lumps if lump[0] <= t1]
        self._lumps = [lump for lump in self._lumps if lump[0] > t1]
        return pieces, lumps

    def pending_g(self) -> float:
        """Grams already on their way that will land without the element turning again."""
        limit = math.inf if self._slide_end is None else self._slide_end
        total = sum(grams for _, grams in self._lumps)
        for a, b, grams in self._parcels:
            if b <= limit:
                total += grams
            elif a < limit:
                total += grams * (limit - a) / (b - a)
        return total

    def take_pending(self) -> float:
        """Remove what is on its way (see pending_g) so the caller can land it at once."""
        pieces, lumps = self.landings(-math.inf, math.inf)
        return sum(grams for _, _, grams in pieces) + sum(grams for _, grams in lumps)

    def held_g(self) -> float:
        """Powder in the element's pipe and on its wall (in flight or stuck)."""
        return sum(grams for _, _, grams in self._parcels) + sum(g for _, g in self._lumps) + self._layer_g

    def empty(self, grams_left: float = 0.0) -> None:
        self.stock_g = min(self.stock_g, grams_left)
