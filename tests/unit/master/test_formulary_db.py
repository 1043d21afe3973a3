import json
import shutil
import sqlite3

import pytest
import yaml

from claw_cell_node.calibration import AdaptiveWidth, model_from_dict
from master_node.formulary import DATA_DIR, Formulary, FormularyError, claw_calibration_params, normalise_name

YGJ_SPELLINGS = {
    "MAIDONG": ["Dwarf Lilyturf Tuber", "麥冬", "麦冬", "Mai Dong", "maidong", "Ophiopogonis Radix"],
    "BEISHASHEN": ["Radix Glehniae", "北沙參", "北沙参", "Bei Sha Shen", "beishashen", "Glehniae Radix"],
    "GOUQIZI": ["Barbary Wolfberry", "枸杞子", "Gou Qi Zi", "GOUQIZI", "Lycii Fructus"],
    "DANGGUI": ["Chinese Angelica", "當歸", "当归", "Dang Gui", "dang-gui", "Dāng Guī",
                "ＤＡＮＧＧＵＩ", "Angelicae Sinensis Radix"],
    "SHENGDIHUANG": ["Dried Rehmannia Root", "dried rehmannia root", "生地黃", "生地黄",
                     "Sheng Di Huang", "Rehmanniae Radix"],
    "CHUANLIANZI": ["Szechwan Chinaberry", "SzechwanChinaberry", "川楝子", "Chuan Lian Zi",
                    "Toosendan Fructus", "chuanlianzi"],
}


@pytest.mark.parametrize("code,spelling",
                         [(c, s) for c, spellings in YGJ_SPELLINGS.items() for s in spellings])
def test_lookup_by_any_alias(formulary, code, spelling):
    assert formulary.lookup(spelling).code == code


def test_unknown_name_finds_nothing_but_close_names_are_suggested(formulary):
    assert formulary.lookup("Dang Guei") is None
    assert formulary.suggest("Dang Guei")[0].code == "DANGGUI"
    assert formulary.suggest("x" * 500) == []


def test_normalise_name_keeps_chinese_and_drops_spacing():
    assert normalise_name(" 當 歸 ") == "當歸"
    assert normalise_name("Gou-Qi Zi") == "gouqizi"


def test_example_powder_cell_is_two_shelves_of_five_granules(formulary):
    gallipots = formulary.containers(form="granules")
    assert sorted((g.shelf, g.slot) for g in gallipots) == [(s, n) for s in (1, 2) for n in range(1, 6)]
    assert len({g.medicine_code for g in gallipots}) == 10
    assert {g.id for g in gallipots} == {f"shelf_{s}/slot_{n}" for s in (1, 2) for n in range(1, 6)}
    for g in gallipots:
        assert "granules" in formulary.medicine(g.medicine_code).forms
        assert g.tag and g.stock_g <= g.capacity_g


def test_example_herb_cell_holds_yi_guan_jian_with_colour_ranges(formulary):
    drawers = formulary.containers(form="raw_herbs")
    assert {d.medicine_code for d in drawers} == set(YGJ_SPELLINGS)
    for d in drawers:
        assert d.id.startswith("drawer_") and d.hsv
        for lo, hi in d.hsv:
            # Hue may wrap past 179 to 0 (a red), saturation and value may not.
            assert len(lo) == len(hi) == 3 and all(a <= b for a, b in zip(lo[1:], hi[1:]))
            assert all(0 <= h <= 179 for h in (lo[0], hi[0]))


def test_every_medicine_has_a_sourced_dose_range_and_a_toxicity(formulary):
    meds = formulary.medicines()
    assert len(meds) >= 16
    for m in meds:
        assert 0 < m.dose_min_g <= m.dose_max_g and m.dose_source
    assert formulary.medicine("CHUANLIANZI").toxicity == "有小毒"
    assert formulary.medicine("FUZI").toxicity == "有毒"
    assert formulary.medicine("BADOUSHUANG").toxicity == "有大毒"
    assert formulary.medicine("DANGGUI").toxicity == "none"


