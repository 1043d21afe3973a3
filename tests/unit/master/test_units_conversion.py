import pytest

from dispense_common.units import UnknownUnit, accepted_units, canonical_unit, to_grams
from tests.unit.master.rx_samples import YI_GUAN_JIAN


@pytest.mark.parametrize("unit,grams", [
    ("mace", 3.125), ("qian", 3.125), ("錢", 3.125), ("钱", 3.125),
    ("fen", 0.3125), ("分", 0.3125), ("candareen", 0.3125),
    ("li", 0.03125), ("厘", 0.03125), ("釐", 0.03125),
    ("liang", 31.25), ("兩", 31.25), ("两", 31.25), ("tael", 31.25),
    ("jin", 500.0), ("斤", 500.0), ("catty", 500.0),
    ("g", 1.0), ("gram", 1.0), ("grams", 1.0), ("mg", 0.001), ("kg", 1000.0),
])
def test_one_unit_in_grams(unit, grams):
    assert to_grams(1, unit) == pytest.approx(grams)


@pytest.mark.parametrize("spelling", ["Mace", " MACE ", "ma ce", "ｍａｃｅ", "Qian", " 錢 "])
def test_case_width_and_space_insensitive(spelling):
    assert canonical_unit(spelling) == "qian"


def test_traditional_units_nest_as_the_16_liang_jin():
    assert to_grams(16, "liang") == pytest.approx(to_grams(1, "jin"))
    assert to_grams(10, "qian") == pytest.approx(to_grams(1, "liang"))
    assert to_grams(10, "fen") == pytest.approx(to_grams(1, "qian"))
    assert to_grams(10, "li") == pytest.approx(to_grams(1, "fen"))


def test_a_traditional_unit_is_its_part_of_the_jin_given():
    # Hong Kong (Weights and Measures Ordinance, Cap. 68): 1 catty = 604.78982 g, 1 tael = 37.80 g.
    assert to_grams(1, "tael", jin_g=604.78982) == pytest.approx(37.7993638)
    assert to_grams(1, "mace", jin_g=604.78982) == pytest.approx(3.77993638)
    assert to_grams(1, "錢", jin_g=600.0) == pytest.approx(3.75)  # Taiwan
    assert to_grams(2, "g", jin_g=600.0) == 2.0  # metric units do not move


def test_yi_guan_jian_packet_weight():
    # Herb paper Table 2: 21.5 mace per packet at 3.125 g per mace.
    assert sum(to_grams(a, "mace") for _, a in YI_GUAN_JIAN) == pytest.approx(67.1875)


@pytest.mark.parametrize("unit", ["ounce", "", "gg", "兩兩", None, 3])
def test_unknown_unit_names_it_and_lists_the_accepted(unit):
    with pytest.raises(UnknownUnit) as err:
        to_grams(1, unit)
    assert repr(unit) in str(err.value)
    assert "mace" in str(err.value) and "斤" in str(err.value)
    assert err.value.unit == unit


def test_accepted_units_all_resolve():
    assert {canonical_unit(u) for u in accepted_units()} == {
        "g", "mg", "kg", "jin", "liang", "qian", "fen", "li"}
