"""Herbs of Yi Guan Jian and the physics of a drawer of cut herb pieces under the claw.

A drawer holds individual pieces (position, height in the bed, mass, size, orientation). The
excavator-bucket claw of the herb paper (Fig. 4) grasps at a point with an opening `w`: it
captures the pieces inside its footprint down to the depth its jaw tips dig, pushes aside the
pieces it only partly covers, and leaves a crater. Pieces that were pushed aside lie disordered
and slip out of the jaws more often the next time (herb paper §3.2: "the more elongated herbs
were moved into positions that were difficult to access using the claw"). Everything is seeded.

Drawer frame: origin at the front-left corner of the drawer floor, x across the drawer, y from
the front (handle side) to the back, z up from the floor; millimetres.
"""
from dataclasses import dataclass, field, fields, replace

import cv2
import numpy as np

# Drawer interior that the open drawer exposes. Assumption: a TCM cabinet drawer compartment
# sized so that three drawers side by side fit the 500 mm X stroke of the platform (herb paper §2.1).
DRAWER_W_MM = 140.0
DRAWER_L_MM = 170.0
DRAWER_DEPTH_MM = 60.0

CLAW_BREADTH_MM = 28.0  # assumption: jaw breadth across the opening direction (Fig. 4 side view only gives w)
JAW_RADIUS_MM = 120.0  # assumption: pivot-to-tip jaw length; sets how deep the tips dig as they close
CLAW_MIN_W_MM = 10.0  # assumption: narrowest useful opening of the RX-64-driven claw
CLAW_MAX_W_MM = 130.0  # assumption: widest opening, a little above the 115 mm the paper tested (§3.1)

# assumption: a jaw edge closing on a piece scoops it in when most of it is inside and shoves it out
# when most is outside, with a fuzzy band in between (slope of capture chance against covered share)
EDGE_STEEPNESS = 5.0
# A drawer as filled and handled (not raked) is packed unevenly: places where pieces settled and
# interlocked sit near the tapped density, places where they were poured or stirred near the loose
# one. PACKING_SIGMA is the lognormal spread of the local bulk density about its mean over such a
# drawer (smooth over a few claw footprints, as the heap profile). The claw takes a layer of fixed
# depth, so its grams follow the local density: dispensing-time scatter that the §3.1 calibration,
# made on a raked drawer (even packing, what eq. 2 assumes, §2.3), does not see. Value calibrated
# with the paper's own three methods on Table 4 (their grasps per herb-packet and times); the paper
# itself implies such a scatter: refinement's Table 3 R² of 0.94 means about 0.8 g of scatter at
# 5-15 g, under which a +-2 g loop would need about 1.01 grasps per packet; Table 4's 1.30 needs
# about 1.8-1.9 g. Plausibility: +-1 sigma spans a density ratio of exp(0.5) = 1.65, the Hausner
# ratio (tapped / loose bulk density) of the "very, very poor" flow class (> 1.60) of USP <1174>
# (Ph. Eur. 2.9.36), where irregular, elongated, interlocking particles such as cut herb pieces fall.
PACKING_SIGMA = 0.25
LEVEL_UNEVENNESS = 0.05  # assumption: a raked drawer (Drawer.level) is flat to 5 % and evenly packed
SURFACE_CELL_MM = 4.0  # resolution of the bed surface height map (assumption: below the smallest piece)


@dataclass(frozen=True)
class Herb:
    """One cut herb as it lies in a drawer. Piece figures are assumptions about typical decoction
    pieces (the paper gives photos only, Fig. 9); grasp parameters are calibrated where stated."""

    key: str
    name: str
    hanzi: str
    piece_g: float  # mean piece mass
    piece_cv: float  # lognormal spread of piece mass
    length_mm: float  # long axis of a piece seen from above
    width_mm: float  # short axis seen from above
    bulk_g_cm3: float  # bed bulk density, voids included
    sink_mm: float  # how far the open jaw tips sink into the bed before closing
    arc_fill: float  # 0..1: how completely the closing jaws' arc fills (round pieces flow in, slices bridge)
    wedge: float  # factor on the capture probability per earlier push-aside (disordered pieces slip)
    drop_p: float  # chance per piece of falling from the claw on the way to the pan
    colour_bgr: tuple  # mean colour under the cell's lighting
    colour_jitter: float  # per-piece relative brightness spread
    hsv_lo: tuple  # default OpenCV HSV range (H 0..180) that separates this herb from the drawer floor
    hsv_hi: tuple


