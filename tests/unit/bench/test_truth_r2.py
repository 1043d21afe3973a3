"""Table 3 scored on the simulation's truth takes, for each method, the grasps of the round whose
R² on the pan readings that method reports."""
from types import SimpleNamespace

import pytest

from bench.calibration_herb import truth_r2
from claw_cell_node.calibration import GraspSample, r_squared

TARGETS = [5.0, 8.0, 11.0, 14.0]


def round_of(grams, width=50.0):
    return [GraspSample(width, g, t) for g, t in zip(grams, TARGETS)]


@pytest.mark.parametrize("kept", [True, False])
def test_each_method_is_scored_on_the_true_grams_of_its_own_round(kept):
    database = [GraspSample(w, w / 8) for w in (40.0, 70.0, 100.0)]
    interp, lsr = round_of([5.5, 7.0, 12.0, 13.0]), round_of([4.0, 9.0, 10.0, 15.0])
    worse, better = round_of([7.0, 6.0, 13.0, 12.0]), round_of([5.2, 8.1, 10.9, 14.2])
    r1, r2 = (worse, better) if kept else (better, worse)
    rounds = round_of([1.0, 2.0, 3.0, 4.0]) + round_of([4.0, 3.0, 2.0, 1.0]) + r1 + r2  # two iterations
    reported = r_squared(TARGETS, [s.grams for s in (r2 if kept else r1)])
    ours = round_of([5.0, 8.5, 11.0, 13.5])
    grasps = database + interp + lsr + rounds + ours
    truths = [s.grams + 0.01 * i for i, s in enumerate(grasps)]  # what reached the pan, told apart

    def truth_of(results):
        start = next(i for i, s in enumerate(grasps) if s is results[0])
        return r_squared(TARGETS, truths[start:start + len(results)])
    experiment = {"database": database, "interpolation.results": interp, "least_squares.results": lsr,
                  "refinement": SimpleNamespace(rounds=rounds, r2=reported), "ours.results": ours,
                  "truths": truths}
    assert truth_r2(experiment) == {"interpolation": truth_of(interp), "least_squares": truth_of(lsr),
                                    "refinement": truth_of(better), "ours": truth_of(ours)}
