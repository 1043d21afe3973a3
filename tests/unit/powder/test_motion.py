import numpy as np
import pytest

from shelf_weigher_node import motion

GALLIPOT_CM = (19.2, 36.4, 54.7, 71.5, 89.4)
TABLE2_S = (1.1, 1.8, 2.4, 3.0, 3.6)
TABLE4_S = (1.3, 2.0, 2.6, 3.2, 3.8)


@pytest.mark.parametrize("kind", motion.PROFILES)
@pytest.mark.parametrize("distance", [3.0, 500.0, 2119.0, 9868.0])
def test_profile_reaches_distance_and_rests_at_both_ends(kind, distance):
    move = motion.plan_move(kind, distance, 3125.0, 0.6)
    assert float(move.position(move.duration)) == pytest.approx(distance, rel=1e-9)
    assert float(move.velocity(0.0)) == pytest.approx(0.0, abs=1e-9)
    assert float(move.velocity(move.duration)) == pytest.approx(0.0, abs=1e-6)
    assert float(move.velocity(move.duration / 2)) == pytest.approx(move.v_peak)
    t = np.linspace(0, move.duration, 4001)
    assert np.all(np.diff(move.position(t)) >= -1e-9)  # never backs up


@pytest.mark.parametrize("distance", [500.0, 9868.0])
def test_scurve_eqs_6_to_8_are_continuous_at_every_phase_boundary(distance):
    move = motion.plan_move(motion.SCURVE, distance, 3125.0, 0.664)
    t2, t3, t5 = move.ramp_s, move.ramp_s + move.cruise_s, move.duration
    eps = 1e-9
    scale = {move.position: move.distance, move.velocity: move.v_peak, move.acceleration: move.v_peak / t2}
    for tb in (t2, t3):
        for f, size in scale.items():
            assert float(f(tb - eps)) == pytest.approx(float(f(tb + eps)), abs=1e-6 * size)
    # Eq. 6: the acceleration starts and ends each ramp at zero (beta = alpha t2).
    for tb in (0.0, t2, t3, t5):
        assert float(move.acceleration(tb)) == pytest.approx(0.0, abs=1e-6)
    # Eq. 7 at t2: v(t2) = -alpha/3 t2^3 + beta/2 t2^2.
    alpha, beta = move._alpha_beta()
    assert float(move.velocity(t2)) == pytest.approx(-alpha / 3 * t2**3 + beta / 2 * t2**2)


@pytest.mark.parametrize("kind", motion.PROFILES)
def test_derivatives_agree_with_position(kind):
    move = motion.plan_move(kind, 5000.0, 3125.0, 0.5)
    t = np.linspace(0.01, move.duration - 0.01, 20001)
    v_num = np.gradient(move.position(t), t)
    assert np.max(np.abs(v_num - move.velocity(t))) < 1e-3 * move.v_peak


def test_duration_is_distance_over_speed_plus_ramp():
    move = motion.plan_move(motion.TRAPEZOID, 6000.0, 3000.0, 0.4)
    assert move.duration == pytest.approx(6000.0 / 3000.0 + 0.4)


@pytest.mark.parametrize("kind", motion.PROFILES)
def test_short_move_keeps_the_peak_acceleration(kind):
    full = motion.plan_move(kind, 10000.0, 3125.0, 0.6)
    short = motion.plan_move(kind, 300.0, 3125.0, 0.6)
    assert short.cruise_s == 0.0 and short.v_peak < 3125.0
    t_full = np.linspace(0, full.duration, 20001)
    t_short = np.linspace(0, short.duration, 20001)
    peak_full = np.max(np.abs(full.acceleration(t_full)))
    peak_short = np.max(np.abs(short.acceleration(t_short)))
    assert peak_short == pytest.approx(peak_full, rel=1e-3)


def test_table_ends_exactly_at_the_move_end():
    move = motion.guide_move(motion.TRAPEZOID, 192.0)
    t, s = motion.table(move, 0.01)
    assert t[-1] == pytest.approx(move.duration) and s[-1] == pytest.approx(move.distance)


def test_eq_11_pulses_per_mm_matches_the_calibrated_step():
    # Half steps (theta_e 0.9 deg) on a 5.77 mm pulley give the step size fitted to Tables 2 and 4:
    # eq. 11, A = 360 deg / (2 pi r theta_e) pulses per mm.
    pulses_per_mm = 360.0 / (2.0 * np.pi * 5.77 * 0.9)
    assert 1.0 / pulses_per_mm == pytest.approx(motion.GUIDE_MM_PER_STEP, rel=0.01)


@pytest.mark.parametrize("kind, paper", [(motion.TRAPEZOID, TABLE2_S), (motion.SCURVE, TABLE4_S)])
def test_calibrated_guide_times_match_tables_2_and_4_within_10_percent(kind, paper):
    for d_cm, t_paper in zip(GALLIPOT_CM, paper):
        assert motion.guide_move(kind, d_cm * 10).duration == pytest.approx(t_paper, rel=0.10)


def test_scurve_is_gentler_at_the_start():
    trap, scurve = (motion.guide_move(k, 547.0) for k in (motion.TRAPEZOID, motion.SCURVE))
    assert float(scurve.acceleration(0.0)) == 0.0 < float(trap.acceleration(0.0))


def test_slot_positions_extend_at_the_gallipot_pitch():
    positions = motion.slot_positions_mm(7)
    assert positions[:6] == list(motion.GALLIPOT_MM)
    assert positions[7] - positions[6] == pytest.approx(motion.GALLIPOT_PITCH_MM)


def test_unknown_profile_is_rejected():
    with pytest.raises(ValueError):
        motion.plan_move("sine", 10, 100, 0.1)
