import json
import math

import numpy as np
import pytest

from shelf_weigher_node.discharge import (STOP, CoarseFine, ConstantSpeed, Drive, InflightLearner, StableReading,
                                          fit_breakpoint)
from sim_hardware.powder import GEOMETRY, POWDERS, GallipotBase

PERIOD = 1 / 80


def dose(controller, powder="reference", seed=1, t_max=200.0, noise_g=0.0):
    """Run a controller on a gallipot with an ideal (lag-free) scale reading the true spoon mass."""
    base = GallipotBase(POWDERS[powder], 500.0)
    rng = np.random.default_rng(seed)
    spoon, t = 0.0, 0.0
    drive = controller.update(0.0, 0.0)
    while not controller.done and t < t_max:
        base.drive(t, PERIOD, drive.rate_hz, rng, drive.steps)
        pieces, lumps = base.landings(t, t + PERIOD)
        spoon += sum(g for *_, g in pieces) + sum(g for _, g in lumps)
        t += PERIOD
        drive = controller.update(t, spoon + rng.normal(0.0, noise_g))
    return spoon + base.pending_g(), t


def test_constant_speed_runs_until_the_target_then_stops_for_good():
    c = ConstantSpeed(3.0, rate_hz=100.0)
    assert c.update(0.0, 0.0) == Drive(100.0)
    assert c.update(1.0, 2.99) == Drive(100.0) and not c.done
    assert c.update(1.1, 3.01) == STOP and c.done and c.stop_g == 3.01
    assert c.update(1.2, 2.5) == STOP  # a dip after the stop does not restart it
    assert c.report() == {"stop_g": 3.01}


def test_constant_speed_overshoots_by_what_is_in_flight():
    delivered, _ = dose(ConstantSpeed(3.0))
    assert delivered > 3.0


def test_stable_reading_gate():
    gate = StableReading(window_s=0.5, band_g=0.02)
    assert not any(gate.push(k * PERIOD, 0.0) for k in range(20))  # window not yet full
    assert gate.push(0.6, 0.0) and gate.value == pytest.approx(0.0)
    gate.reset()
    rng = np.random.default_rng(2)
    ramp = [gate.push(k * PERIOD, 0.1 * k * PERIOD + rng.normal(0, 0.005)) for k in range(100)]
    assert not any(ramp)  # a 0.1 g/s trickle is not stable
    gate.reset()
    noisy = [gate.push(k * PERIOD, 5.0 + rng.normal(0, 0.02)) for k in range(100)]
    assert noisy[-1]


def test_breakpoint_fit_finds_the_bend():
    t = np.arange(0.0, 5.0, PERIOD)
    g = np.where(t < 1.7, 0.6 * t, 0.6 * 1.7 + 0.05 * (t - 1.7)) + np.random.default_rng(3).normal(0, 0.01, t.size)
    assert fit_breakpoint(list(zip(t, g)), 0.0) == pytest.approx(1.7, abs=0.1)
    assert math.isnan(fit_breakpoint([(0.0, 0.0)], 0.0))


@pytest.mark.parametrize("powder", ["reference", "granule"])
def test_coarse_fine_lands_within_tolerance_and_reports_its_phases(powder):
    lead = POWDERS[powder].pipe_s + GEOMETRY.fall_s
    c = CoarseFine(8.0, lead_s=lead, inflight_s=0.8, fresh_g_per_s=1.5)
    delivered, t = dose(c, powder)
    assert c.done and delivered == pytest.approx(8.0, abs=0.1)
    r = c.report()
    assert 0 < r["cut_s"] < r["stop_s"] < t
    assert r["fine_g_per_s"] < r["coarse_g_per_s"]


@pytest.mark.parametrize("powder", ["reference", "granule"])
def test_a_long_fine_phase_shows_the_transport_delay(powder):
    lead = POWDERS[powder].pipe_s + GEOMETRY.fall_s
    c = CoarseFine(8.0, lead_s=lead, fine_g=0.6, inflight_s=0.8, fresh_g_per_s=1.5)
    dose(c, powder)
    assert c.report()["lead_seen_s"] == pytest.approx(lead, abs=0.3)


