import dataclasses
import math
import shutil
from types import SimpleNamespace

import pytest
import yaml

from dispense_common.ledger import Ledger
from master_node import safety
from master_node.formulary import DATA_DIR, Formulary, FormularyError
from master_node.validation import Prescription, validate
from tests.unit.master.rx_samples import YI_GUAN_JIAN, rx, yi_guan_jian


def codes(result):
    return [p.code for p in result.problems]


def only(result, code):
    """The one problem with this code; fails if there is none or several."""
    found = [p for p in result.problems if p.code == code]
    assert len(found) == 1, result.problems
    return found[0]


# --- accepted prescriptions --------------------------------------------------------------

def test_yi_guan_jian_is_accepted_with_grams_per_packet(formulary):
    result = validate(yi_guan_jian(), formulary)
    assert result.accepted, getattr(result, "problems", None)
    grams = [i.grams_per_dose for i in result.items]
    assert grams == pytest.approx([a * 3.125 for _, a in YI_GUAN_JIAN])
    assert [i.total_g for i in result.items] == pytest.approx([a * 3.125 * 5 for _, a in YI_GUAN_JIAN])
    assert result.total_g == pytest.approx(21.5 * 3.125 * 5)
    assert [i.container.id for i in result.items] == [f"drawer_{n}" for n in range(1, 7)]
    # 生地黃 7 mace = 21.9 g is above the ChP 10-15 g but below the hard maximum: a warning.
    assert any("Dried Rehmannia Root" in w and "usual" in w for w in result.warnings)
    assert any("有小毒" in w for w in result.warnings)


def test_traditional_units_weigh_the_jin_of_the_pharmacys_policy(tmp_path):
    """A Hong Kong pharmacy's mace is a tenth of its tael, 37.80 g: the herb paper's 3.125 g would
    give every traditional-unit item 17 % short."""
    data = tmp_path / "data"
    shutil.copytree(DATA_DIR, data)
    policy = yaml.safe_load((data / "policy.yaml").read_text(encoding="utf-8"))
    policy["units"]["jin_g"] = 604.78982
    (data / "policy.yaml").write_text(yaml.safe_dump(policy, allow_unicode=True), encoding="utf-8")
    formulary = Formulary(":memory:", data_dir=data)
    try:
        result = validate(rx([("麥冬", 3, "mace"), ("當歸", 0.25, "tael"), ("枸杞子", 2, "g")]), formulary)
        assert [i.grams_per_dose for i in result.items] == pytest.approx([3 * 3.7799364, 9.449841, 2.0])
        policy["units"]["jin_g"] = 60.48  # a slip of the decimal point
        (data / "policy.yaml").write_text(yaml.safe_dump(policy, allow_unicode=True), encoding="utf-8")
        with pytest.raises(FormularyError, match="a jin of 60.48 g"):
            Formulary(":memory:", data_dir=data)
    finally:
        formulary.close()


@pytest.mark.parametrize("section, key, value, named", [
    ("granules", "ratio_default", 0, "granule_ratio_default"),
    ("granules", "doses_per_day", 0, "granule_doses_per_day"),
    ("limits", "max_doses", -1, "max_doses"),
    ("limits", "min_amount_g", 1e6, "min_amount_g"),
])
def test_a_policy_that_would_break_the_limits_is_refused_by_name(tmp_path, section, key, value, named):
    """The per-dose limits divide by the granule ratio and the doses a day: a zero there would
    fail every prescription's validation instead of the formulary's loading."""
    data = tmp_path / "data"
    shutil.copytree(DATA_DIR, data)
    policy = yaml.safe_load((data / "policy.yaml").read_text(encoding="utf-8"))
    policy[section][key] = value
    (data / "policy.yaml").write_text(yaml.safe_dump(policy, allow_unicode=True), encoding="utf-8")
    with pytest.raises(FormularyError, match=named):
        Formulary(":memory:", data_dir=data)


