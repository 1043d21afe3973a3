import math

import numpy as np
import pytest

from sim_hardware import powder as P
from sim_hardware.powder import GEOMETRY, POWDERS, REFERENCE, GallipotBase


def run_for(base: GallipotBase, seconds: float, hz: float, rng, t0: float = 0.0, dt: float = 0.0125,
            lumps_too: bool = True) -> float:
    """Drive the element and collect what lands until t0 + seconds; returns landed grams."""
    landed = 0.0
    for k in range(round(seconds / dt)):
        t = t0 + k * dt
        base.drive(t, dt, hz, rng)
        pieces, lumps = base.landings(t, t + dt)
        landed += sum(g for *_, g in pieces) + (sum(g for _, g in lumps) if lumps_too else 0.0)
    return landed


def test_fresh_rate_at_100_hz_is_table_6s():
    released = []
    for seed in range(40):  # a tooth's load spreads by 25 %: average over gallipots
        base = GallipotBase(REFERENCE, 500.0)
        assert base.drive(0.0, 1.0, 100.0, np.random.default_rng(seed)) == pytest.approx(100.0)
        released.append(500.0 - base.stock_g)
    # 4 teeth, the bed compacting a little from the first: the fresh rate times their slow-down.
    slowdown = np.mean([P.TABLE6_FLOOR + (1 - P.TABLE6_FLOOR) * np.exp(-k / P.TABLE6_TEETH) for k in range(4)])
    assert np.mean(released) == pytest.approx(P.TABLE6_FRESH_G_PER_S * slowdown, rel=0.05)


def test_rate_slows_to_the_floor_and_coupling_loosens_the_bed():
    base = GallipotBase(REFERENCE, 500.0)
    rng = np.random.default_rng(2)
    stock = base.stock_g
    base.drive(0.0, 60.0, 100.0, rng)  # 240 teeth: well past the slow-down
    late_start = base.stock_g
    base.drive(60.0, 10.0, 100.0, rng)
    late = late_start - base.stock_g
    assert late / 10.0 == pytest.approx(P.TABLE6_FRESH_G_PER_S * P.TABLE6_FLOOR, rel=0.2)
    base.couple()
    before = base.stock_g
    base.drive(70.0, 1.0, 100.0, rng)
    assert before - base.stock_g > 1.5 * late / 10.0
    assert stock > late_start


def test_pockets_fill_less_at_speed():
    assert GEOMETRY.fill(REFERENCE, 100.0) > 0.99
    assert GEOMETRY.fill(REFERENCE, 400.0) < 0.8
    assert GEOMETRY.fill(POWDERS["fine_extract"], 400.0) < GEOMETRY.fill(REFERENCE, 400.0)


def test_powder_lands_after_the_pipe_and_the_fall():
    base = GallipotBase(POWDERS["granule"], 500.0)
    rng = np.random.default_rng(3)
    delay = POWDERS["granule"].pipe_s + GEOMETRY.fall_s
    assert run_for(base, delay - 0.05, 400.0, rng, lumps_too=False) == 0.0  # clumps break off at the outlet
    assert run_for(base, 0.5, 400.0, rng, t0=delay - 0.05) > 0.1


def test_after_a_stop_the_pipe_slides_on_at_most_its_holdup_and_keeps_the_rest():
    base = GallipotBase(REFERENCE, 500.0)
    rng = np.random.default_rng(4)
    run_for(base, 5.0, 100.0, rng)
    held_at_stop = base.held_g()
    after = run_for(base, 5.0, 0.0, rng, t0=5.0)
    assert 0.0 <= after <= held_at_stop
    assert base.pending_g() == pytest.approx(0.0, abs=1e-12)
    # The rest waits in the pipe and comes out first, before any new powder, when the element turns again.
    kept = sum(grams for *_, grams in base._parcels)
    assert kept > 0
    first = REFERENCE.pipe_s + GEOMETRY.fall_s - 0.02
    assert run_for(base, first, 100.0, rng, t0=20.0, lumps_too=False) == pytest.approx(kept, rel=1e-9)


def test_mass_is_conserved():
    base = GallipotBase(POWDERS["fine_extract"], 200.0)
    rng = np.random.default_rng(5)
    landed = run_for(base, 30.0, 400.0, rng) + run_for(base, 5.0, 0.0, rng, t0=30.0)
    assert landed + base.held_g() + base.stock_g == pytest.approx(200.0, rel=1e-9)


def test_cohesive_powder_drops_clumps():
    sticky = GallipotBase(POWDERS["fine_extract"], 500.0)
    free = GallipotBase(POWDERS["granule"], 500.0)
    rng = np.random.default_rng(6)
    for base in (sticky, free):
        for k in range(400):
            base.drive(k * 0.05, 0.05, 400.0, rng)
    def mean_lump(base):
        return np.mean([g for _, g in base._lumps])

    assert mean_lump(sticky) > 3 * mean_lump(free) and max(g for _, g in sticky._lumps) > 0.1
    assert POWDERS["fine_extract"].clump_g > POWDERS["granule"].clump_g


def test_empty_gallipot_runs_dry():
    base = GallipotBase(REFERENCE, 0.6)
    rng = np.random.default_rng(7)
    run_for(base, 30.0, 100.0, rng)
    assert base.stock_g < 0.25  # the last grams no longer fill the pockets
    base.empty()
    assert run_for(base, 5.0, 100.0, rng, t0=40.0) == pytest.approx(0.0, abs=0.2)


def test_take_pending_removes_what_is_falling():
    base = GallipotBase(REFERENCE, 500.0)
    rng = np.random.default_rng(8)
    base.drive(0.0, 2.0, 100.0, rng)
    base.drive(2.0, 0.1, 0.0, rng)
    pending = base.pending_g()
    assert base.take_pending() == pytest.approx(pending)
    assert base.pending_g() == 0.0 and math.isfinite(base.held_g())


def test_a_clump_still_falling_counts_as_pending():
    # A clump lands fall_s after it breaks off: a dose stopped in that moment (a cancel, a
    # failure) must still count it as delivered.
    base = GallipotBase(POWDERS["fine_extract"], 500.0)
    rng = np.random.default_rng(9)
    k = 0
    while not base._lumps:
        base.drive(k * 0.05, 0.05, 400.0, rng)
        k += 1
    lumps_g = sum(g for _, g in base._lumps)
    base.drive(k * 0.05, 0.05, 0.0, rng)
    pending = base.pending_g()
    assert pending >= lumps_g > 0
    assert base.take_pending() == pytest.approx(pending)
