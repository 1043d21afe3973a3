"""Claw width <-> grams models for one herb, and the grasp-volume experiment of herb paper §3.1.

The paper's three methods (§2.3) work on a database of grasps (width, grams):
  * `LinearInterpolation` - eq. 1 between the two database points that bracket the target;
  * `LeastSquares`        - eq. 2, w = a g + b fitted by least squares;
  * `IterativeRefinement` - Algorithm 1: refit eq. 2 on its own retrieval results, keeping the
                             refit only when its R² is higher, for I iterations.
They are offline: a grasp made while dispensing is recorded (`update`) but does not change the
width they give until they are fitted again.

Ours, `AdaptiveWidth`, is a Bayesian linear model of grams on the width and on what the camera
sees at the grasp point (fill fraction of the ROI, bed thickness from stereo depth), updated by
recursive least squares with forgetting after every grasp, so it follows a drawer whose contents
change as it empties.

Every model: `fit(samples)`, `width_for(grams, features) -> mm`, `update(sample)`, `r2`,
`to_dict()` / `model_from_dict(d)` for the formulary database. Pure numpy.
"""
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

# Claw opening range (sim_hardware/herbs.py states the mechanism; repeated here so the node needs no sim).
W_MIN_MM = 10.0
W_MAX_MM = 130.0

PAPER_WIDTHS_MM = (40.0, 55.0, 70.0, 85.0, 100.0, 115.0)  # herb paper §3.1
PAPER_TARGETS_G = tuple(float(g) for g in range(5, 16))  # herb paper §3.1 / Algorithm 1 step 1: 5..15 g at 1 g
PAPER_ITERATIONS = 3  # herb paper Fig. 11(d): refinement through three iterations


@dataclass
class GraspSample:
    """One grasp: the width used and the grams it gave, plus what the camera saw before it."""

    width_mm: float
    grams: float
    target_g: float | None = None
    fill: float | None = None  # fraction of the ROI the HSV filter kept
    bed_mm: float | None = None  # herb bed thickness under the ROI (stereo depth to the floor)

    def to_dict(self) -> dict:
        return asdict(self)


def r_squared(targets, actual) -> float:
    """R² of retrieval results against the grams the model aimed at (herb paper Table 3):
    1 - sum (actual - target)^2 / sum (actual - mean actual)^2."""
    t, a = np.asarray(targets, float), np.asarray(actual, float)
    total = float(((a - a.mean()) ** 2).sum())
    return 1.0 - float(((a - t) ** 2).sum()) / total if total > 0 else float("nan")


def _clamp(w: float) -> float:
    return float(np.clip(w, W_MIN_MM, W_MAX_MM))


GRID_MM = np.arange(W_MIN_MM, W_MAX_MM + 0.5, 0.5)  # widths a grams curve is inverted on


def width_on_curve(widths: np.ndarray, grams_curve: np.ndarray, grams: float) -> float:
    """The smallest width whose grams reach `grams`, on the rising part of a predicted curve."""
    rising = np.maximum.accumulate(grams_curve)
    if grams <= rising[0]:
        return float(widths[0])
    if grams >= rising[-1]:
        return float(widths[-1])
    return float(np.interp(grams, rising, widths))


class WidthModel(ABC):
    """Common interface; subclasses set `method`."""

    method = ""

    def __init__(self):
        self.history: list[GraspSample] = []
        self.r2: float | None = None  # R² of the latest retrieval results scored with `score`

    @abstractmethod
    def fit(self, samples: list[GraspSample]) -> "WidthModel":
        """Build the model from grasps; returns self."""

    @abstractmethod
    def width_for(self, grams: float, features: dict | None = None) -> float:
        """Claw opening (mm, within the claw's range) expected to grasp `grams`."""

    def update(self, sample: GraspSample) -> None:
        """Offline methods only record the grasp for their next fit."""
        self.history.append(sample)

    def score(self, results: list[GraspSample]) -> float:
        self.r2 = r_squared([s.target_g for s in results], [s.grams for s in results])
        return self.r2

    @abstractmethod
    def params(self) -> dict:
        """What `model_from_dict` needs besides the method and R²."""

    def to_dict(self) -> dict:
        return {"method": self.method, "r2": self.r2, **self.params()}


class LinearInterpolation(WidthModel):
    """Eq. 1 between adjacent database points; the end segments extend beyond the database."""

    method = "interpolation"

    def __init__(self):
        super().__init__()
        self.points: list[tuple[float, float]] = []  # (width, grams) in width order

    def fit(self, samples):
        by_width: dict[float, list[float]] = {}
        for s in samples:
            by_width.setdefault(float(s.width_mm), []).append(float(s.grams))
        if len(by_width) < 2:
            raise ValueError("interpolation needs grasps at two widths at least")
        self.points = [(w, float(np.mean(g))) for w, g in sorted(by_width.items())]
        return self

    def width_for(self, grams, features=None):
        pts = self.points
        for (w0, g0), (w1, g1) in zip(pts, pts[1:]):
            if min(g0, g1) <= grams <= max(g0, g1) and g1 != g0:
                return _clamp(w0 + (grams - g0) / (g1 - g0) * (w1 - w0))
        # Outside the database's range: extend the segment at the nearer end.
        (w0, g0), (w1, g1) = (pts[0], pts[1]) if grams < pts[0][1] else (pts[-2], pts[-1])
        if g1 == g0:
            return _clamp(w1)
        return _clamp(w0 + (grams - g0) / (g1 - g0) * (w1 - w0))

    def params(self):
        return {"points": [list(p) for p in self.points]}