@pytest.mark.parametrize("rule_id,a,b", [
    ("18FAN-LICORICE", "GANCAO", {"GANSUI", "JINGDAJI", "HAIZAO", "YUANHUA"}),
    ("18FAN-ACONITE", "FUZI", {"BANXIA", "GUALOU", "CHUANBEIMU", "ZHEBEIMU", "BAILIAN", "BAIJI"}),
    ("18FAN-VERATRUM", "LILU", {"RENSHEN", "BEISHASHEN", "NANSHASHEN", "DANSHEN", "XUANSHEN",
                                "XIXIN", "BAISHAO", "CHISHAO"}),
    ("19WEI-CLOVE", "DINGXIANG", {"YUJIN"}),
    ("19WEI-GINSENG", "RENSHEN", {"WULINGZHI"}),
    ("19WEI-CROTON", "BADOUSHUANG", {"QIANNIUZI"}),
    ("19WEI-CINNAMON", "ROUGUI", {"CHISHIZHI"}),
])
def test_rule_groups_resolve_to_formulary_medicines(formulary, rule_id, a, b):
    rule = next(r for r in formulary.rules() if r.id == rule_id)
    assert a in formulary.rule_codes(rule.a)
    assert b <= formulary.rule_codes(rule.b)
    assert rule.source


def test_every_incompatibility_family_is_present(formulary):
    families = [r.family for r in formulary.rules()]
    assert families.count("十八反") == 3 and families.count("十九畏") == 9


def test_decrement_is_idempotent_per_dose(formulary):
    assert formulary.decrement("shelf_1/slot_1", 10.0, "RX-1/0/0/0") == pytest.approx(490.0)
    assert formulary.decrement("shelf_1/slot_1", 10.0, "RX-1/0/0/0") == pytest.approx(490.0)
    assert formulary.decrement("shelf_1/slot_1", 5.0, "RX-1/0/0/1") == pytest.approx(485.0)
    assert formulary.stock("shelf_1/slot_1") == pytest.approx(485.0)


def test_stock_never_goes_negative(formulary):
    assert formulary.decrement("drawer_1", 900.0, "RX-1/0/0/0") == 0.0
    assert formulary.stock("drawer_1") == 0.0


def test_refill_records_lot_grams_operator_and_time():
    f = Formulary(":memory:", clock=lambda: 1234.5)
    f.decrement("drawer_2", 300.0, "RX-1/1/0/0")
    old_lot = f.container("drawer_2").lot
    box = f.refill("drawer_2", 250.0, lot="LOT-42", operator="pharm-wu", expires="2099-12-31", medicine_code="BEISHASHEN")
    assert box.stock_g == pytest.approx(450.0) and box.lot == f"{old_lot}, LOT-42"
    assert f.refills("drawer_2") == [{"container": "drawer_2", "grams": 250.0, "stock_after": 450.0,
                                      "lot": "LOT-42", "expires": "2099-12-31", "operator": "pharm-wu",
                                      "time": 1234.5}]


def test_a_refill_on_top_of_stock_names_every_lot_until_the_container_is_emptied():
    f = Formulary(":memory:")
    first = f.container("drawer_2").lot
    f.decrement("drawer_2", 300.0, "RX-1/1/0/0")
    assert f.refill("drawer_2", 100.0, lot="LOT-2", operator="op", expires="2099-12-31").lot == f"{first}, LOT-2"
    assert f.refill("drawer_2", 50.0, lot="LOT-2", operator="op", expires="2099-12-31").lot == f"{first}, LOT-2"
    f.decrement("drawer_2", 1000.0, "RX-2/1/0/0")  # emptied: what it held is gone
    assert f.refill("drawer_2", 100.0, lot="LOT-3", operator="op", expires="2099-12-31").lot == "LOT-3"
    assert [r["lot"] for r in f.refills("drawer_2")] == ["LOT-2", "LOT-2", "LOT-3"]


@pytest.mark.parametrize("grams,lot,operator,code,message", [
    (10.0, "L1", "op", "GANCAO", "holds BEISHASHEN"),
    (10.0, "L1", "op", None, "capacity"),  # the drawer is full
    (-1.0, "L1", "op", None, "positive"),
    (float("nan"), "L1", "op", None, "positive"),
    (0.0, "L1", "op", None, "positive"),
    (10.0, " ", "op", None, "lot"),
    (10.0, "L1", "", None, "operator"),
    (10.0, "L1, L2", "op", None, "separates the lots"),
])
def test_refill_refusals(formulary, grams, lot, operator, code, message):
    with pytest.raises(FormularyError, match=message):
        formulary.refill("drawer_2", grams, lot, operator, "2099-12-31", medicine_code=code)
    assert formulary.stock("drawer_2") == 500.0


def test_a_stock_change_for_a_container_the_formulary_lacks_names_it(formulary):
    for change in (lambda: formulary.refill("shelf_9/slot_1", 10.0, "L1", "op", "2099-12-31"),
                   lambda: formulary.count("shelf_9/slot_1", 10.0, "op", "counted")):
        with pytest.raises(FormularyError, match="the formulary has no container 'shelf_9/slot_1'"):
            change()


