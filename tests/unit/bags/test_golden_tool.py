"""`golden`: a replay compares the doses dispensed again with the recorded ones by the rules
CI holds them to, and a recording whose run did not end leaves the golden bag as it was. No
cell is started: the cell is a stand-in."""
import contextlib

import pytest

from dispense_msgs.msg import DoseRecord
from dispense_tools import golden


def dose(dose_id="RX-1/0/0/0", measured_g=1.00, outcome=0, error_code=0, tolerance_g=0.05):
    return DoseRecord(dose_id=dose_id, medicine="Licorice", target_g=1.0, measured_g=measured_g,
                      outcome=outcome, error_code=error_code, tolerance_g=tolerance_g)


def test_doses_agree_within_the_tolerance_their_records_carry():
    rows, differ = golden.compare({"a": dose("a"), "b": dose("b", 1.02)}, {"a": dose("a", 1.04), "b": dose("b")})
    assert differ == 0 and [r[-1] for r in rows] == ["same", "same"]
    assert rows[0][3:5] == ["1.00", "1.04"]


@pytest.mark.parametrize("recorded, replayed, verdict", [
    ({"a": dose("a")}, {"a": dose("a", 1.06)}, "apart by more than ±0.05 g"),
    ({"a": dose("a")}, {"a": dose("a", outcome=2, error_code=20)}, "outcome 0/0 -> 2/20"),
    ({"a": dose("a")}, {}, "only recorded"),
    ({}, {"a": dose("a")}, "only replayed"),
])
def test_doses_differ(recorded, replayed, verdict):
    rows, differ = golden.compare(recorded, replayed)
    assert differ == 1 and rows[0][-1] == verdict


class Unfinished:
    """A client whose prescriptions never end."""

    def __init__(self):
        self.pub = self
        self.records = {}

    def publish(self, msg):
        pass

    def finished(self, ids):
        return False


def test_a_recording_that_did_not_end_leaves_the_golden_bag_as_it_was(tmp_path, monkeypatch):
    old = tmp_path / "granule_demo"
    old.mkdir()
    (old / "scenario.yaml").write_text("the old golden bag\n")
    monkeypatch.setattr(golden, "BAGS", tmp_path)
    monkeypatch.setattr(golden, "cell_with_client", lambda *a, **k: contextlib.nullcontext(Unfinished()))
    with pytest.raises(golden.GoldenError, match=r"granule_demo: DEMO-GOLD-G did not end within 0 s; .* is left as it was"):
        golden.record("granule_demo", timeout_s=0.0)
    assert [p.name for p in old.iterdir()] == ["scenario.yaml"]
    assert (old / "scenario.yaml").read_text() == "the old golden bag\n"


def test_replaying_a_folder_that_is_no_golden_bag_is_refused_in_one_line(tmp_path, capsys):
    assert golden.main(["replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"golden: {tmp_path} is no golden bag (no scenario.yaml)"]
