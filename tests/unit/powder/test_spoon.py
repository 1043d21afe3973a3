"""The shelf's watch over its resting spoon (shelf_weigher_node.spoon)."""
import numpy as np
import pytest

from shelf_weigher_node.spoon import HOLD_S, SpoonWatch

PERIOD_S = 0.1  # the shelves' 10 Hz telemetry


def feed(watch, readings, t0=0.0, stable=True, idle=True):
    """Push readings one telemetry period apart; the turns the watch reported, with their time."""
    turns = []
    for k, grams in enumerate(readings):
        t = t0 + k * PERIOD_S
        turned = watch.push(t, grams, stable, idle)
        if turned is not None:
            turns.append((round(t, 3), turned))
    return turns


def noise(n, seed=3, sigma=0.02):
    return list(np.random.default_rng(seed).normal(0.0, sigma, n))


def test_an_empty_spoon_stays_clean_through_load_cell_noise():
    assert feed(SpoonWatch(), noise(600)) == []


def test_powder_left_at_rest_turns_the_spoon_dirty_after_the_hold_and_emptying_cleans_it():
    watch = SpoonWatch()
    n = round(HOLD_S / PERIOD_S)
    readings = noise(20) + [0.15 + g for g in noise(3 * n, seed=4)] + noise(3 * n, seed=5)
    turns = feed(watch, readings)
    assert turns == [(round((20 + n) * PERIOD_S, 3), True), (round((20 + 4 * n) * PERIOD_S, 3), False)]
    assert not watch.dirty


def test_a_short_swing_or_an_unsettled_reading_is_no_verdict():
    watch = SpoonWatch()
    n = round(HOLD_S / PERIOD_S)
    swing = [0.5] * (n - 1)  # shorter than the hold
    assert feed(watch, noise(10) + swing + noise(10)) == []
    assert feed(watch, [0.5] * (3 * n), stable=False) == []


def test_a_dose_running_is_not_a_resting_spoon():
    watch = SpoonWatch()
    assert feed(watch, [5.0] * 100, idle=False) == []
    # Once idle again the hold starts afresh.
    n = round(HOLD_S / PERIOD_S)
    assert feed(watch, [5.0] * (n + 1), t0=10.0) == [(round(10.0 + n * PERIOD_S, 3), True)]


def test_drift_below_zero_is_dirty_too():
    watch = SpoonWatch()
    assert feed(watch, [-0.3] * 40)[0][1] is True


def test_a_slow_zero_drift_is_followed_for_hours_but_a_step_of_residue_on_top_of_it_is_not():
    watch = SpoonWatch()
    drift_g_per_s = 1e-5  # the simulated cell's warm-up drift (sim_hardware/loadcell.py)
    hours = 5
    n = round(hours * 3600 / PERIOD_S)
    readings = [drift_g_per_s * k * PERIOD_S + g for k, g in enumerate(noise(n, seed=6))]
    assert feed(watch, readings) == []
    assert watch.zero_g == pytest.approx(drift_g_per_s * hours * 3600, abs=0.02)  # 0.18 g followed
    t0 = n * PERIOD_S
    residue = [watch.zero_g + 0.15 + g for g in noise(100, seed=7)]
    assert [turn for _, turn in feed(watch, residue, t0=t0)] == [True]


def test_a_tare_sets_the_zero_again():
    watch = SpoonWatch()
    feed(watch, [0.05] * 600)  # a minute at 0.05 g, within the band: the zero creeps towards it
    assert 0.0 < watch.zero_g < 0.05
    watch.tared()
    assert watch.zero_g == 0.0
