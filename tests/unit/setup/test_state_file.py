"""A device node's state file: read back as written, replaced whole, absent until written."""
import pytest

from dispense_common.state_file import StateFile


def test_written_state_reads_back_and_leaves_no_part_file(tmp_path):
    f = StateFile(tmp_path / "lift_lift.contents.json")
    assert f.read() is None
    f.write({"bowls": 2, "bowl": {"bowl_id": "bowl_2", "grams": [1.5]}})
    f.write({"bowls": 3, "bowl": None})
    assert f.read() == {"bowls": 3, "bowl": None}
    assert [p.name for p in tmp_path.iterdir()] == ["lift_lift.contents.json"]


def test_a_file_that_is_not_json_is_a_value_error(tmp_path):
    (tmp_path / "x.json").write_bytes(b'{"bowls": 3, "bo')  # cut short
    with pytest.raises(ValueError):
        StateFile(tmp_path / "x.json").read()


def test_a_state_directory_not_there_yet_is_made_and_one_that_cannot_be_is_an_os_error(tmp_path):
    f = StateFile(tmp_path / "state" / "x.json")
    f.write({"bowls": 1})
    assert f.read() == {"bowls": 1}
    (tmp_path / "file").write_text("")
    with pytest.raises(OSError):
        StateFile(tmp_path / "file" / "x.json").write({"bowls": 1})


def test_a_state_the_file_holds_already_is_not_written_again(tmp_path):
    path = tmp_path / "x.json"
    StateFile(path).write({"bowls": 1, "bowl": None})
    kept = StateFile(path)
    assert kept.read() == {"bowls": 1, "bowl": None}
    path.write_text('{"bowls": 1, "bowl": null, "marker": true}')  # would be replaced by any write
    kept.write({"bowl": None, "bowls": 1})
    assert "marker" in path.read_text()
    kept.write({"bowls": 2, "bowl": None})
    assert StateFile(path).read() == {"bowls": 2, "bowl": None}
