"""Drawer physics: mass bookkeeping, width dependence, disorder after pushing."""
import numpy as np
import pytest

from sim_hardware import herbs
from sim_hardware.herbs import HERBS, YI_GUAN_JIAN, Drawer


def _drawer(key="dwarf_lilyturf_tuber", seed=0, stock=300.0):
    return Drawer(HERBS[key], stock, np.random.default_rng(seed))


def test_table2_maces_give_table4_grams_to_within_its_rounding():
    for key, mace, grams in YI_GUAN_JIAN:
        assert key in HERBS
        if key != "dried_rehmannia_root":  # Table 4 lists 20 g for 7 mace (21.9 g)
            assert abs(mace * 3.125 - grams) <= 0.5


def test_grasp_and_put_back_conserve_mass():
    d = _drawer()
    before = d.grams
    g = d.grasp(70, 85, 70)
    assert g.portion.grams > 0
    assert d.grams + g.portion.grams == pytest.approx(before)
    d.put_back(g.portion, 70, 85)
    assert d.grams == pytest.approx(before)
    d.level()
    assert d.grams == pytest.approx(before)


@pytest.mark.parametrize("key", list(HERBS))
def test_wider_claw_grasps_more(key):
    means = []
    for w in (30, 70, 115):
        got = []
        for seed in range(4):
            d = _drawer(key, seed, HERBS[key].bulk_g_cm3 * 140 * 170 * 30 / 1000)
            got.append(d.grasp(70, 85, w).portion.grams)
        means.append(np.mean(got))
    assert means[0] < means[1] < means[2]


def test_grasp_leaves_a_crater_and_shoves_pieces_aside():
    d = _drawer()
    level_before = float(d.surface_at(70, 85))
    g = d.grasp(70, 85, 80)
    assert g.pushed > 0
    assert float(d.surface_at(70, 85)) < level_before - 3
    assert d.pieces.pushed.max() == 1


def test_pushed_pieces_are_harder_to_grasp():
    # The same bed twice, once with every piece marked as shoved aside three times.
    got = {0: [], 3: []}
    for seed in range(6):
        for pushes in got:
            d = _drawer("chinese_angelica", seed)
            d.pieces.pushed[:] = pushes
            got[pushes].append(d.grasp(70, 85, 70).portion.grams)
    assert np.mean(got[3]) < 0.8 * np.mean(got[0])


def test_thin_bed_gives_less():
    thick = _drawer(stock=300.0).grasp(70, 85, 80).portion.grams
    thin = _drawer(stock=40.0).grasp(70, 85, 80).portion.grams
    assert thin < 0.7 * thick


def test_jaws_stay_inside_the_drawer():
    d = _drawer()
    g = d.grasp(0.0, 500.0, 100.0)
    assert g.x == herbs.CLAW_BREADTH_MM / 2 and g.y == herbs.DRAWER_L_MM - 50.0


def test_same_seed_same_grasp():
    a = _drawer(seed=4).grasp(60, 90, 75).portion.grams
    b = _drawer(seed=4).grasp(60, 90, 75).portion.grams
    assert a == b


def test_empty_drawer_and_wrong_herb():
    d = _drawer()
    taken = d.empty()
    assert d.grams == 0 and taken.grams > 0
    other = _drawer("barbary_wolfberry").grasp(70, 85, 60).portion
    with pytest.raises(ValueError):
        d.put_back(other, 70, 85)


def test_expected_grasp_reads_without_touching_the_drawer():
    d = _drawer("chinese_angelica", seed=4)
    x_before, state = d.pieces.x.copy(), d.rng.bit_generator.state
    first = d.expected_grasp(60, 90, 70)
    assert d.expected_grasp(60, 90, 70) == first
    assert np.array_equal(d.pieces.x, x_before) and d.rng.bit_generator.state == state
    # and the grasp that follows is the one the drawer would have made without the look
    twin = _drawer("chinese_angelica", seed=4)
    assert d.grasp(60, 90, 70).portion.grams == twin.grasp(60, 90, 70).portion.grams


@pytest.mark.parametrize("key", ["dwarf_lilyturf_tuber", "dried_rehmannia_root"])
def test_expected_grasp_is_the_mean_and_spread_of_the_capture_draw(key):
    h = HERBS[key]
    d = _drawer(key, seed=2)
    mean, sd = d.expected_grasp(70, 85, 60)
    got = []
    for seed in range(300):
        twin = _drawer(key, seed=2)
        twin.rng = np.random.default_rng(1000 + seed)  # only the capture draw differs
        got.append(twin.grasp(70, 85, 60).portion.grams * (1 - h.drop_p))  # drop_p: fallen on the way, on average
    assert np.mean(got) == pytest.approx(mean, abs=3 * sd / np.sqrt(len(got)))
    assert np.std(got) == pytest.approx(sd, rel=0.2)
    assert 0 < sd < 0.2 * mean  # a draw over many pieces: far narrower than the grasp


def test_packing_over_reads_the_density_the_drawer_was_laid_with():
    d = _drawer("chinese_angelica", seed=5)
    state = d.rng.bit_generator.state
    under = [d.packing_over(x, y, 60) for x in (20, 70, 120) for y in (30, 85, 140)]
    assert d.rng.bit_generator.state == state  # a look, not a draw
    assert max(under) / min(under) > 1.1  # unevenly packed, as filled and handled
    d.level()
    assert d.packing_over(70, 85, 60) == 1.0  # raked even


def test_a_grasp_takes_grams_in_proportion_to_the_packing_under_it():
    packing, grams = [], []
    for seed in range(12):
        d = _drawer("chinese_angelica", seed)
        for x, y in ((40, 45), (40, 125), (100, 45), (100, 125)):
            packing.append(np.log(d.packing_over(x, y, 60)))
            grams.append(np.log(d.expected_grasp(x, y, 60)[0]))
    slope = np.polyfit(packing, grams, 1)[0]
    # a layer of the jaws' depth: its grams follow the density (slope 1), the heap's height and the
    # pieces under the jaws scattering about it
    assert np.corrcoef(packing, grams)[0, 1] > 0.5 and 0.6 < slope < 1.3


def test_expected_grasp_as_if_nothing_had_been_pushed_aside():
    d = _drawer("chinese_angelica", seed=6)
    assert d.expected_grasp(70, 85, 60, pushed=False) == d.expected_grasp(70, 85, 60)  # nothing pushed yet
    g = d.grasp(70, 85, 60)
    assert g.pushed > 0
    rim = (70, 85 + 45)  # the shoved pieces lie past the jaws' edge, along the opening
    assert d.expected_grasp(*rim, 40, pushed=False)[0] > d.expected_grasp(*rim, 40)[0]