def test_coarse_fine_tops_up_when_the_settled_reading_is_short():
    c = CoarseFine(5.0, lead_s=1.7, inflight_s=8.0)  # expects far more after the stop than comes
    delivered, _ = dose(c)
    assert c.topups >= 1 and c.first_settled_g < 5.0 - c.tolerance_g
    assert delivered > c.first_settled_g


def test_coarse_fine_goes_back_to_coarse_when_the_cut_came_far_too_early():
    # A wildly high fresh-rate prior cuts the coarse feed after a fraction of a second.
    early = CoarseFine(10.0, lead_s=1.7, fresh_g_per_s=20.0)
    delivered, t = dose(early)
    stuck_in_fine = CoarseFine(10.0, lead_s=1.7, fresh_g_per_s=20.0)
    stuck_in_fine.RESUME_G = math.inf
    _, t_fine = dose(stuck_in_fine)
    assert early.done and delivered == pytest.approx(10.0, abs=0.1)
    assert t < 0.7 * t_fine


def test_a_resumed_coarse_run_is_bounded_by_the_first_runs_landed_rate():
    # Synthetic readings: the first run (cut blind by a 20 g/s prior) landed 1.0 g over its
    # 0.5 s, i.e. 2 g/s; the resumed run may then count on at most that, not on the prior.
    c = CoarseFine(10.0, lead_s=1.0, fresh_g_per_s=20.0, fine_g=0.1)
    t, drive = 0.0, None
    while c.phase == "coarse":
        t += PERIOD
        drive = c.update(t, 0.0)
    cut = c.report()["cut_s"]
    while c.phase == "fine":
        t += PERIOD
        drive = c.update(t, 1.0)
    assert c.phase == "coarse" and drive.rate_hz == c.coarse_hz
    assert c._release_g_per_s == pytest.approx(1.0 / cut, rel=1e-6)
    assert c.fresh_seen_g_per_s == pytest.approx(1.0 / cut, rel=1e-6)


def test_a_blind_first_run_counts_what_has_landed_as_no_longer_in_flight():
    # Synthetic readings: a 1 g/s prior, lead 1 s; by 1.5 s of running 1.0 g has landed, more
    # than the prior's 0.5 g, so less than the prior's whole lead (1.0 g) is still on its way.
    c = CoarseFine(10.0, lead_s=1.0, fresh_g_per_s=1.0)
    t = 0.0
    while t < 1.5 - 1e-9:
        t += PERIOD
        c.update(t, 0.0 if t < 1.0 else 2.0 * (t - 1.0))
    assert c.phase == "coarse"
    assert c._coarse_in_flight(t) == pytest.approx(1.5 - c._recent.median(), abs=1e-9)
    assert 0.5 < c._coarse_in_flight(t) < 1.0
    # Before anything lands, all released so far is on its way.
    early = CoarseFine(10.0, lead_s=1.0, fresh_g_per_s=1.0)
    for k in range(1, 41):
        early.update(k * PERIOD, 0.0)
    assert early._coarse_in_flight(40 * PERIOD) == pytest.approx(40 * PERIOD)


def test_a_first_run_that_reached_its_measured_rate_does_not_report_a_fresh_rate():
    c = CoarseFine(20.0, lead_s=1.0, fresh_g_per_s=1.5)
    dose(c, seed=3)
    assert c.done and c.report()["cut_s"] > c.lead_s + c.COARSE_WINDOW_S
    assert math.isnan(c.fresh_seen_g_per_s)


@pytest.mark.parametrize("seed", [4, 5])
def test_small_doses_get_faster_once_the_powder_is_learned(seed):
    learner = InflightLearner()
    times = []
    for _ in range(3):
        c = CoarseFine(3.0, **learner.params("reference"))
        delivered, t = dose(c, seed=seed)
        assert delivered == pytest.approx(3.0, abs=0.1)
        times.append(t)
        learner.update("reference", c.report())
    assert times[-1] < 0.95 * times[0]


