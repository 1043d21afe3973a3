"""What a device node's diagnostics say of its containers' stock (from the master's /inventory)."""
from dispense_msgs.msg import InventoryItem
from claw_cell_node.node import drawer_prefix
from dispense_tools.device_node import low_stock


def item(container, grams, low):
    return InventoryItem(container=container, grams=grams, low_threshold_g=50.0, low=low)


def test_only_this_devices_low_containers_are_named():
    items = [item("shelf_1/slot_1", 412.5, False), item("shelf_1/slot_2", 31.0, True),
             item("shelf_12/slot_1", 3.0, True), item("shelf_2/slot_2", 10.0, True),
             item("drawer_1", 90.0, True)]
    assert low_stock(items, "shelf_1/") == ["shelf_1/slot_2 (31.0 g)"]
    assert low_stock(items, "drawer_") == ["drawer_1 (90.0 g)"]
    assert low_stock(items[:1], "shelf_1/") == []


def test_a_second_herb_cell_names_its_own_drawers():
    # The formulary prefixes a further cell's drawers with its namespace (herb_2/drawer_1), and
    # the claw cell of that cell runs at /herb_2/claw_cell.
    items = [item("drawer_1", 90.0, True), item("herb_2/drawer_1", 40.0, True), item("herb_2/drawer_2", 400.0, False)]
    assert low_stock(items, drawer_prefix("/claw_cell")) == ["drawer_1 (90.0 g)"]
    assert low_stock(items, drawer_prefix("/herb_2/claw_cell")) == ["herb_2/drawer_1 (40.0 g)"]