def test_low_stock_lists_containers_at_or_below_threshold(formulary):
    assert formulary.low_stock() == []
    formulary.decrement("shelf_2/slot_3", 455.0, "RX-1/0/0/0")
    assert [c.id for c in formulary.low_stock()] == ["shelf_2/slot_3"]
    assert formulary.container("shelf_2/slot_3").low


def test_stock_survives_reopening_and_is_not_reseeded(tmp_path):
    path = str(tmp_path / "formulary.db")
    f = Formulary(path)
    f.decrement("drawer_5", 120.0, "RX-9/4/0/0")
    f.close()
    again = Formulary(path)
    assert again.stock("drawer_5") == pytest.approx(380.0)
    assert len(again.containers()) == 16
    again.close()


def test_claw_calibrations_are_kept_per_herb_and_method(formulary):
    assert formulary.get_claw_calibration("DANGGUI") is None
    formulary.set_claw_calibration("DANGGUI", "ours", {"method": "ours", "theta": [1, 2, 3, 4]})
    formulary.set_claw_calibration("DANGGUI", "least_squares", {"a": 4.0, "b": 30.0})
    assert formulary.get_claw_calibration("DANGGUI", "ours") == ("ours", {"method": "ours", "theta": [1, 2, 3, 4]})
    assert formulary.get_claw_calibration("DANGGUI", "least_squares") == ("least_squares", {"a": 4.0, "b": 30.0})
    assert formulary.get_claw_calibration("DANGGUI", "refinement") is None
    assert formulary.get_claw_calibration("DANGGUI")[0] == "least_squares"  # no method named: the last stored
    formulary.set_claw_calibration("DANGGUI", "ours", {"method": "ours", "theta": [5, 6, 7, 8]})
    assert formulary.get_claw_calibration("DANGGUI", "ours")[1]["theta"] == [5, 6, 7, 8]
    assert formulary.get_claw_calibration("DANGGUI")[0] == "ours"
    with pytest.raises(KeyError):
        formulary.set_claw_calibration("NOPE", "ours", {})


def test_a_claw_calibration_is_stored_only_as_a_model_the_claw_cell_can_load():
    params = claw_calibration_params("least_squares", "", [4.0, 30.0], 0.9)  # eq. 2's coefficients alone
    assert model_from_dict(params).width_for(5.0) == pytest.approx(50.0)
    ours = AdaptiveWidth().to_dict()
    assert claw_calibration_params("ours", json.dumps(ours), [], 0.0) == ours
    for method, params_json, coefficients, named in [
            ("spline", "", [4.0, 30.0], "unknown claw calibration method 'spline'"),
            ("ours", "", [4.0, 30.0], "needs its model in params_json"),
            ("least_squares", "{", [], "not JSON"),
            ("least_squares", json.dumps({"coefficients": [4.0, 30.0]}), [], "not a least_squares model"),
            ("ours", json.dumps({"method": "ours", "theta": [1, 2]}), [], "no ours model the claw cell can use")]:
        with pytest.raises(ValueError, match=named):
            claw_calibration_params(method, params_json, coefficients, 0.0)