# Colours: assumption from the photos of Fig. 9 (lilyturf and glehnia pale yellow-white, wolfberry
# red-orange, angelica cream slices, rehmannia black-brown, chinaberry golden brown).
# Grasp parameters, calibrated with the paper's own methods on Table 3 (bench/calibration_herb.py):
#   sink_mm  - grams per width: a level drawer gives 5.5-7 g at 40 mm and 12-15 g at 77 mm, so the
#              paper's 5-15 g targets (§3.1) fall inside its 40-115 mm database, the lowest just below;
#   arc_fill - how much the grams-width curve bends: 1.0 for wolfberry, the herb of Table 3 where
#              interpolation beats least squares (round berries flow into the closing jaws), 0 for
#              the tubers, root segments, slices and fragments, which bridge over the arc. With the
#              bend the paper's line (eq. 2) misses a curved database at both ends of 5-15 g, and
#              least squares fell below interpolation (seeds 1-8: 0.84 against 0.86 at 0.3,
#              interpolation lowest on 17 of 48 herb runs); without it the order of Table 3 holds
#              (seeds 1-16: 0.82 / 0.87 / 0.93 against the paper's 0.75 / 0.86 / 0.94, interpolation
#              lowest on 5 of the 6 herbs' means, as in the paper, and on 50 of 96 herb runs), and
#              sink_mm is 1.5 mm deeper so 40 and 77 mm keep their grams;
#   piece_g  - granular scatter: small enough that the paper's refinement can reach Table 3's
#              R² > 0.9 at 5-15 g (whole 1-3 g slices of angelica or rehmannia could not, whatever
#              the method), the pieces' footprint staying large for the large-piece herbs (§3.2).
# wedge (disordered pieces slipping, §3.2) and drop_p are assumptions.
HERBS = {
    "dwarf_lilyturf_tuber": Herb(
        key="dwarf_lilyturf_tuber", name="Dwarf Lilyturf Tuber", hanzi="麥冬",
        piece_g=0.25, piece_cv=0.35,  # spindle tubers 15-30 mm, 0.2-0.4 g dried (assumption; see above)
        length_mm=20.0, width_mm=6.5,  # assumption: typical Ophiopogon tuber
        bulk_g_cm3=0.50,  # assumption: dense tubers, loosely packed
        sink_mm=9.5, arc_fill=0.0, wedge=0.85,  # see above
        drop_p=0.002,  # assumption: small pieces rarely fall from a closed claw
        colour_bgr=(150, 200, 222), colour_jitter=0.10,
        hsv_lo=(10, 40, 120), hsv_hi=(35, 140, 255)),
    "radix_glehniae": Herb(
        key="radix_glehniae", name="Radix Glehniae", hanzi="北沙參",
        piece_g=0.22, piece_cv=0.40,  # root cut in 10-15 mm segments, 6-8 mm thick (assumption)
        length_mm=13.0, width_mm=7.0,
        bulk_g_cm3=0.35,  # assumption: cylinders pack with many voids
        sink_mm=17.5, arc_fill=0.0, wedge=0.80,  # see above
        drop_p=0.002,
        colour_bgr=(170, 212, 228), colour_jitter=0.10,
        hsv_lo=(10, 30, 130), hsv_hi=(35, 120, 255)),
    "barbary_wolfberry": Herb(
        key="barbary_wolfberry", name="Barbary Wolfberry", hanzi="枸杞子",
        piece_g=0.15, piece_cv=0.30,  # dried berries 10-20 mm, 0.1-0.2 g (assumption)
        length_mm=15.0, width_mm=8.0,
        bulk_g_cm3=0.40,  # assumption: soft berries settle densely
        sink_mm=10.0, arc_fill=1.0, wedge=0.95,  # see above; round berries do not wedge
        drop_p=0.001,
        colour_bgr=(40, 55, 185), colour_jitter=0.12,
        # The formulary's range also takes hue 170-179 (real berries run to crimson); this
        # colour stays near hue 3, so the simulation's own range need not.
        hsv_lo=(0, 120, 80), hsv_hi=(12, 255, 255)),
    "chinese_angelica": Herb(
        key="chinese_angelica", name="Chinese Angelica", hanzi="當歸",
        piece_g=0.25, piece_cv=0.50,  # thin slices, the largest footprint (§3.2: large pieces; see above)
        length_mm=25.0, width_mm=16.0,
        bulk_g_cm3=0.42,  # assumption: slices stack loosely
        sink_mm=18.5, arc_fill=0.0, wedge=0.70,  # see above
        drop_p=0.010,  # assumption: flat slices slide out of the jaws more often
        colour_bgr=(135, 175, 208), colour_jitter=0.15,
        hsv_lo=(8, 35, 110), hsv_hi=(30, 150, 255)),
    "dried_rehmannia_root": Herb(
        key="dried_rehmannia_root", name="Dried Rehmannia Root", hanzi="生地黃",
        piece_g=0.25, piece_cv=0.50,  # broken slices (§3.2: large pieces; see above)
        length_mm=17.0, width_mm=11.0,
        bulk_g_cm3=0.55,  # assumption: dense sugary root
        sink_mm=7.5, arc_fill=0.0, wedge=0.65,  # see above
        drop_p=0.008,
        colour_bgr=(38, 45, 66), colour_jitter=0.15,
        hsv_lo=(0, 60, 25), hsv_hi=(25, 220, 95)),
    "szechwan_chinaberry": Herb(
        key="szechwan_chinaberry", name="Szechwan Chinaberry", hanzi="川楝子",
        piece_g=0.33, piece_cv=0.45,  # assumption: the fruit is dispensed crushed (打碎), fragments 8-15 mm
        length_mm=12.0, width_mm=10.0,
        bulk_g_cm3=0.32,  # assumption
        sink_mm=11.5, arc_fill=0.0, wedge=0.85,  # see above
        drop_p=0.004,
        colour_bgr=(55, 135, 185), colour_jitter=0.12,
        hsv_lo=(10, 110, 90), hsv_hi=(28, 255, 255)),
}