def test_ros_message_like_object_is_accepted(formulary):
    msg = SimpleNamespace(
        id="RX-ROS", prescriber="Dr Lin", source="operator", patient="p1", formula="Yi Guan Jian",
        kind="raw_herbs", doses=0, notes="", overrides=[], signer="", signature="",
        items=[SimpleNamespace(medicine="當歸", amount=3.0, unit="錢", note="")])
    result = validate(msg, formulary)
    assert result.accepted
    assert result.doses == 1  # 0 means 1
    assert result.items[0].total_g == pytest.approx(9.375)


def test_granules_total_is_amount_times_doses(formulary):
    result = validate(rx([("當歸", 1.0, "g"), ("甘草", 0.5, "g")], kind="granules", doses=9), formulary)
    assert result.accepted
    assert [i.total_g for i in result.items] == pytest.approx([9.0, 4.5])
    assert [i.container.id for i in result.items] == ["shelf_1/slot_1", "shelf_1/slot_4"]


def test_a_weighing_within_the_tolerance_of_nothing_is_refused(formulary):
    tolerance = {"granules": 0.2, "raw_herbs": 2.0}
    # 0.05 g x 3 doses = 0.15 g into the bowl: an empty spoon would pass at +-0.2 g.
    small = validate(rx([("當歸", 0.05, "g"), ("甘草", 0.5, "g")], kind="granules", doses=3), formulary,
                     tolerance_g=tolerance)
    problem = only(small, safety.ABSURD_AMOUNT)
    assert problem.item == "當歸" and "0.15 g in all" in problem.reason and "±0.2 g" in problem.reason
    herbs = validate(rx([("Szechwan Chinaberry", 0.5, "mace")]), formulary, tolerance_g=tolerance)
    assert "1.562 g per packet" in only(herbs, safety.ABSURD_AMOUNT).reason
    # The same amounts over more doses, or Yi Guan Jian itself, weigh more than their tolerance.
    assert validate(rx([("當歸", 0.05, "g")], kind="granules", doses=5), formulary, tolerance_g=tolerance).accepted
    assert validate(yi_guan_jian(), formulary, tolerance_g=tolerance).accepted


# --- malformed ---------------------------------------------------------------------------

@pytest.mark.parametrize("change,words", [
    ({"id": ""}, "id is empty"),
    ({"id": "   "}, "id is empty"),
    ({"id": "RX/1"}, "without '/'"),
    ({"id": 17}, "'id' must be text"),
    ({"kind": "tea"}, "kind 'tea'"),
    ({"items": []}, "no items"),
    ({"items": "當歸 3 錢"}, "items must be a list"),
    ({"doses": -1}, "doses -1"),
    ({"doses": 61}, "doses 61"),
    ({"doses": 2.5}, "whole number"),
    ({"doses": True}, "whole number"),
    ({"overrides": ["18FAN-LICORICE:Dr Chen"]}, "RULE_ID:pharmacist:reason"),
    ({"overrides": "18FAN-LICORICE:a:b"}, "overrides must be a list"),
])
def test_malformed_header_is_rejected(formulary, change, words):
    result = validate({**yi_guan_jian(), **change}, formulary)
    assert not result.accepted
    assert result.code == safety.MALFORMED
    assert words in result.reason


@pytest.mark.parametrize("raw", [None, 3, "RX-1", [], {}, {"id": "RX-1"}, b"\x00"])
def test_garbage_is_rejected_as_malformed(formulary, raw):
    result = validate(raw, formulary)
    assert not result.accepted and result.code == safety.MALFORMED


def test_missing_field_is_named(formulary):
    bad = yi_guan_jian()
    del bad["kind"]
    result = validate(bad, formulary)
    assert result.code == safety.MALFORMED and "'kind'" in result.reason
    assert result.prescription_id == "RX-1"