def _least_squares(samples) -> tuple[float, float]:
    """Eq. 2 fitted to samples: (a, b)."""
    g = np.array([s.grams for s in samples], float)
    w = np.array([s.width_mm for s in samples], float)
    if len(g) < 2 or np.ptp(g) == 0:
        raise ValueError("least squares needs two distinct grams values at least")
    a, b = np.polyfit(g, w, 1)
    return float(a), float(b)


class LeastSquares(WidthModel):
    """Eq. 2: w = a g + b."""

    method = "least_squares"

    def __init__(self, a: float = 0.0, b: float = 0.0):
        super().__init__()
        self.a, self.b = a, b

    def fit(self, samples):
        self.a, self.b = _least_squares(samples)
        return self

    def width_for(self, grams, features=None):
        return _clamp(self.a * grams + self.b)

    def params(self):
        return {"a": self.a, "b": self.b}


Retrieve = Callable[[WidthModel, float], GraspSample]


def retrieval_round(model: WidthModel, retrieve: Retrieve, targets=PAPER_TARGETS_G) -> list[GraspSample]:
    """Grasp each target grams with the model's widths (Algorithm 1 step 3)."""
    return [retrieve(model, t) for t in targets]


class IterativeRefinement(LeastSquares):
    """Algorithm 1. `fit` gives y1 by eq. 2 on the database; `refine` runs the iterations."""

    method = "refinement"

    def refine(self, retrieve: Retrieve, targets=PAPER_TARGETS_G, iterations: int = PAPER_ITERATIONS) -> float:
        """Each iteration: retrieve with y1 -> R1 and y2 = eq. 2 on those results; retrieve with
        y2 -> R2; keep y2 if R2 > R1. Returns the R² of the equation kept."""
        best = None
        self.rounds: list[GraspSample] = []
        for _ in range(iterations):
            r1_results = retrieval_round(self, retrieve, targets)
            r1 = r_squared(targets, [s.grams for s in r1_results])
            candidate = LeastSquares(*_least_squares(r1_results))
            r2_results = retrieval_round(candidate, retrieve, targets)
            r2 = r_squared(targets, [s.grams for s in r2_results])
            self.rounds += r1_results + r2_results
            if r2 > r1:
                self.a, self.b = candidate.a, candidate.b
                best = r2
            else:
                best = r1
        self.r2 = best
        return best


class AdaptiveWidth(WidthModel):
    """Ours: grams = theta . phi(w, fill, bed) with
    phi = [w, w^2, w (fill - fill0), w (bed - bed0)], a Gaussian prior on theta from the
    calibration grasps, and recursive least squares with forgetting `lam` after every grasp.
    `width_for` inverts the predicted (monotone over the claw range) curve numerically.

    No constant term: a closed claw grasps nothing. The §3.1 grasps are all at 40-115 mm, and a
    free constant fitted there extrapolated to the 10-30 mm of a top-up expected 0.6-1.0 g more
    than the simulated drawers gave, so top-ups fell short and light packets were poured as
    "futile" (bench/herb.py)."""

    method = "ours"
    FEATURES = 4

    def __init__(self, lam: float = 0.95, noise_g: float = 1.0, prior_scale: float = 10.0):
        super().__init__()
        # assumption: a memory of about 20 grasps (a few packets), as a drawer's yield drifts
        # while it empties and is stirred
        self.lam = lam
        self.noise_g = noise_g  # assumption: the scatter of one grasp, about 1 g at 5-15 g (§3.1, Table 3)
        self.prior_scale = prior_scale  # assumption: a weak ridge prior, in (g per scaled feature)^2
        self.theta = np.zeros(self.FEATURES)
        self.P = np.eye(self.FEATURES) * prior_scale
        self.fill0 = 1.0
        self.bed0 = 20.0

    def _phi(self, width, features) -> np.ndarray:
        f = features or {}
        fill = f.get("fill")
        bed = f.get("bed_mm")
        dfill = (fill - self.fill0) if fill is not None else 0.0
        dbed = (bed - self.bed0) if bed is not None else 0.0
        w = np.asarray(width, float) / 100.0  # scaled so the normal equations stay well conditioned
        return np.stack(np.broadcast_arrays(w, w * w, w * dfill, w * dbed / 10.0), axis=-1)

    @staticmethod
    def _features(s: GraspSample) -> dict:
        return {"fill": s.fill, "bed_mm": s.bed_mm}

    def fit(self, samples):
        fills = [s.fill for s in samples if s.fill is not None]
        beds = [s.bed_mm for s in samples if s.bed_mm is not None]
        self.fill0 = float(np.mean(fills)) if fills else 1.0
        self.bed0 = float(np.mean(beds)) if beds else 20.0
        X = np.array([self._phi(s.width_mm, self._features(s)) for s in samples])
        y = np.array([s.grams for s in samples], float)
        # Ridge prior: shrinks the terms the calibration grasps cannot pin down (e.g. the bed
        # coefficient when the calibration drawer was level).
        A = X.T @ X / self.noise_g ** 2 + np.eye(self.FEATURES) / self.prior_scale
        self.P = np.linalg.inv(A)
        self.theta = self.P @ (X.T @ y) / self.noise_g ** 2
        return self

    def predict(self, width, features=None):
        return self._phi(width, features) @ self.theta

    def width_for(self, grams, features=None):
        return width_on_curve(GRID_MM, self.predict(GRID_MM, features), grams)

    def update(self, sample: GraspSample) -> None:
        super().update(sample)
        phi = self._phi(sample.width_mm, self._features(sample))
        Pphi = self.P @ phi
        gain = Pphi / (self.lam * self.noise_g ** 2 + phi @ Pphi)
        self.theta = self.theta + gain * (sample.grams - phi @ self.theta)
        # Forgetting inflates P along what the grasps do not excite (a fill that always reads
        # 1.0) and rounding breaks its symmetry: kept symmetric and no looser than the prior,
        # or after a thousand grasps the widths go erratic, then NaN.
        P = (self.P - np.outer(gain, Pphi)) / self.lam
        ev, V = np.linalg.eigh(0.5 * (P + P.T))
        self.P = (V * np.clip(ev, 1e-12, self.prior_scale)) @ V.T

    def params(self):
        return {"theta": self.theta.tolist(), "P": self.P.tolist(), "fill0": self.fill0, "bed0": self.bed0,
                "lam": self.lam, "noise_g": self.noise_g, "prior_scale": self.prior_scale}


