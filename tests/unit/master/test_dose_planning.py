import pytest

from master_node.planning import PlanConfig, plan, spoonfuls
from master_node.validation import validate
from tests.unit.master.rx_samples import YI_GUAN_JIAN, rx, yi_guan_jian


def accepted(prescription, formulary):
    result = validate(prescription, formulary)
    assert result.accepted, getattr(result, "problems", None)
    return result


@pytest.mark.parametrize("total,capacity,parts", [
    (21.0, 21.0, [21.0]),
    (21.01, 21.0, [10.505, 10.505]),
    (45.0, 21.0, [15.0, 15.0, 15.0]),
    (3.0, 21.0, [3.0]),
])
def test_spoonfuls_are_equal_parts_no_larger_than_the_spoon(total, capacity, parts):
    assert spoonfuls(total, capacity) == pytest.approx(parts)


def test_granules_split_into_spoonfuls_with_stable_dose_ids(formulary):
    # 當歸 1.5 g x 30 doses = 45 g: three 15 g spoonfuls.
    p = plan(accepted(rx([("當歸", 1.5, "g")], kind="granules", doses=30, rx_id="RX-7"), formulary))
    assert [(g.dose_id, g.target_g) for g in p.goals] == [
        ("RX-7/0/0/0", pytest.approx(15.0)), ("RX-7/0/0/1", pytest.approx(15.0)),
        ("RX-7/0/0/2", pytest.approx(15.0))]
    assert all(g.tolerance_g == 0.2 and g.container == "shelf_1/slot_1" for g in p.goals)
    assert p.total_g == pytest.approx(45.0)


def test_granule_totals_per_medicine_are_amount_times_doses(formulary):
    items = [("甘草", 1.0, "g"), ("當歸", 1.5, "g"), ("生地黃", 2.0, "g"), ("枸杞子", 0.4, "錢")]
    p = plan(accepted(rx(items, kind="granules", doses=9), formulary))
    per_item = {}
    for g in p.goals:
        per_item[g.item_index] = per_item.get(g.item_index, 0.0) + g.target_g
    assert per_item == pytest.approx({0: 9.0, 1: 13.5, 2: 18.0, 3: 0.4 * 3.125 * 9})
    assert all(g.target_g <= 21.0 for g in p.goals)


def test_one_queue_per_shelf_in_slot_order(formulary):
    # shelf 2: 生地黃 slot 1, 枸杞子 slot 2; shelf 1: 當歸 slot 1, 甘草 slot 4.
    items = [("枸杞子", 1.0, "g"), ("甘草", 1.0, "g"), ("生地黃", 1.0, "g"), ("當歸", 1.0, "g")]
    p = plan(accepted(rx(items, kind="granules", doses=9), formulary))
    assert list(p.queues) == ["shelf_1", "shelf_2"]
    assert [g.container for g in p.queues["shelf_1"]] == ["shelf_1/slot_1", "shelf_1/slot_4"]
    assert [g.container for g in p.queues["shelf_2"]] == ["shelf_2/slot_1", "shelf_2/slot_2"]
    assert all(g.shelf == 2 and g.queue == "shelf_2" for g in p.queues["shelf_2"])
    assert [g.expected_tag for g in p.queues["shelf_1"]] == ["GP-S1-1", "GP-S1-4"]


def test_configured_tolerance_and_spoon(formulary):
    config = PlanConfig(spoon_capacity_g=5.0, granule_tolerance_g=0.1)
    p = plan(accepted(rx([("當歸", 1.5, "g")], kind="granules", doses=10), formulary), config)
    assert [g.target_g for g in p.goals] == pytest.approx([5.0, 5.0, 5.0])
    assert {g.tolerance_g for g in p.goals} == {0.1}


def test_raw_herbs_are_herb_major_with_first_and_last_packet_flags(formulary):
    p = plan(accepted(yi_guan_jian(doses=5, rx_id="YGJ"), formulary))
    assert list(p.queues) == ["claw_cell"]
    goals = p.goals
    assert len(goals) == 30  # herb paper Table 4: 6 herbs x 5 packets
    assert [g.item_index for g in goals] == [i for i in range(6) for _ in range(5)]
    assert [g.packet_index for g in goals] == list(range(5)) * 6
    assert [g.first_packet for g in goals] == [True, False, False, False, False] * 6
    assert [g.last_packet for g in goals] == [False, False, False, False, True] * 6
    assert goals[0].dose_id == "YGJ/0/0/0" and goals[-1].dose_id == "YGJ/5/4/0"
    assert [g.target_g for g in goals[::5]] == pytest.approx([a * 3.125 for _, a in YI_GUAN_JIAN])
    assert {g.tolerance_g for g in goals} == {2.0}
    assert [g.container for g in goals[::5]] == [f"drawer_{n}" for n in range(1, 7)]


def test_single_packet_is_both_first_and_last(formulary):
    p = plan(accepted(rx([("當歸", 3, "mace")], doses=1), formulary))
    assert [(g.first_packet, g.last_packet) for g in p.goals] == [(True, True)]


def test_planning_twice_gives_the_same_goals(formulary):
    result = accepted(yi_guan_jian(), formulary)
    assert plan(result).goals == plan(result).goals
    ids = [g.dose_id for g in plan(result).goals]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("field", ["spoon_capacity_g", "granule_tolerance_g", "herb_threshold_g"])
@pytest.mark.parametrize("value", [0.0, -5.0, float("nan")])
def test_a_plan_config_that_could_not_plan_is_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        PlanConfig(**{field: value})
