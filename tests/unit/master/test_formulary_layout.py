"""The cell files against the formulary database at every start, and deliberate changes."""
import shutil
import sqlite3

import pytest
import yaml

from master_node.formulary import DATA_DIR, Formulary, FormularyError


@pytest.fixture
def data(tmp_path):
    data = tmp_path / "data"
    shutil.copytree(DATA_DIR, data)
    return data


@pytest.fixture
def db(tmp_path):
    return str(tmp_path / "formulary.sqlite")


def edit_cell(data, edit, name="powder_cell.yaml"):
    path = data / name
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    edit(doc)
    path.write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")


def gallipot(doc, shelf, slot):
    return next(g for g in doc["gallipots"] if (g["shelf"], g["slot"]) == (shelf, slot))


def start(db, data, **kwargs):
    f = Formulary(db, data_dir=data, **kwargs)
    f.close()


def test_stock_lots_and_refills_are_the_databases_not_the_files(db, data):
    f = Formulary(db, data_dir=data)
    f.decrement("shelf_1/slot_1", 123.0, "RX-1/0/0/0")
    f.refill("shelf_1/slot_1", 100.0, "LOT-B", "tech-7", "2099-12-31")
    f.close()

    def restock(doc):
        gallipot(doc, 1, 1).update(stock_g=10, lot="OTHER", low_threshold_g=80)
    edit_cell(data, restock)
    f = Formulary(db, data_dir=data)
    box = f.container("shelf_1/slot_1")
    assert (box.stock_g, box.lot) == (477.0, "INITIAL-FILL, LOT-B")
    assert box.low_threshold_g == 80  # a setting, which follows the file
    assert [r["lot"] for r in f.refills()] == ["LOT-B"]
    f.close()


def test_a_cell_file_added_later_adds_its_containers(db, data):
    start(db, data)
    cell = yaml.safe_load((data / "powder_cell.yaml").read_text(encoding="utf-8"))
    cell.update(cell="powder_2", namespace="/powder_2")
    for g in cell["gallipots"]:
        g["tag"] = g["tag"].replace("GP-", "GP2-")
    (data / "powder_cell_2.yaml").write_text(yaml.safe_dump(cell), encoding="utf-8")
    f = Formulary(db, data_dir=data)
    assert f.container("powder_2/shelf_1/slot_1").cell == "powder_2"
    assert len(f.containers()) == 26
    f.close()


def test_a_container_whose_file_says_another_medicine_stops_the_start(db, data):
    start(db, data)

    def swap(doc):
        gallipot(doc, 1, 5)["medicine"] = "GANCAO"
        gallipot(doc, 2, 5)["capacity_g"] = 800
        doc["gallipots"].append({"shelf": 3, "slot": 1, "medicine": "RENSHEN", "tag": "GP-S3-1",
                                 "capacity_g": 500, "stock_g": 500, "low_threshold_g": 50, "lot": "L"})
    edit_cell(data, swap)
    with pytest.raises(FormularyError) as refused:
        Formulary(db, data_dir=data)
    text = str(refused.value)
    assert "on 2 container(s)" in text
    assert "shelf_1/slot_5: medicine_code 'GANCAO' in powder_cell.yaml, 'FUZI' in the database" in text
    assert "shelf_2/slot_5: capacity_g 800.0 in powder_cell.yaml, 500.0 in the database" in text
    assert "reassign-container" in text and db in text
    # Nothing of the refused start is kept: neither the new shelf nor another medicine.
    row = sqlite3.connect(db).execute("SELECT medicine_code FROM containers WHERE id = 'shelf_1/slot_5'")
    assert row.fetchone() == ("FUZI",)
    assert sqlite3.connect(db).execute("SELECT 1 FROM containers WHERE id = 'shelf_3/slot_1'").fetchone() is None


def test_a_reassigned_gallipot_takes_its_file_and_keeps_its_history(db, data):
    f = Formulary(db, data_dir=data, clock=lambda: 1000.0)
    f.decrement("shelf_1/slot_5", 50.0, "RX-1/0/0/0")
    f.refill("shelf_1/slot_5", 20.0, "LOT-F", "tech-7", "2099-12-31")
    f.close()

    def licorice(doc):
        gallipot(doc, 1, 5).update(medicine="GANCAO", stock_g=400, lot="GC-9")
    edit_cell(data, licorice)
    done = Formulary.reassign(db, ["shelf_1/slot_5"], "pharm-wu", "emptied, refilled with licorice",
                              data_dir=data, clock=lambda: 2000.0)
    assert done == ["shelf_1/slot_5: FUZI, tag GP-S1-5, 470 g -> GANCAO, tag GP-S1-5, 400 g of lot GC-9 "
                    "(powder_cell.yaml)"]
    f = Formulary(db, data_dir=data)
    box = f.container("shelf_1/slot_5")
    assert (box.medicine_code, box.stock_g, box.lot) == ("GANCAO", 400.0, "GC-9")
    assert f.refills("shelf_1/slot_5")[0]["lot"] == "LOT-F"
    [change] = f.changes("shelf_1/slot_5")
    assert (change["was"]["medicine_code"], change["was"]["stock_g"], change["now"]["medicine_code"]) == \
        ("FUZI", 470.0, "GANCAO")
    assert (change["operator"], change["reason"], change["time"]) == \
        ("pharm-wu", "emptied, refilled with licorice", 2000.0)
    moves = f._db.execute("SELECT kind, stock_after, operator FROM stock_moves WHERE container = ?"
                          " ORDER BY id", ("shelf_1/slot_5",)).fetchall()
    assert [tuple(m) for m in moves] == [("dispense", 450.0, ""), ("refill", 470.0, "tech-7"),
                                         ("reassign", 400.0, "pharm-wu")]
    f.close()