# Yi Guan Jian (herb paper Table 2, 1 mace = 3.125 g) in Table 4's column order and the grams
# Table 4 dispensed. Table 4 rounds Table 2's maces (3, 3, 4, 3, 7, 1.5 = 9.375 ... 4.69 g) and lists
# 20 g for rehmannia where 7 mace is 21.875 g; the benchmarks use Table 4's grams, which its errors refer to.
YI_GUAN_JIAN = (
    ("dwarf_lilyturf_tuber", 3.0, 9.0),
    ("radix_glehniae", 3.0, 9.0),
    ("barbary_wolfberry", 4.0, 13.0),
    ("chinese_angelica", 3.0, 9.0),
    ("dried_rehmannia_root", 7.0, 20.0),
    ("szechwan_chinaberry", 1.5, 4.5),
)

FLOOR_BGR = (112, 92, 74)  # assumption: matte blue-grey drawer floor so the HSV filter separates herbs from it


@dataclass
class Pieces:
    """Columns of a set of pieces; one row per piece."""

    x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    z: np.ndarray = field(default_factory=lambda: np.zeros(0))  # height of the piece's centre above the floor
    mass: np.ndarray = field(default_factory=lambda: np.zeros(0))
    length: np.ndarray = field(default_factory=lambda: np.zeros(0))
    width: np.ndarray = field(default_factory=lambda: np.zeros(0))
    thick: np.ndarray = field(default_factory=lambda: np.zeros(0))
    theta: np.ndarray = field(default_factory=lambda: np.zeros(0))  # long-axis angle from drawer x, rad
    shade: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per-piece brightness factor
    pushed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    def __len__(self) -> int:
        return len(self.mass)

    def take(self, mask: np.ndarray) -> "Pieces":
        return Pieces(**{f.name: getattr(self, f.name)[mask] for f in fields(self)})

    def join(self, other: "Pieces") -> "Pieces":
        return Pieces(**{f.name: np.concatenate([getattr(self, f.name), getattr(other, f.name)])
                         for f in fields(self)})

    @property
    def grams(self) -> float:
        return float(self.mass.sum())

    def extent_x(self) -> np.ndarray:
        """Half-extent along drawer x of each piece's footprint (a rectangle of length x width)."""
        return 0.5 * (self.length * np.abs(np.cos(self.theta)) + self.width * np.abs(np.sin(self.theta)))

    def extent_y(self) -> np.ndarray:
        return 0.5 * (self.length * np.abs(np.sin(self.theta)) + self.width * np.abs(np.cos(self.theta)))


