"""The recorder's and the player's command lines: what --regex adds to, and input refused in one
line before anything starts (no ROS graph)."""
import pytest

from dispense_tools import player, recorder


def select(*argv):
    return recorder.topic_selector(recorder._arguments(list(argv)))


def test_a_regex_adds_to_the_cells_topics_and_to_named_ones():
    with_regex = select("-e", "image")
    assert with_regex("/dose_records") and with_regex("/prescriptions") and with_regex("/camera/image_raw")
    assert not with_regex("/rosout")
    named = select("--topics", "/a", "-e", "image")
    assert named("/a") and named("/camera/image_raw") and not named("/dose_records")
    everything = select("--all")
    assert everything("/rosout") and everything("/dose_records") and not everything("/clock")


def one_line(capsys, prog):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{prog}: "), err
    return err[0]


def test_the_recorder_never_writes_into_an_existing_folder(tmp_path, capsys):
    assert recorder.main(["recorder", "-o", str(tmp_path)]) == 1
    assert f"{tmp_path} already exists" in one_line(capsys, "recorder")


def test_the_recorder_refuses_a_regex_that_is_not_one(tmp_path, capsys):
    assert recorder.main(["recorder", "-o", str(tmp_path / "bag"), "-e", "shelf_("]) == 2
    assert "'shelf_(' is not a regular expression" in one_line(capsys, "recorder")
    assert not (tmp_path / "bag").exists()


@pytest.mark.parametrize("args, code, words", [
    (["BAG", "--rate", "0"], 2, "--rate must be positive"),
    (["BAG", "--delay", "-1"], 2, "--delay must not be negative"),
    (["ABSENT"], 1, "ABSENT: no such bag"),
    (["FILE"], 1, "not a readable bag"),
])
def test_the_player_refuses_what_it_cannot_play(tmp_path, capsys, args, code, words):
    (tmp_path / "FILE").write_text("not a bag\n")
    (tmp_path / "BAG").mkdir()
    argv = [str(tmp_path / a) if a.isupper() else a for a in args]
    words = words.replace("ABSENT", str(tmp_path / "ABSENT"))
    assert player.main(["player", *argv]) == code
    assert words in one_line(capsys, "player")
