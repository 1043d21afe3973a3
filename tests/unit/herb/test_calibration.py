"""Claw width <-> grams models (herb paper eqs. 1-2, Algorithm 1) and ours."""
import numpy as np
import pytest

from claw_cell_node import calibration as cal
from claw_cell_node.calibration import GraspSample


def _db(points):
    return [GraspSample(w, g) for w, g in points]


def test_r_squared_of_perfect_and_biased_results():
    t = list(range(5, 16))
    assert cal.r_squared(t, t) == 1.0
    # A constant 1 g bias over 5..15 g: 1 - 11 / 110.
    assert cal.r_squared(t, [x + 1 for x in t]) == pytest.approx(0.9)


def test_interpolation_is_eq1_between_bracketing_points():
    m = cal.LinearInterpolation().fit(_db([(40, 5.0), (55, 8.0), (70, 9.0)]))
    assert m.width_for(6.5) == pytest.approx(47.5)
    assert m.width_for(8.5) == pytest.approx(62.5)
    assert m.width_for(3.0) == pytest.approx(30.0)  # below the database: first segment extended


def test_interpolation_uses_first_bracketing_segment_when_data_fold_back():
    m = cal.LinearInterpolation().fit(_db([(40, 5.0), (55, 9.0), (70, 7.0), (85, 11.0)]))
    assert m.width_for(8.0) == pytest.approx(51.25)


def test_least_squares_recovers_eq2():
    g = np.linspace(4, 20, 6)
    m = cal.LeastSquares().fit(_db(zip(5.0 * g + 12.0, g)))
    assert (m.a, m.b) == pytest.approx((5.0, 12.0))
    assert m.width_for(10.0) == pytest.approx(62.0)


def _linear_world(bias_g, rng):
    """Grams = (w - 10) / 5 + noise, except that the database saw `bias_g` more."""
    def database(w):
        return GraspSample(w, (w - 10) / 5 + bias_g + rng.normal(0, 0.2))

    def retrieve(model, target):
        w = model.width_for(target)
        return GraspSample(w, (w - 10) / 5 + rng.normal(0, 0.2), target)
    return database, retrieve


def test_refinement_repairs_a_biased_database_equation():
    rng = np.random.default_rng(3)
    database, retrieve = _linear_world(2.0, rng)
    db = [database(w) for w in cal.PAPER_WIDTHS_MM]
    lsr = cal.LeastSquares().fit(db)
    lsr.score(cal.retrieval_round(lsr, retrieve))
    ref = cal.IterativeRefinement().fit(db)
    r2 = ref.refine(retrieve)
    assert lsr.r2 < 0.7 < 0.97 < r2
    assert ref.a == pytest.approx(5.0, rel=0.05)


def test_refinement_keeps_y1_when_the_refit_is_worse():
    # A retrieval that rewards the first equation only: y2 always scores lower and is dropped.
    calls = []

    def retrieve(model, target):
        calls.append((model.a, model.b))
        good = len(calls) <= 11 or (len(calls) - 1) // 11 % 2 == 0
        return GraspSample(model.width_for(target), target if good else target * 0.5 + 3, target)
    ref = cal.IterativeRefinement(5.0, 10.0)
    ref.refine(retrieve, iterations=2)
    assert (ref.a, ref.b) == (5.0, 10.0) and ref.r2 == 1.0


def test_ours_learns_the_covariates_and_tracks_drift():
    rng = np.random.default_rng(5)

    def grams(w, bed, drift=0.0):
        return 0.16 * w * min(bed, 20.0) / 20.0 - 1.0 + drift + rng.normal(0, 0.2)
    samples = []
    for w in np.linspace(30, 110, 30):
        bed = rng.uniform(10, 30)
        samples.append(GraspSample(w, grams(w, bed), None, 1.0, bed))
    ours = cal.AdaptiveWidth().fit(samples)
    lsr = cal.LeastSquares().fit(samples)
    errs_ours, errs_lsr = [], []
    for i in range(40):
        bed = rng.uniform(10, 30)
        target = rng.uniform(5, 15)
        feats = {"fill": 1.0, "bed_mm": bed}
        w = ours.width_for(target, feats)
        got = grams(w, bed, drift=-1.5 if i >= 10 else 0.0)
        ours.update(GraspSample(w, got, target, 1.0, bed))
        errs_ours.append(got - target)
        errs_lsr.append(grams(lsr.width_for(target), bed, drift=-1.5 if i >= 10 else 0.0) - target)
    assert np.sqrt(np.mean(np.square(errs_ours[20:]))) < 0.6 * np.sqrt(np.mean(np.square(errs_lsr[20:])))


