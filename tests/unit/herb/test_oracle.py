"""The benchmark's oracle width model and truth probe, which read the simulated drawer (bounds and
records, not algorithms)."""
import pathlib
from types import SimpleNamespace

import numpy as np
import pytest

from bench.herb import OracleWidth, PartialOracle, TruthProbe
from claw_cell_node import calibration as cal
from claw_cell_node.calibration import GraspSample
from sim_hardware.herbs import HERBS, Drawer

AT = {"fill": 1.0, "bed_mm": 25.0, "x_mm": 50.0, "y_mm": 100.0}


def _drawer(seed=3):
    return Drawer(HERBS["radix_glehniae"], 250.0, np.random.default_rng(seed))


def _scan_model():
    return cal.LeastSquares(5.0, 10.0)


def test_oracle_aims_at_the_simulations_own_expectation_there():
    d = _drawer()
    oracle = OracleWidth(d, _scan_model())
    w = oracle.width_for(8.0, AT)
    mean, _ = d.expected_grasp(50.0, 100.0, w)
    assert mean == pytest.approx(8.0, abs=0.15)  # the 2.5 mm grid's interpolation
    assert oracle.predict(w, AT) == pytest.approx(8.0, abs=0.01)
    # before the scan, the calibrated model: the ROI's size
    assert oracle.width_for(8.0) == _scan_model().width_for(8.0)


def test_oracle_follows_the_drawer_as_it_is_grasped_from():
    d = _drawer()
    oracle = OracleWidth(d, _scan_model())
    before = oracle.predict(60.0, AT)
    d.grasp(50.0, 100.0, 60.0)  # the crater where the oracle looks
    assert oracle.predict(60.0, AT) < 0.5 * before


def test_probe_passes_the_model_through_and_notes_the_truth_of_each_grasp():
    d = _drawer()
    inner = cal.AdaptiveWidth().fit([GraspSample(w, w / 8, None, 1.0, 25.0) for w in range(30, 120, 10)])
    twin = cal.AdaptiveWidth().fit([GraspSample(w, w / 8, None, 1.0, 25.0) for w in range(30, 120, 10)])
    world = SimpleNamespace(placed=(3, 1.5))  # the claw firmware's: PLACEs made, grams of the last
    probe = TruthProbe(inner, d, world)
    w = probe.width_for(9.0, AT)
    assert w == twin.width_for(9.0, AT) and probe.predict(w, AT) == twin.predict(w, AT)
    truth = d.expected_grasp(50.0, 100.0, round(w, 1))
    got = d.grasp(50.0, 100.0, w).portion.grams
    world.placed = (4, got - 0.02)  # what reached the pan, a piece fallen on the way
    reading = round(got, 1)
    probe.update(GraspSample(w, reading, 9.0, 1.0, 25.0))
    assert probe.noted == [(9.0, got - 0.02, *truth)]  # the truth, not the pan's reading
    assert inner.history and inner.history[-1].grams == reading  # the model learnt from it as ours does
    probe.width_for(9.0, AT)
    probe.update(GraspSample(w, 0.0, 9.0, 1.0, 25.0))  # came up empty: nothing placed
    assert probe.noted[-1][1] == 0.0


def _ours():
    return cal.AdaptiveWidth().fit([GraspSample(w, w / 8, None, 1.0, 25.0) for w in range(30, 120, 10)])


def test_told_the_packing_ours_scales_its_curve_by_it_and_learns_the_rest():
    d = _drawer()
    told = PartialOracle(_ours(), d, "packing")
    w = told.width_for(9.0, AT)
    factor = d.packing_over(50.0, 100.0, w)
    assert factor != 1.0
    assert told.predict(w, AT) == pytest.approx(_ours().predict(w, AT) * factor, rel=0.02)  # the 2.5 mm grid
    assert told.predict(w, AT) == pytest.approx(9.0, abs=0.05)
    assert told.width_for(9.0) == _ours().width_for(9.0)  # before the scan, ours as it is
    told.update(GraspSample(w, 9.5, 9.0, 1.0, 25.0))
    assert told.model.history[-1].grams == pytest.approx(9.5 / factor)
    assert told.history[-1].grams == 9.5


def test_told_the_pushed_pieces_ours_expects_less_on_a_craters_rim():
    d = _drawer()
    told = PartialOracle(_ours(), d, "pushed")
    rim = {**AT, "y_mm": 100.0 + 40.0}
    before = told.predict(40.0, rim)
    assert before == pytest.approx(_ours().predict(40.0, rim), rel=0.01)  # nothing pushed yet
    d.grasp(50.0, 100.0, 60.0)
    factor = told._factor((50.0, 140.0), 40.0)  # the pushed pieces' share of what they would give
    assert factor < 1.0
    assert told.predict(40.0, rim) == pytest.approx(before * factor, rel=0.02)


def test_only_the_benchmark_reads_the_simulations_truth():
    root = pathlib.Path(__file__).resolve().parents[3]
    for package in ("claw_cell_node", "vision_node", "master_node", "dispense_common", "dispense_tools"):
        for path in (root / package).rglob("*.py"):
            text = path.read_text()
            for truth in ("expected_grasp", "packing_over", "OracleWidth", "PartialOracle"):
                assert truth not in text, path
