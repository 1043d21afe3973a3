"""Where the HIS intake files an order and its outcome (dispense_tools.his_intake._free_name):
never over a file filed before, the order's own name or its outcome's. Before, an order named
x.outcome.json filed first had its contents overwritten by the outcome of a later x.json."""
from dispense_tools.his_intake import _free_name, outcome_path


def file_order(folder, name):
    target = _free_name(folder, name)
    target.write_text("order " + name)
    outcome_path(target).write_text("outcome of " + name)
    return target


def test_an_order_named_like_an_outcome_is_not_overwritten(tmp_path):
    first = file_order(tmp_path, "x.outcome.json")
    second = file_order(tmp_path, "x.json")
    assert first.read_text() == "order x.outcome.json"
    assert second.name == "x-1.json" and outcome_path(second).read_text() == "outcome of x.json"


def test_a_name_filed_before_gets_a_number(tmp_path):
    assert [file_order(tmp_path, "order.json").name for _ in range(3)] == ["order.json", "order-1.json", "order-2.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "order-1.json", "order-1.outcome.json", "order-2.json", "order-2.outcome.json",
        "order.json", "order.outcome.json"]