def test_ours_width_is_monotone_and_clamped():
    ours = cal.AdaptiveWidth().fit([GraspSample(w, w / 6) for w in (40, 60, 80, 100)])
    widths = [ours.width_for(g) for g in (2.0, 8.0, 12.0, 16.0, 200.0)]
    assert widths == sorted(widths)
    assert widths[-1] == cal.W_MAX_MM


@pytest.mark.parametrize("model", [
    cal.LinearInterpolation().fit(_db([(40, 5.0), (70, 9.0), (100, 16.0)])),
    cal.LeastSquares(5.5, 11.0),
    cal.IterativeRefinement(6.0, 4.0),
    cal.AdaptiveWidth().fit([GraspSample(w, w / 7, None, 0.9 + w / 1000, 20 + w / 10) for w in range(30, 120, 10)]),
])
def test_round_trip_through_dict(model):
    model.r2 = 0.93
    back = cal.model_from_dict(model.to_dict())
    feats = {"fill": 0.95, "bed_mm": 25.0}
    assert type(back) is type(model) and back.r2 == 0.93
    for g in (3.0, 7.5, 14.0):
        assert back.width_for(g, feats) == pytest.approx(model.width_for(g, feats))


def test_grasp_volume_experiment_runs_every_method():
    rng = np.random.default_rng(11)

    def retrieve(model, target):
        w = model.width_for(target, {"fill": 1.0, "bed_mm": 25.0})
        return GraspSample(w, 0.0012 * w * w + 0.05 * w + rng.normal(0, 0.4), target, 1.0, 25.0)
    out = cal.grasp_volume_experiment(retrieve)
    assert len(out["database"]) == 6
    for m in ("interpolation", "least_squares", "refinement", "ours"):
        assert out[m].r2 is not None and out[m].r2 > 0.5


def test_width_on_curve_inverts_the_rising_part_and_clamps():
    widths = np.array([10.0, 20.0, 30.0, 40.0])
    curve = np.array([1.0, 3.0, 2.0, 5.0])  # dips at 30 mm: the rising envelope is 1, 3, 3, 5
    assert cal.width_on_curve(widths, curve, 2.0) == pytest.approx(15.0)
    assert cal.width_on_curve(widths, curve, 4.0) == pytest.approx(35.0)
    assert cal.width_on_curve(widths, curve, 0.5) == 10.0 and cal.width_on_curve(widths, curve, 9.0) == 40.0


def test_ours_expects_little_of_a_narrow_top_up_fitted_on_wide_grasps_only():
    # The §3.1 grasps are all 40-115 mm; a top-up is made at 10-30 mm, where a closed claw's zero
    # is the only thing the model knows. The drawer's curve here: 0.18 g/mm, slightly convex.
    def grams(w):
        return 0.18 * w + 0.0004 * w * w
    ours = cal.AdaptiveWidth().fit([GraspSample(w, grams(w)) for w in cal.PAPER_WIDTHS_MM for _ in range(5)])
    for w in (10.0, 20.0, 30.0):
        assert ours.predict(w) == pytest.approx(grams(w), abs=0.3)


def test_an_ours_calibration_of_another_form_is_refused_by_name():
    stored = cal.AdaptiveWidth().fit([GraspSample(w, w / 6) for w in (40, 60, 80, 100)]).to_dict()
    stored["theta"] = stored["theta"] + [0.0]
    with pytest.raises(ValueError, match="5 terms.*calibration again"):
        cal.model_from_dict(stored)


@pytest.mark.parametrize("fills", ["varied", "always full"])
def test_ours_stays_sound_over_a_cells_lifetime_of_grasps(fills):
    """Forgetting inflates the covariance along what the grasps do not excite; unchecked, the
    widths went erratic after about a thousand grasps and NaN after some more."""
    rng = np.random.default_rng(0)
    m = cal.AdaptiveWidth().fit([GraspSample(w, w / 5 + rng.normal(0, 0.7), None, 0.9, 30.0)
                                 for w in np.linspace(40, 115, 16)])
    for _ in range(5000):
        w = rng.uniform(10, 70)
        fill = 1.0 if fills == "always full" else rng.uniform(0.8, 1.0)
        m.update(GraspSample(w, w / 5 + rng.normal(0, 0.7), None, fill, rng.uniform(20, 40)))
    assert np.allclose(m.P, m.P.T) and np.all(np.linalg.eigvalsh(m.P) <= m.prior_scale + 1e-9)
    assert m.width_for(6.0, {"fill": 0.9, "bed_mm": 30.0}) == pytest.approx(30.0, abs=3.0)


def test_least_squares_of_grasps_at_one_width_only_gives_that_width():
    fitted = cal.LeastSquares().fit([GraspSample(40.0, g) for g in (5.0, 6.0, 7.0)])
    assert fitted.a == pytest.approx(0.0) and fitted.b == pytest.approx(40.0)
