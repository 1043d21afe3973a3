"""The §3.1 experiment of the in-process claw cell: one herb's figures must not follow from another's."""
from dispense_tools.sim_claw_cell import PAPER_METHODS, table3

METHODS = PAPER_METHODS + ("ours",)


def _grams(experiment):
    return [s.grams for s in experiment["database"]] + [
        s.grams for m in ("interpolation", "least_squares") for s in experiment[m + ".results"]]


def test_a_herbs_experiment_is_the_same_whatever_ran_before_it():
    # On one shared cell the grasps on lilyturf (ours' included) moved the random draws of every
    # herb after it, so changing ours changed the paper's methods' R² on the other herbs.
    alone = table3(4, herbs=["radix_glehniae"], iterations=1)["radix_glehniae"]
    after = table3(4, herbs=["dwarf_lilyturf_tuber", "radix_glehniae"], iterations=1)["radix_glehniae"]
    assert _grams(alone) == _grams(after)
    assert [alone[m].r2 for m in METHODS] == [after[m].r2 for m in METHODS]