METHODS = {cls.method: cls for cls in (LinearInterpolation, LeastSquares, IterativeRefinement, AdaptiveWidth)}


def model_from_dict(d: dict) -> WidthModel:
    """Rebuild a model stored with `to_dict`."""
    cls = METHODS[d["method"]]
    if cls is AdaptiveWidth:
        m = AdaptiveWidth(d["lam"], d["noise_g"], d["prior_scale"])
        m.theta, m.P = np.array(d["theta"], float), np.array(d["P"], float)
        if m.theta.shape != (cls.FEATURES,):
            raise ValueError(f"an 'ours' calibration with {m.theta.size} terms, this model has {cls.FEATURES}: "
                             "an older model's; run the claw calibration again")
        m.fill0, m.bed0 = d["fill0"], d["bed0"]
    elif cls is LinearInterpolation:
        m = LinearInterpolation()
        m.points = [tuple(p) for p in d["points"]]
    else:
        m = cls(d["a"], d["b"])
    m.r2 = d.get("r2")
    return m


class FixedWidth(WidthModel):
    """A database grasp of §3.1: always the same width."""

    method = "fixed"

    def __init__(self, width: float):
        super().__init__()
        self.width = float(width)

    def fit(self, samples):
        return self

    def width_for(self, grams, features=None):
        return self.width

    def params(self):
        return {"width": self.width}


def grasp_volume_experiment(retrieve: Retrieve, widths=PAPER_WIDTHS_MM, targets=PAPER_TARGETS_G,
                            iterations: int = PAPER_ITERATIONS, repeats: int = 1,
                            before_run: Callable[[], None] = lambda: None) -> dict:
    """Herb paper §3.1 on one herb: a database of grasps at `widths`, then each method's widths for
    `targets`, scored by R² of the retrieval results. `retrieve(model, target)` scans, grasps with
    `model.width_for(target, features)`, weighs and puts the herb back; `before_run` is called
    before the database and before each method's run (the operator levelling the drawer).
    Returns {"database": samples, "<method>": model, "<method>.results": samples}."""
    before_run()
    database = [retrieve(FixedWidth(w), float("nan")) for w in widths for _ in range(repeats)]
    out: dict = {"database": database}
    for model in (LinearInterpolation(), LeastSquares()):
        model.fit(database)
        before_run()
        results = retrieval_round(model, retrieve, targets)
        model.score(results)
        out[model.method], out[model.method + ".results"] = model, results
    refine = IterativeRefinement().fit(database)
    before_run()
    refine.refine(retrieve, targets, iterations)
    out[refine.method] = refine
    # Ours is fitted on every grasp the experiment made before its own run (the same data the
    # refinement consumed), then keeps learning from its own grasps.
    seen = database + out["interpolation.results"] + out["least_squares.results"] + refine.rounds
    ours = AdaptiveWidth().fit(seen)
    before_run()
    results = []
    for t in targets:
        s = retrieve(ours, t)
        ours.update(s)
        results.append(s)
    ours.score(results)
    out[ours.method], out[ours.method + ".results"] = ours, results
    return out