@dataclass
class Portion:
    """Herb pieces off the drawer: in the claw, on the pan or in a packet."""

    herb: str
    pieces: Pieces = field(default_factory=Pieces)

    @property
    def grams(self) -> float:
        return self.pieces.grams

    def __len__(self) -> int:
        return len(self.pieces)

    def join(self, other: "Portion") -> "Portion":
        if len(other) and len(self) and other.herb != self.herb:
            raise ValueError(f"mixing {self.herb} with {other.herb}")
        return Portion(self.herb if len(self) else other.herb, self.pieces.join(other.pieces))

    def split(self, mask: np.ndarray) -> tuple["Portion", "Portion"]:
        """(selected, rest)."""
        return Portion(self.herb, self.pieces.take(mask)), Portion(self.herb, self.pieces.take(~mask))


@dataclass
class GraspResult:
    portion: Portion
    x: float  # where the claw actually closed (clamped so the jaws clear the walls)
    y: float
    width: float
    contact_z: float  # bed surface level the tips met
    pushed: int  # pieces shoved aside


@dataclass
class _Closing:
    """The claw about to close: where, and per piece of the drawer what the jaws do to it."""

    x0: float
    y0: float
    w: float
    contact: float
    dx: np.ndarray
    dy: np.ndarray
    ex: np.ndarray
    ey: np.ndarray
    frac_x: np.ndarray
    frac_y: np.ndarray
    touched: np.ndarray
    p_capture: np.ndarray


def jaw_sag(opening_mm):
    """Height a jaw tip rises above its closed position when opened to `opening_mm` (arc of the jaw)."""
    half = np.minimum(np.asarray(opening_mm, dtype=float) / 2.0, JAW_RADIUS_MM)
    return JAW_RADIUS_MM - np.sqrt(JAW_RADIUS_MM ** 2 - half ** 2)


def _smooth_field(rng: np.random.Generator, shape: tuple[int, int], coarse: tuple[int, int]) -> np.ndarray:
    """Zero-mean, unit-std smooth random field (bicubic upsampling of a coarse random grid)."""
    grid = rng.standard_normal(coarse).astype(np.float32)
    fine = cv2.resize(grid, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC).astype(float)
    return (fine - fine.mean()) / (fine.std() + 1e-9)