@pytest.mark.parametrize("item,words", [
    ({"medicine": "當歸", "amount": "three", "unit": "g"}, 'item 1 "當歸": amount must be a number'),
    ({"medicine": "當歸", "amount": None, "unit": "g"}, "amount must be a number"),
    ({"medicine": 42, "amount": 3, "unit": "g"}, "item 1: medicine must be text"),
    ({"medicine": "當歸", "amount": 3}, "'unit' is missing"),
    ({"medicine": "當\ud800歸", "amount": 3, "unit": "g"}, "not valid Unicode"),
])
def test_malformed_item_is_named(formulary, item, words):
    result = validate({**yi_guan_jian(), "items": [item]}, formulary)
    assert result.code == safety.MALFORMED and words in result.reason
    if "amount" in words or "unit" in words:
        assert result.problems[0].item == item["medicine"]  # the item, not only its text


def test_each_rejection_gives_its_own_cause_and_item(formulary):
    def problem(item):
        result = validate({**yi_guan_jian(), "items": [item]}, formulary)
        assert not result.accepted and len(result.problems) == 1, result.problems
        return result.problems[0]
    text = problem("當歸 3 錢")  # an item written as one string
    assert text.code == safety.MALFORMED and "must be a mapping" in text.reason and "'medicine'" not in text.reason
    huge = problem({"medicine": "當歸", "amount": 1e308, "unit": "jin"})  # overflows to inf in grams
    assert huge.code == safety.ABSURD_AMOUNT and "too large" in huge.reason and huge.item == "當歸"
    unknown = problem({"medicine": "Unobtainium", "amount": 0.1, "unit": "g"})  # also within the tolerance
    assert unknown.code == safety.UNKNOWN_MEDICINE and unknown.item == "Unobtainium"
    long_unit = problem({"medicine": "當歸", "amount": 3, "unit": "x" * 100_000})
    assert long_unit.code == safety.UNKNOWN_UNIT and len(long_unit.reason) < 2000


def test_empty_medicine_is_malformed(formulary):
    result = validate(rx([("  ", 3, "g")]), formulary)
    assert result.code == safety.MALFORMED and "item 1" in result.reason


# --- duplicates --------------------------------------------------------------------------

def test_duplicate_prescription_id_known_to_the_ledger(formulary):
    ledger = Ledger(":memory:")
    ledger.add_prescription("RX-1", yi_guan_jian())
    result = validate(yi_guan_jian(), formulary, is_known=ledger.knows)
    assert result.code == safety.DUPLICATE_PRESCRIPTION and "RX-1" in result.reason
    assert validate(yi_guan_jian(rx_id="RX-2"), formulary, is_known=ledger.knows).accepted


def test_duplicate_item_names_both_lines(formulary):
    result = validate(rx([("當歸", 3, "mace"), ("甘草", 2, "g"), ("Chinese Angelica", 1, "mace")],
                         kind="granules"), formulary)
    problem = only(result, safety.DUPLICATE_ITEM)
    assert 'item 1 "當歸"' in problem.reason and 'item 3 "Chinese Angelica"' in problem.reason


# --- items -------------------------------------------------------------------------------

def test_unknown_medicine_suggests_close_names(formulary):
    result = validate(rx([("Dang Guei", 3, "mace"), ("麥冬", 3, "mace")]), formulary)
    problem = only(result, safety.UNKNOWN_MEDICINE)
    assert problem.item == "Dang Guei"
    assert 'item 1 "Dang Guei"' in problem.reason and "當歸 Chinese Angelica" in problem.reason


def test_unknown_unit_names_item_and_unit(formulary):
    result = validate(rx([("麥冬", 3, "mace"), ("當歸", 3, "ounce")]), formulary)
    problem = only(result, safety.UNKNOWN_UNIT)
    assert 'item 2 "當歸"' in problem.reason and "'ounce'" in problem.reason
    assert "mace" in problem.reason  # lists what is accepted


@pytest.mark.parametrize("amount", [0.0, -3.0, math.nan, math.inf, -math.inf])
def test_non_positive_or_non_finite_amount(formulary, amount):
    result = validate(rx([("當歸", amount, "mace")]), formulary)
    problem = only(result, safety.BAD_AMOUNT)
    assert 'item 1 "當歸"' in problem.reason