@pytest.mark.parametrize("seed", range(6))
def test_a_dose_under_a_gram_runs_slow_and_the_pipe_does_not_overdose_it(seed):
    learned = InflightLearner()
    learned.update("reference", {"lead_seen_s": 1.7, "fresh_g_per_s": 1.3})
    c = CoarseFine(0.3, **learned.params("reference"))
    assert c.update(0.0, 0.0).rate_hz == CoarseFine.SMALL_DOSE_HZ
    delivered, _ = dose(c, seed=seed)
    # At the fine feed's 25 Hz what the pipe held at the stop came on top: up to +0.08 g on these
    # seeds with this lag-free scale, +0.16 g on the cell's load cell (bench seeds 11, 0, 1, 2).
    assert c.done and delivered == pytest.approx(0.3, abs=0.065)
    before = dict(learned.table["reference"])
    assert learned.update("reference", c.report()) == learned.params("reference")
    assert learned.table["reference"] == before  # a slow dose teaches nothing of the coarse stream
    assert CoarseFine(1.0).update(0.0, 0.0).rate_hz == 400.0


def test_coarse_fine_ignores_a_single_ringing_sample():
    c = CoarseFine(10.0)
    for k in range(200):
        c.update(k * PERIOD, 0.02 * k)
    c.update(200 * PERIOD, 50.0)  # one glitch far above the target
    assert c.phase == "coarse"


def test_learner_moves_towards_observations_within_limits_and_round_trips():
    learner = InflightLearner(gain=0.5, default_lead_s=2.0, default_inflight_s=0.5, default_fresh_g_per_s=1.5)
    report = {"lead_seen_s": "1.8", "fresh_g_per_s": "1.2", "fine_g_per_s": "0.05", "stop_g": "4.98",
              "first_settled_g": "5.01", "dose": "ignored-text"}
    p = learner.update("reference", report)
    assert p["lead_s"] == pytest.approx(1.8)  # the first reading replaces the default
    assert p["fresh_g_per_s"] == pytest.approx(1.2)
    assert p["inflight_s"] == pytest.approx(0.55)  # 0.5 + 0.5 * (0.6 - 0.5): averaged from the start
    p = learner.update("reference", {"lead_seen_s": 1.6})
    assert p["lead_s"] == pytest.approx(1.7)
    p = learner.update("reference", {"lead_seen_s": 20.0})  # a misread dose moves it by 25 % at most
    assert p["lead_s"] == pytest.approx(1.7 * 1.25)
    p = learner.update("reference", {"lead_seen_s": "nan"})
    assert p["lead_s"] == pytest.approx(1.7 * 1.25)
    assert learner.params("granule") == learner.default  # powders do not mix
    clone = InflightLearner.from_dict(json.loads(json.dumps(learner.to_dict())))
    assert clone.params("reference") == learner.params("reference") and clone.table["reference"]["n"] == 4


@pytest.mark.parametrize("seed", [6, 7])
def test_the_settled_reading_waits_out_the_pipes_transit_after_a_stop(seed):
    # After the stop the pipe trickles on at 0.03 g/s for 1.8 s, too slowly for the stable-reading
    # band; the reading the controller decides on must still include all of it.
    rng = np.random.default_rng(seed)
    c = CoarseFine(1.0, lead_s=2.0, settle_s=0.3)
    t = 0.0
    c.update(t, 1.0)
    while c.phase != "settle":  # at the target from the start: cut, then stop at once
        t += PERIOD
        c.update(t, 1.0)
    t_stop = t
    while not c.done and t < t_stop + 5.0:
        t += PERIOD
        grams = 1.0 + 0.03 * min(t - t_stop, 1.8) + rng.normal(0.0, 0.005)
        assert c.update(t, grams) == STOP
    assert c.done and c.topups == 0
    assert t >= t_stop + c.lead_s
    assert c.settled_g == pytest.approx(1.0 + 0.03 * 1.8, abs=0.01)
