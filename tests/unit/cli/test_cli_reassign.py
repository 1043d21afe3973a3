"""`dispense reassign-container`: a gallipot given another medicine, recorded with the master
stopped and nothing left to dispense from it; the master then starts on the new layout."""
import shutil

import pytest
import yaml

from dispense_common import state_lock
from dispense_common.ledger import Ledger
from dispense_tools.cli import EXIT_ERROR, EXIT_OK, main
from master_node.formulary import DATA_DIR, Formulary, FormularyError


@pytest.fixture
def cell(tmp_path):
    """A state directory whose formulary was seeded, and data whose shelf_1/slot_5 now holds
    Glycyrrhiza in place of its Aconite."""
    data, state = tmp_path / "data", tmp_path / "state"
    shutil.copytree(DATA_DIR, data)
    state.mkdir()
    Formulary(str(state / "formulary.sqlite"), data_dir=data).close()
    Ledger(str(state / "ledger.sqlite")).close()
    path = data / "powder_cell.yaml"
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    pot = next(g for g in doc["gallipots"] if (g["shelf"], g["slot"]) == (1, 5))
    pot["medicine"], pot["lot"] = "GANCAO", "LOT-GC-1"
    path.write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")
    return state, data


def reassign(state, data, *containers):
    return main(["reassign-container", *containers, "--operator", "tech-7", "--reason", "gallipot refilled "
                 "with Glycyrrhiza", "--state-dir", str(state), "--data-dir", str(data)])


def test_a_changed_gallipot_is_refused_at_start_until_reassigned(cell, capsys):
    state, data = cell
    with pytest.raises(FormularyError, match="(?s)shelf_1/slot_5.*reassign-container"):
        Formulary(str(state / "formulary.sqlite"), data_dir=data)
    assert reassign(state, data, "shelf_1/slot_5") == EXIT_OK
    assert "shelf_1/slot_5" in capsys.readouterr().out
    formulary = Formulary(str(state / "formulary.sqlite"), data_dir=data)
    try:
        assert formulary.container("shelf_1/slot_5").medicine_code == "GANCAO"
    finally:
        formulary.close()


def test_reassigning_is_refused_while_a_master_runs_on_the_state_directory(cell, capsys):
    state, data = cell
    master = state_lock.hold(state, "master")
    try:
        assert reassign(state, data, "shelf_1/slot_5") == EXIT_ERROR
    finally:
        master.close()
    assert "reassign containers with the master stopped" in capsys.readouterr().err


def test_reassigning_is_refused_while_doses_are_still_owed_from_the_container(cell, capsys):
    state, data = cell
    ledger = Ledger(str(state / "ledger.sqlite"))
    ledger.add_prescription("RX-1", {"id": "RX-1"}, state="accepted")
    ledger.add_doses("RX-1", [{"dose_id": "RX-1/0/0/0", "item_index": 0, "packet_index": 0, "part": 0,
                               "medicine_code": "FUZI", "container": "shelf_1/slot_5", "target_g": 0.3,
                               "tolerance_g": 0.2}])
    ledger.close()
    assert reassign(state, data, "shelf_1/slot_5") == EXIT_ERROR
    assert "RX-1/0/0/0" in capsys.readouterr().err