@pytest.mark.parametrize("amount,unit", [(2.0, "kg"), (5000.0, "g"), (0.001, "g"), (0.1, "li")])
def test_absurd_amount(formulary, amount, unit):
    result = validate(rx([("當歸", amount, unit)]), formulary)
    assert 'item 1 "當歸"' in only(result, safety.ABSURD_AMOUNT).reason


def test_medicine_not_stocked_in_this_form(formulary):
    # 海藻 is a granule on the powder cell; the herb cell has no drawer of it.
    result = validate(rx([("麥冬", 3, "mace"), ("Seaweed", 3, "mace")]), formulary)
    problem = only(result, safety.NOT_AVAILABLE)
    assert 'item 2 "Seaweed"' in problem.reason and "raw herbs" in problem.reason
    assert "no drawer" in problem.reason and "the powder cell stocks it as granules" in problem.reason


def test_medicine_not_supplied_in_this_form_says_which_it_is(formulary):
    result = validate(rx([("瓜蔞", 1, "g")], kind="granules"), formulary)
    problem = only(result, safety.NOT_AVAILABLE)
    assert "not supplied as granules" in problem.reason


def test_not_enough_stock_names_container_needed_and_available(formulary):
    # 7 mace x 8 packets = 175 g; drawer_5 holds 100 g.
    formulary.decrement("drawer_5", 400.0, "RX-0/0/0/0")
    result = validate(rx([("生地黃", 7, "mace")], doses=8), formulary)
    problem = only(result, safety.INSUFFICIENT_STOCK)
    assert "drawer_5" in problem.reason and "175" in problem.reason and "100 g" in problem.reason
    assert "生地黃" in problem.reason


def test_stock_promised_to_queued_doses_is_not_available(formulary):
    prescription = rx([("生地黃", 7, "mace")], doses=8)  # 175 g of the drawer's 500 g
    assert validate(prescription, formulary).accepted
    result = validate(prescription, formulary, reserved={"drawer_5": 400.0})
    problem = only(result, safety.INSUFFICIENT_STOCK)
    assert "400 g is promised" in problem.reason


def test_more_raw_herb_doses_than_the_turntable_holds_are_refused_naming_its_holders(formulary):
    """One packet per dose: a ninth would be poured into a holder already filled."""
    assert formulary.packets("herb") == 8 and formulary.packets("powder") is None
    assert validate(rx([("生地黃", 1, "mace")], doses=8), formulary).accepted
    problem = only(validate(rx([("生地黃", 1, "mace")], doses=9), formulary), safety.TOO_MANY_PACKETS)
    assert "9 doses as raw herbs" in problem.reason and "its turntable holds 8" in problem.reason
    assert validate(rx([("當歸", 1.0, "g")], kind="granules", doses=9), formulary).accepted  # one bowl


def test_stock_split_over_two_gallipots_is_refused_saying_no_one_holds_it_all(tmp_path):
    # Each medicine is weighed from one container: 50 g free in each of two is not 90 g.
    import shutil
    from master_node.formulary import DATA_DIR, Formulary
    data = tmp_path / "data"
    shutil.copytree(DATA_DIR, data)
    layout = data / "powder_cell.yaml"
    layout.write_text(layout.read_text() + "  - {shelf: 2, slot: 6, medicine: DANGGUI, tag: GP-S2-6, "
                      "capacity_g: 500, stock_g: 500, low_threshold_g: 50, lot: L2}\n")
    two = Formulary(data_dir=data)
    reserved = {box.id: box.stock_g - 50.0 for box in two.containers("DANGGUI", "granules")}
    assert len(reserved) == 2
    result = validate(rx([("當歸", 1.5, "g")], kind="granules", doses=60), two, reserved=reserved)
    problem = only(result, safety.INSUFFICIENT_STOCK)
    assert "the most of the 2 containers holding it, and no one of them holds it all" in problem.reason


# --- dose limits ---------------------------------------------------------------------------

