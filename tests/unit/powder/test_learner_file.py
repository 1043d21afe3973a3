"""What the shelf learns of each powder's discharge, across restarts and re-activations of its
node (each builds a new DispenseSequence), on the simulated shelf controller in process."""
import json
import threading

import pytest

from shelf_weigher_node.discharge import InflightLearner
from shelf_weigher_node.driver import ShelfWeigherDriver
from shelf_weigher_node.learner_file import LearnerFile
from shelf_weigher_node.sequence import DispenseRequest, DispenseSequence

from .conftest import make_shelf


class Log:
    def __init__(self):
        self.warnings = []

    def warning(self, text):
        self.warnings.append(text)
    error = warning


def sequence(driver, learner_file):
    seq = DispenseSequence(driver, shelf=1, slots=5, bring_bowl=lambda *a: None,
                           release_bowl=lambda *a: True, learner_file=learner_file)
    seq.home()
    return seq


def dose(seq, n):
    out = seq.run(DispenseRequest(f"RX-{n}/0/0/0", f"RX-{n}", "m", "M1", 1, "M1", 5.0, 0.2),
                  lambda *a: None, threading.Event())
    assert out.error_code == 0, out.error_msg
    return out


def test_a_restarted_shelf_doses_with_what_it_had_learned(tmp_path):
    path = tmp_path / "shelf_1_shelf_weigher.learner.json"
    fw, backend = make_shelf(seed=7, stock_g=400.0)
    driver = ShelfWeigherDriver(backend)
    seq = sequence(driver, LearnerFile(path))
    first = dose(seq, 0).discharge_time_s
    for n in range(1, 6):
        dose(seq, n)
    learned = seq.learner.params("M1")
    assert learned != InflightLearner().params("M1")

    restarted = sequence(driver, LearnerFile(path))  # a new node: the file read afresh
    assert restarted.learner.params("M1") == learned
    assert restarted.learner.table["M1"]["n"] == 6
    # From the defaults the first 5 g dose took 21 s on this seed (23 s after a restart).
    assert dose(restarted, 6).discharge_time_s < first - 2.0
    assert not list(tmp_path.glob("*.part"))


def test_a_reactivated_shelf_keeps_its_learner(tmp_path):
    fw, backend = make_shelf(seed=7, stock_g=400.0)
    driver = ShelfWeigherDriver(backend)
    kept = LearnerFile(tmp_path / "learner.json")
    dose(sequence(driver, kept), 0)
    assert sequence(driver, kept).learner is kept.learner and "M1" in kept.learner.table


@pytest.mark.parametrize("content", [
    b"\xff\xfe not text",
    b'{"table": {"M1": {"lead_s": 2.1',  # cut short
    b"[1, 2]",
    b'{"gain": 0.3}',
    b'{"table": {"M1": {"lead_s": -2.0}}}',
    b'{"table": {"M1": {"lead_s": 0}}}',
    b'{"table": {"M1": {"inflight_s": NaN}}}',
    b'{"table": {"M1": {"lead_s": "2.1"}}}',
    b'{"table": {"M1": {"lead_s": true}}}',
    b'{"table": {"M1": {"lag_s": 2.1}}}',
    b'{"table": {"M1": [2.1]}}',
])
def test_an_unusable_file_is_reported_and_the_shelf_starts_from_the_defaults(tmp_path, content):
    path = tmp_path / "learner.json"
    path.write_bytes(content)
    log = Log()
    stored = LearnerFile(path, log)
    assert stored.learner.table == {}
    assert len(log.warnings) == 1 and str(path) in log.warnings[0] and "default" in log.warnings[0]
    stored.learner.update("M1", {"lead_seen_s": 2.0})
    stored.save()
    assert LearnerFile(path).learner.params("M1")["lead_s"] == 2.0


def test_an_unreadable_file_is_reported_not_raised(tmp_path):
    log = Log()
    assert LearnerFile(tmp_path, log).learner.table == {}  # a directory where the file should be
    assert "cannot read" in log.warnings[0] and str(tmp_path) in log.warnings[0]


def test_a_learner_that_cannot_be_written_does_not_stop_the_dose(tmp_path):
    fw, backend = make_shelf(seed=7, stock_g=400.0)
    log = Log()
    (tmp_path / "not_a_dir").write_text("")
    unwritable = LearnerFile(tmp_path / "not_a_dir" / "learner.json", log)
    out = dose(sequence(ShelfWeigherDriver(backend), unwritable), 0)
    assert out.measured_g == pytest.approx(5.0, abs=0.2)
    assert any("cannot write" in w and "not_a_dir" in w for w in log.warnings), log.warnings


def test_the_file_holds_only_what_was_learned(tmp_path):
    stored = LearnerFile(tmp_path / "learner.json")
    stored.learner.update("M1", {"lead_seen_s": 2.0, "fresh_g_per_s": 0.8})
    stored.save()
    assert json.loads((tmp_path / "learner.json").read_text()) == {
        "table": {"M1": {"lead_s": 2.0, "fresh_g_per_s": 0.8, "n": 1}}}