class Drawer:
    """The pieces of one herb in one drawer, and what the claw does to them."""

    # unevenness, assumption: a drawer as filled and handled has a heap whose height varies by
    # 30 % (1 sigma), smooth over a few claw footprints (a 3 x 3 coarse field, _lay); the papers
    # show their drawers in photos only (herb paper Figs. 2, 6).
    def __init__(self, herb: Herb, stock_g: float, rng: np.random.Generator, unevenness: float = 0.3):
        self.herb = herb
        self.rng = rng
        # The packing field draws from a child generator (spawning does not advance `rng`), so the
        # rest of the drawer's randomness is the same with or without it.
        self._packing_rng = rng.spawn(1)[0]
        self.pieces = self._new_pieces(stock_g)
        self._lay(unevenness)

    # -- filling -------------------------------------------------------------------------------
    def _new_pieces(self, grams: float) -> Pieces:
        h = self.herb
        sigma = np.sqrt(np.log(1 + h.piece_cv ** 2))
        n = max(1, int(round(grams / h.piece_g)))
        mass = h.piece_g * self.rng.lognormal(-0.5 * sigma ** 2, sigma, n)
        scale = (mass / h.piece_g) ** (1 / 3)  # pieces of one herb are roughly similar in shape
        length, width = h.length_mm * scale, h.width_mm * scale
        # Thickness follows from the mass: a piece's volume at the bed's solid fraction
        # (assumption: 0.6, random loose packing of irregular pieces, about 0.55-0.64).
        thick = mass / (h.bulk_g_cm3 * 1e-3 * length * width * np.pi / 4 / 0.6)
        return Pieces(x=np.zeros(n), y=np.zeros(n), z=np.zeros(n), mass=mass, length=length, width=width,
                      thick=thick, theta=self.rng.uniform(0, np.pi, n),
                      shade=1 + h.colour_jitter * self.rng.standard_normal(n), pushed=np.zeros(n, dtype=int))

    def _lay(self, unevenness: float) -> None:
        """Lay all pieces as a bed: a grid of cells about one piece across, each holding a column
        of pieces whose height follows a smooth random heap profile. A piece takes a share of its
        column's height in proportion to its mass, so a slice of the bed holds the bulk density's
        grams whatever the pieces weigh (times the column's packing, PACKING_SIGMA, unless raked),
        and stratified positions keep the count in a region near its mean, as in a packed bed (a
        Poisson scatter would overstate the granular noise)."""
        h, p = self.herb, self.pieces
        cell = np.sqrt(h.length_mm * h.width_mm * np.pi / 4 / 0.8)  # assumption: 80 % area cover per layer
        nx, ny = max(1, int(DRAWER_W_MM // cell)), max(1, int(DRAWER_L_MM // cell))
        # assumption: no column thinner than 15 % of the mean (the drawer's floor never shows)
        heap = np.clip(1 + unevenness * _smooth_field(self.rng, (ny, nx), (3, 3)), 0.15, None).ravel()
        packing = np.ones(len(heap))  # local bulk density over the herb's mean: raked drawers are even
        if unevenness > LEVEL_UNEVENNESS:
            field_ = _smooth_field(self._packing_rng, (ny, nx), (3, 3)).ravel()
            packing = np.exp(PACKING_SIGMA * field_ - PACKING_SIGMA ** 2 / 2)
        self._packing = packing.reshape(ny, nx)  # kept for packing_over, which only the benchmark reads
        n = len(p)
        counts = self._counts(n * heap / heap.sum(), self.rng)
        if unevenness > LEVEL_UNEVENNESS:
            # A column holds grams in proportion to its height (the heap) times its packing. The
            # even counts above are drawn all the same, so `rng` advances as it does for a raked drawer.
            counts = self._counts(n * heap * packing / (heap * packing).sum(), self._packing_rng)
        order = self.rng.permutation(n)
        cell_of = np.repeat(np.arange(len(heap)), counts)
        cx, cy = (cell_of % nx), (cell_of // nx)
        sx, sy = DRAWER_W_MM / nx, DRAWER_L_MM / ny
        p.x[order] = (cx + self.rng.random(n)) * sx
        p.y[order] = (cy + self.rng.random(n)) * sy
        # column height each piece takes at its column's packing (the surface follows the heap)
        share = p.mass[order] / (h.bulk_g_cm3 * packing[cell_of] * 1e-3 * sx * sy)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        total = np.concatenate([[0.0], np.cumsum(share)])  # height of everything laid before
        below = total[:-1] - np.repeat(total[starts], counts)
        # assumption: pieces of neighbouring layers interleave by 20 % of a layer (1 sigma)
        p.z[order] = below + share / 2 + 0.2 * np.mean(share) * self.rng.standard_normal(n)
        p.z = np.maximum(p.z, p.thick / 2)
        p.theta = self.rng.uniform(0, np.pi, n)
        p.pushed[:] = 0
        self._surface = None

    @staticmethod
    def _counts(expected: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Whole pieces per column: the expected counts rounded down, the rest spread by chance."""
        counts = np.floor(expected).astype(int)
        n = int(round(expected.sum()))
        if n > counts.sum():
            rest = expected - counts
            counts[rng.choice(len(expected), n - counts.sum(), replace=False, p=rest / rest.sum())] += 1
        return counts

    def level(self) -> None:
        """The operator raking the drawer flat and even (as before the §3.1 calibration runs)."""
        self._lay(unevenness=LEVEL_UNEVENNESS)

    # -- state ---------------------------------------------------------------------------------
    @property
    def grams(self) -> float:
        return self.pieces.grams

    def surface(self) -> np.ndarray:
        """Bed surface height (mm above the floor) on a SURFACE_CELL_MM grid, rows along y."""
        if self._surface is None:
            p = self.pieces
            nx, ny = int(np.ceil(DRAWER_W_MM / SURFACE_CELL_MM)), int(np.ceil(DRAWER_L_MM / SURFACE_CELL_MM))
            top = np.zeros((ny, nx), dtype=np.float32)
            ix = np.clip((p.x / SURFACE_CELL_MM).astype(int), 0, nx - 1)
            iy = np.clip((p.y / SURFACE_CELL_MM).astype(int), 0, ny - 1)
            np.maximum.at(top, (iy, ix), (p.z + p.thick / 2).astype(np.float32))
            # Each piece covers the cells around its centre; the bed a claw tip meets is that cover
            # smoothed over about a piece's width (tips press down single proud pieces).
            r = max(1, int(round(0.5 * self.herb.width_mm / SURFACE_CELL_MM)))
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            self._surface = cv2.GaussianBlur(cv2.dilate(top, kernel), (0, 0), r)
        return self._surface

    def surface_at(self, x, y):
        s = self.surface()
        ix = np.clip((np.asarray(x) / SURFACE_CELL_MM).astype(int), 0, s.shape[1] - 1)
        iy = np.clip((np.asarray(y) / SURFACE_CELL_MM).astype(int), 0, s.shape[0] - 1)
        return s[iy, ix]

    def _footprint_level(self, x0: float, y0: float, w: float) -> float:
        s = self.surface()
        x_lo, x_hi = [int(np.clip(v / SURFACE_CELL_MM, 0, s.shape[1])) for v in
                      (x0 - CLAW_BREADTH_MM / 2, x0 + CLAW_BREADTH_MM / 2)]
        y_lo, y_hi = [int(np.clip(v / SURFACE_CELL_MM, 0, s.shape[0])) for v in (y0 - w / 2, y0 + w / 2)]
        patch = s[y_lo:max(y_hi, y_lo + 1), x_lo:max(x_hi, x_lo + 1)]
        return float(patch.mean()) if patch.size else 0.0

    # -- the claw ------------------------------------------------------------------------------
    @staticmethod
    def _jaws(x: float, y: float, width_mm: float) -> tuple[float, float, float]:
        """Centre and opening the jaws take for (x, y, width_mm): the opening within the claw's
        range and the footprint inside the drawer."""
        w = float(np.clip(width_mm, CLAW_MIN_W_MM, CLAW_MAX_W_MM))
        x0 = float(np.clip(x, CLAW_BREADTH_MM / 2, DRAWER_W_MM - CLAW_BREADTH_MM / 2))
        return x0, float(np.clip(y, w / 2, DRAWER_L_MM - w / 2)), w

    def _closing(self, x: float, y: float, width_mm: float) -> _Closing:
        """Where the claw closes at (x, y) with `width_mm` and each piece's odds under it."""
        h, p = self.herb, self.pieces
        x0, y0, w = self._jaws(x, y, width_mm)
        contact = self._footprint_level(x0, y0, w)
        dx, dy = p.x - x0, p.y - y0
        ex, ey = p.extent_x(), p.extent_y()
        # Share of each piece's footprint between the jaws (1 inside, 0 clear of them).
        frac_x = np.clip((CLAW_BREADTH_MM / 2 - np.abs(dx) + ex) / (2 * ex), 0, 1)
        frac_y = np.clip((w / 2 - np.abs(dy) + ey) / (2 * ey), 0, 1)
        # Depth the closing tips reach under each piece: the sink at the jaw edges, deeper towards the
        # middle along the jaws' arc, to the extent the herb flows into it.
        lateral = np.minimum(np.abs(dy), w / 2)
        reach = h.sink_mm + h.arc_fill * (jaw_sag(w) - jaw_sag(2 * lateral))
        touched = (frac_x > 0) & (frac_y > 0) & (p.z >= contact - reach)
        share = frac_x * frac_y
        p_capture = np.clip(0.5 + EDGE_STEEPNESS * (share - 0.5), 0, 1) * h.wedge ** p.pushed
        return _Closing(x0, y0, w, contact, dx, dy, ex, ey, frac_x, frac_y, touched, p_capture)

    def expected_grasp(self, x: float, y: float, width_mm: float, pushed: bool = True) -> tuple[float, float]:
        """Simulation truth, read only (nothing moves, no random number is drawn): mean and
        standard deviation of the grams a grasp at (x, y) with `width_mm` would put on the pan,
        over the chance draws of which touched pieces the jaws keep and which fall on the way.
        pushed=False: as if no piece had been pushed aside by an earlier grasp."""
        c = self._closing(x, y, width_mm)
        m = self.pieces.mass[c.touched]
        # A piece reaches the pan with chance p_capture (1 - drop_p), independently of the others.
        q = c.p_capture[c.touched] * (1 - self.herb.drop_p)
        if not pushed:
            q = q / self.herb.wedge ** self.pieces.pushed[c.touched]
        return float((m * q).sum()), float(np.sqrt((m * m * q * (1 - q)).sum()))

    def packing_over(self, x: float, y: float, width_mm: float) -> float:
        """Simulation truth, read only: the packing (local bulk density over the herb's mean,
        PACKING_SIGMA) of the columns under the claw's footprint at (x, y), as the drawer was laid."""
        ny, nx = self._packing.shape
        sx, sy = DRAWER_W_MM / nx, DRAWER_L_MM / ny
        x0, y0, w = self._jaws(x, y, width_mm)
        cols = (np.arange(nx) + 0.5) * sx
        rows = (np.arange(ny) + 0.5) * sy
        under = self._packing[np.ix_(np.abs(rows - y0) <= w / 2 + sy / 2,
                                     np.abs(cols - x0) <= CLAW_BREADTH_MM / 2 + sx / 2)]
        return float(under.mean())

    def grasp(self, x: float, y: float, width_mm: float) -> GraspResult:
        """Lower the open claw at (x, y) until the tips meet the bed, sink, close, lift."""
        h, p = self.herb, self.pieces
        c = self._closing(x, y, width_mm)
        captured = c.touched & (self.rng.random(len(p)) < c.p_capture)
        shoved = c.touched & ~captured & ((c.frac_x < 1) | (c.frac_y < 1))
        portion = Portion(h.key, p.take(captured))
        n_shoved = int(shoved.sum())
        if n_shoved:
            self._shove(shoved, c)
        self.pieces = p.take(~captured)
        self._surface = None
        if n_shoved:
            self._settle_on_top(shoved[~captured])
        return GraspResult(portion, c.x0, c.y0, c.w, c.contact, n_shoved)

    def _shove(self, mask, c: _Closing) -> None:
        """Pieces the jaws only partly covered are pushed out past the nearer jaw edge, tumbled."""
        p = self.pieces
        along_y = mask & (c.frac_y <= c.frac_x)
        along_x = mask & ~along_y
        p.y[along_y] = np.clip(c.y0 + np.sign(c.dy[along_y] + 1e-9) * (c.w / 2 + c.ey[along_y]),
                               c.ey[along_y], DRAWER_L_MM - c.ey[along_y])
        p.x[along_x] = np.clip(c.x0 + np.sign(c.dx[along_x] + 1e-9) * (CLAW_BREADTH_MM / 2 + c.ex[along_x]),
                               c.ex[along_x], DRAWER_W_MM - c.ex[along_x])
        p.theta[mask] = self.rng.uniform(0, np.pi, int(mask.sum()))
        p.pushed[mask] += 1

    def _settle_on_top(self, mask) -> None:
        """Moved pieces come to rest on the bed where they now are."""
        p = self.pieces
        moved = p.take(mask)
        rest = self.pieces.take(~mask)
        self.pieces, self._surface = rest, None
        moved.z = self.surface_at(moved.x, moved.y) + moved.thick / 2
        self.pieces = rest.join(moved)
        self._surface = None

    def put_back(self, portion: Portion, x: float, y: float, spread_mm: float = 20.0) -> None:
        """Drop pieces from the claw over (x, y): they scatter (assumption: by spread_mm, 1 sigma)
        and land on top of the bed."""
        if not len(portion):
            return
        if portion.herb != self.herb.key:
            raise ValueError(f"{portion.herb} does not belong in the {self.herb.key} drawer")
        q = replace(portion.pieces)
        n = len(q)
        q.x = np.clip(x + spread_mm * self.rng.standard_normal(n), 0, DRAWER_W_MM)
        q.y = np.clip(y + spread_mm * self.rng.standard_normal(n), 0, DRAWER_L_MM)
        q.theta = self.rng.uniform(0, np.pi, n)
        q.pushed = q.pushed + 1  # dropped pieces lie as disordered as pushed ones
        q.z = self.surface_at(q.x, q.y) + q.thick / 2
        self.pieces = self.pieces.join(q)
        self._surface = None

    def empty(self) -> Portion:
        """Take every piece out (fault injection: an empty drawer)."""
        out = Portion(self.herb.key, self.pieces)
        self.pieces = self.pieces.take(np.zeros(len(self.pieces), dtype=bool))
        self._surface = None
        return out