def test_dose_above_hard_maximum_per_packet(formulary):
    # Non-toxic: twice the ChP upper bound (生地黃 15 g -> 30 g).
    assert validate(rx([("生地黃", 30, "g")]), formulary).accepted
    result = validate(rx([("生地黃", 31, "g")]), formulary)
    problem = only(result, safety.ABOVE_HARD_MAX)
    assert 'item 1 "生地黃"' in problem.reason and "30 g" in problem.reason


def test_toxic_herb_hard_maximum_is_the_pharmacopoeia_upper_bound(formulary):
    # 川楝子 有小毒, ChP 5-10 g: 10 g is allowed, 10.5 g is not.
    assert validate(rx([("川楝子", 10, "g")]), formulary).accepted
    result = validate(rx([("川楝子", 10.5, "g")]), formulary)
    problem = only(result, safety.ABOVE_HARD_MAX)
    assert "toxic" in problem.reason and problem.item == "川楝子"


def test_granule_limits_follow_concentration_and_doses_per_day(formulary):
    # 當歸 ChP 6-12 g/day raw; granules 5:1 and 3 doses a day: usual 0.8 g, hard 1.6 g per dose.
    ok = validate(rx([("當歸", 1.6, "g")], kind="granules", doses=3), formulary)
    assert ok.accepted and any("usual 0.8 g" in w for w in ok.warnings)
    result = validate(rx([("當歸", 1.7, "g")], kind="granules", doses=3), formulary)
    assert "1.6 g" in only(result, safety.ABOVE_HARD_MAX).reason


def test_hard_maximum_cannot_be_overridden(formulary):
    result = validate(rx([("生地黃", 31, "g")], overrides=["ABOVE_HARD_MAX:pharm-wu:asked"]), formulary)
    assert codes(result) == [safety.ABOVE_HARD_MAX]


def test_dose_total_above_limit(formulary):
    formulary.policy = dataclasses.replace(
        formulary.policy, max_dose_total_g={"granules": 30.0, "raw_herbs": 60.0})
    result = validate(yi_guan_jian(), formulary)  # 67.2 g per packet
    assert "67.19 g" in only(result, safety.DOSE_TOTAL_TOO_LARGE).reason


def test_order_total_above_limit(formulary):
    items = [(m, 1.5, "g") for m in ("麥冬", "北沙參", "枸杞子", "當歸")]
    items += [("生地黃", 2.0, "g"), ("川楝子", 0.6, "g")]  # 8.6 g per dose
    assert validate(rx(items, kind="granules", doses=50), formulary).accepted  # 430 g
    result = validate(rx(items, kind="granules", doses=60), formulary)  # 516 g
    assert "516 g" in only(result, safety.ORDER_TOTAL_TOO_LARGE).reason


# --- toxic medicines -------------------------------------------------------------------------

def test_highly_toxic_medicine_needs_an_override(make_formulary):
    f = make_formulary({"drawer_7": "BADOUSHUANG"})
    prescription = rx([("巴豆霜", 0.2, "g")])
    problem = only(validate(prescription, f), safety.TOXIC_MAJOR)
    assert "巴豆霜" in problem.reason and "有大毒" in problem.reason and problem.rule == "TOXIC_MAJOR"
    result = validate({**prescription, "overrides": ["TOXIC_MAJOR:pharm-wu:hospital protocol 7"]}, f)
    assert result.accepted
    assert [o.pharmacist for o in result.overrides_used] == ["pharm-wu"]
    assert any("pharm-wu" in w for w in result.warnings)


def test_two_toxic_medicines_need_an_override(make_formulary):
    f = make_formulary({"drawer_7": "ZHICHUANWU", "drawer_8": "GANSUI"})
    prescription = rx([("製川烏", 2, "g"), ("甘遂", 1, "g")])
    problem = only(validate(prescription, f), safety.TOXIC_COMBINATION)
    assert "製川烏" in problem.reason and "甘遂" in problem.reason
    assert validate({**prescription, "overrides": ["TOXIC_COMBINATION:pharm-wu:ok"]}, f).accepted