def test_a_gallipot_given_a_new_tag_keeps_what_is_left_in_it(db, data):
    f = Formulary(db, data_dir=data)
    f.decrement("shelf_1/slot_1", 120.0, "RX-1/0/0/0")
    lot = f.container("shelf_1/slot_1").lot
    f.close()
    edit_cell(data, lambda doc: gallipot(doc, 1, 1).update(tag="GP-S1-1B"))
    [done] = Formulary.reassign(db, ["shelf_1/slot_1"], "tech-7", "label replaced", data_dir=data)
    assert "380 g of lot" in done
    f = Formulary(db, data_dir=data)
    box = f.container("shelf_1/slot_1")
    assert (box.tag, box.stock_g, box.lot) == ("GP-S1-1B", 380.0, lot)
    assert f.changes("shelf_1/slot_1")[0]["now"]["stock_g"] == 380.0
    f.close()


def test_a_container_no_file_has_stops_the_start_until_it_is_retired(db, data):
    start(db, data)
    edit_cell(data, lambda doc: doc["drawers"].pop(), "herb_cell.yaml")
    with pytest.raises(FormularyError, match=r"drawer_6: in the database \(\w+, tag DR-6\, 500 g\) but in no cell file"):
        Formulary(db, data_dir=data)
    assert Formulary.reassign(db, ["drawer_6"], "tech-7", "drawer removed", data_dir=data)[0].startswith(
        "drawer_6 retired")
    f = Formulary(db, data_dir=data)
    assert "drawer_6" not in {c.id for c in f.containers()} and f.container("drawer_6").stock_g == 0.0
    with pytest.raises(FormularyError, match="retired"):
        f.refill("drawer_6", 10.0, "L", "op", "2099-12-31")
    assert f.changes("drawer_6")[0]["now"] is None
    f.close()


def test_a_retired_container_back_in_its_file_is_reassigned_to_return(db, data):
    start(db, data)
    herb = (data / "herb_cell.yaml").read_text(encoding="utf-8")
    edit_cell(data, lambda doc: doc["drawers"].pop(), "herb_cell.yaml")
    Formulary.reassign(db, ["drawer_6"], "tech-7", "drawer out for repair", data_dir=data)
    (data / "herb_cell.yaml").write_text(herb, encoding="utf-8")
    with pytest.raises(FormularyError, match="drawer_6: herb_cell.yaml has it .*retired since"):
        Formulary(db, data_dir=data)
    Formulary.reassign(db, ["drawer_6"], "tech-7", "drawer repaired", data_dir=data)
    f = Formulary(db, data_dir=data)
    assert f.container("drawer_6") in f.containers() and f.stock("drawer_6") == 500.0
    f.close()


def test_two_gallipots_that_trade_tags_are_reassigned_together(db, data):
    start(db, data)

    def trade(doc):
        gallipot(doc, 1, 1)["tag"], gallipot(doc, 1, 2)["tag"] = "GP-S1-2", "GP-S1-1"
    edit_cell(data, trade)
    with pytest.raises(FormularyError, match="used twice"):
        Formulary.reassign(db, ["shelf_1/slot_1"], "op", "labels swapped", data_dir=data)
    Formulary.reassign(db, ["shelf_1/slot_1", "shelf_1/slot_2"], "op", "labels swapped", data_dir=data)
    f = Formulary(db, data_dir=data)
    assert f.container("shelf_1/slot_1").tag == "GP-S1-2"
    f.close()


@pytest.mark.parametrize("container,operator,reason,message", [
    ("shelf_1/slot_1", "op", "why", "already what powder_cell.yaml says"),
    ("shelf_9/slot_1", "op", "why", "not in the formulary database"),
    ("shelf_1/slot_1", " ", "why", "an operator and a reason"),
    ("shelf_1/slot_1", "op", "", "an operator and a reason"),
])
def test_reassign_refusals(db, data, container, operator, reason, message):
    start(db, data)
    with pytest.raises(FormularyError, match=message):
        Formulary.reassign(db, [container], operator, reason, data_dir=data)


def test_a_container_in_two_cell_files_is_a_data_error(data):
    shutil.copyfile(data / "powder_cell.yaml", data / "powder_cell_2.yaml")
    with pytest.raises(FormularyError, match="shelf_1/slot_1 is in both powder_cell.yaml and powder_cell_2.yaml"):
        Formulary(":memory:", data_dir=data)


def test_a_database_from_before_retirement_is_migrated(db, data):
    f = Formulary(db, data_dir=data)
    f.decrement("shelf_1/slot_1", 100.0, "RX-1/0/0/0")
    f._db.execute("ALTER TABLE containers DROP COLUMN retired")
    f.close()
    f = Formulary(db, data_dir=data)
    assert f.stock("shelf_1/slot_1") == 400.0 and len(f.containers()) == 16
    f.close()