def test_a_database_with_one_claw_calibration_per_herb_keeps_its_rows_under_their_methods(tmp_path):
    path = tmp_path / "formulary.sqlite"
    old = sqlite3.connect(path)
    old.executescript("""
        CREATE TABLE claw_calibrations (herb_code TEXT PRIMARY KEY, method TEXT NOT NULL,
                                        params TEXT NOT NULL, updated REAL NOT NULL);
        CREATE TABLE discharge_states (medicine_code TEXT PRIMARY KEY, state TEXT NOT NULL,
                                       updated REAL NOT NULL);
        INSERT INTO claw_calibrations VALUES ('DANGGUI', 'ours', '{"method": "ours", "theta": [1]}', 1.0);
        INSERT INTO claw_calibrations VALUES ('MAIDONG', '', '{"method": "refinement", "a": 4.1}', 2.0);
    """)
    old.close()
    f = Formulary(str(path))
    assert f.get_claw_calibration("DANGGUI", "ours") == ("ours", {"method": "ours", "theta": [1]})
    assert f.get_claw_calibration("MAIDONG", "refinement") == ("refinement", {"method": "refinement", "a": 4.1})
    f.set_claw_calibration("DANGGUI", "least_squares", {"a": 5.0})
    assert f.get_claw_calibration("DANGGUI", "ours") is not None
    f.close()
    tables = {r[0] for r in sqlite3.connect(path).execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert "discharge_states" not in tables


def _edited_data(tmp_path, edit):
    data = tmp_path / "data"
    shutil.copytree(DATA_DIR, data)
    doc = yaml.safe_load((data / "medicines.yaml").read_text(encoding="utf-8"))
    edit(doc["medicines"])
    (data / "medicines.yaml").write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")
    return data


def test_a_name_meaning_two_medicines_is_a_data_error(tmp_path):
    def clash(meds):
        meds[1]["aliases"].append("Mai Dong")
    with pytest.raises(FormularyError, match="means both"):
        Formulary(":memory:", data_dir=_edited_data(tmp_path, clash))


def test_a_dose_range_without_source_is_a_data_error(tmp_path):
    def unsourced(meds):
        meds[0]["dose_source"] = " "
    with pytest.raises(FormularyError, match="no source"):
        Formulary(":memory:", data_dir=_edited_data(tmp_path, unsourced))


def test_a_count_sets_the_book_to_what_the_container_holds_and_records_the_difference(tmp_path):
    path = str(tmp_path / "formulary.sqlite")
    f = Formulary(path, clock=lambda: 99.0)
    lot = f.container("drawer_2").lot
    f.decrement("drawer_2", 500.0, "RX-1/1/0/0/empty")  # a drawer the camera took for empty
    f._db.execute("ALTER TABLE stock_moves DROP COLUMN reason")  # a database from before stock counts
    f.close()
    f = Formulary(path, clock=lambda: 99.0)
    assert f.count("drawer_2", 420.0, "pharm-wu", "raked level", medicine_code="BEISHASHEN") == 0.0
    assert f.count("drawer_2", 418.5, "pharm-wu", "stock take") == pytest.approx(420.0)
    box = f.container("drawer_2")
    assert box.stock_g == pytest.approx(418.5) and box.lot == lot  # the herbs counted are those it held
    card = [(m["kind"], m["change_g"], m["stock_after"], m["lot"], m["operator"], m["time"], m["reason"])
            for m in f.stock_card("drawer_2")]
    assert card == [("dispense", -500.0, 0.0, lot, "", 99.0, ""),
                    ("count", 420.0, 420.0, lot, "pharm-wu", 99.0, "raked level"),
                    ("count", pytest.approx(-1.5), 418.5, lot, "pharm-wu", 99.0, "stock take")]
    assert f.refills("drawer_2") == []
    f.close()


@pytest.mark.parametrize("grams,operator,reason,code,message", [
    (10.0, "op", "stock take", "GANCAO", "holds BEISHASHEN"),
    (-1.0, "op", "stock take", None, "it holds 0 to 500 g"),
    (501.0, "op", "stock take", None, "it holds 0 to 500 g"),
    (float("nan"), "op", "stock take", None, "it holds 0 to 500 g"),
    (10.0, " ", "stock take", None, "needs an operator"),
    (10.0, "op", "", None, "needs a reason"),
])
def test_count_refusals_leave_the_book(formulary, grams, operator, reason, code, message):
    with pytest.raises(FormularyError, match=message):
        formulary.count("drawer_2", grams, operator, reason, medicine_code=code)
    assert formulary.stock("drawer_2") == 500.0


def test_a_stock_card_lists_every_move_with_its_sign_and_the_stock_after():
    f = Formulary(":memory:", clock=lambda: 5.0)
    box = "shelf_1/slot_1"
    f.decrement(box, 120.0, "RX-1/0/0/0")
    f.refill(box, 100.0, "L-2", "op_wu", "2099-01-31")
    f.refill(box, 400.0, "L-3", "op_wu", "2099-02-28", emptied=True)
    f.count(box, 395.0, "op_wu", "spilt while refilling")
    card = f.stock_card(box)
    assert [(m["kind"], m["change_g"], m["stock_after"]) for m in card] == [
        ("dispense", -120.0, 380.0), ("refill", 100.0, 480.0), ("discard", -480.0, 0.0), ("refill", 400.0, 400.0),
        ("count", -5.0, 395.0)]
    assert card[0]["dose_id"] == "RX-1/0/0/0" and card[3]["lot"] == "L-3"
    assert card[4]["reason"] == "spilt while refilling"
    assert f.stock_card(box, last=2) == card[-2:]
    assert f.stock_card("shelf_1/slot_2") == []
    with pytest.raises(KeyError):
        f.stock_card("shelf_9/slot_9")