def test_slightly_toxic_medicines_combine_freely(formulary):
    result = validate(rx([("川楝子", 0.5, "g"), ("附子", 1, "g")], kind="granules", doses=3), formulary)
    assert result.accepted


# --- incompatibilities -------------------------------------------------------------------------

def test_eighteen_incompatibilities_licorice_and_seaweed(formulary):
    prescription = rx([("甘草", 1, "g"), ("當歸", 1, "g"), ("Seaweed", 1, "g")], kind="granules", doses=3)
    problem = only(validate(prescription, formulary), safety.RULE_18_FAN)
    assert problem.rule == "18FAN-LICORICE"
    assert 'item 1 "甘草"' in problem.reason and 'item 3 "Seaweed"' in problem.reason
    assert "十八反" in problem.reason


def test_eighteen_incompatibilities_aconite_and_pinellia(formulary):
    prescription = rx([("Ban Xia", 0.5, "g"), ("附子", 0.5, "g")], kind="granules", doses=3)
    result = validate(prescription, formulary)
    problem = only(result, safety.RULE_18_FAN)
    assert problem.rule == "18FAN-ACONITE" and "附子" in problem.reason and "Ban Xia" in problem.reason


def test_eighteen_incompatibilities_veratrum_and_radix_glehniae(formulary):
    result = validate(rx([("Radix Glehniae", 3, "mace"), ("藜蘆", 0.3, "g")]), formulary)
    problem = only(result, safety.RULE_18_FAN)
    assert problem.rule == "18FAN-VERATRUM" and "Radix Glehniae" in problem.reason
    assert "藜蘆" in problem.reason


def test_nineteen_fears_clove_and_curcuma(make_formulary):
    f = make_formulary({"drawer_7": "DINGXIANG", "drawer_8": "YUJIN"})
    prescription = rx([("Clove", 2, "g"), ("鬱金", 5, "g")])
    problem = only(validate(prescription, f), safety.RULE_19_WEI)
    assert problem.rule == "19WEI-CLOVE" and "Clove" in problem.reason and "鬱金" in problem.reason
    result = validate({**prescription, "overrides": ["19WEI-CLOVE:pharm-wu:classical formula"]}, f)
    assert result.accepted and result.overrides_used[0].rule_id == "19WEI-CLOVE"


def test_override_of_another_rule_does_not_lift_this_one(formulary):
    prescription = rx([("甘草", 1, "g"), ("海藻", 1, "g")], kind="granules", doses=3,
                      overrides=["18FAN-ACONITE:pharm-wu:wrong rule"])
    result = validate(prescription, formulary)
    assert codes(result) == [safety.RULE_18_FAN]
    assert any("matches no rule" in w for w in result.warnings)


def test_override_lifts_the_named_rule(formulary):
    prescription = rx([("甘草", 1, "g"), ("海藻", 1, "g")], kind="granules", doses=3,
                      overrides=["18FAN-LICORICE: pharm-wu : 海藻玉壺湯 tradition: on purpose"])
    result = validate(prescription, formulary)
    assert result.accepted
    used = result.overrides_used[0]
    assert (used.rule_id, used.pharmacist, used.reason) == (
        "18FAN-LICORICE", "pharm-wu", "海藻玉壺湯 tradition: on purpose")


def test_every_problem_is_reported_not_only_the_first(formulary):
    prescription = rx([("甘草", 1, "g"), ("海藻", 1, "g"), ("Dang Guei", 1, "g"), ("當歸", 9, "g")],
                      kind="granules", doses=3)
    result = validate(prescription, formulary)
    assert set(codes(result)) == {safety.RULE_18_FAN, safety.UNKNOWN_MEDICINE, safety.ABOVE_HARD_MAX}


def test_prescription_round_trips_through_to_dict():
    p = Prescription.from_mapping(yi_guan_jian(overrides=["A:b:c"]))
    assert Prescription.from_mapping(p.to_dict()) == p
    assert Prescription.from_mapping(p) == p
