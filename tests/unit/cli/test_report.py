"""The HTML report from a bag: files, sections, skipped plots, the coarse/fine switch."""
import re

import numpy as np
import pytest

from dispense_msgs.msg import PrescriptionStatus
from dispense_tools.bag import BagWriter
from dispense_tools.report import CellClock, detect_switch, load_run, make_report, recorded_switch
from tests.unit.cli.run_bag import DOSES, RATE, T0_NS, discharge_curve, write_run_bag

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def images(html: str) -> list[str]:
    return re.findall(r"<img src='([^']+)'", html)


def test_report_of_a_full_run_references_every_plot_it_wrote(tmp_path):
    write_run_bag(tmp_path / "run")
    out = tmp_path / "out" / "report.html"
    pngs = make_report(tmp_path / "run", out)
    html = out.read_text()
    assert sorted(images(html)) == sorted(f"report_files/{p.name}" for p in pngs)
    for p in pngs:
        assert p.parent == tmp_path / "out" / "report_files"
        data = p.read_bytes()
        assert len(data) > 1000 and data.startswith(PNG_MAGIC)
    names = {p.name for p in pngs}
    assert {"errors_shelf.png", "errors_claw_cell.png", "timeline.png", "calibration_00.png"} <= names
    assert len([n for n in names if n.startswith("dose_")]) == 4
    assert "Skipped" not in html
    assert "against the <b>true</b> grams" in html
    for d in DOSES:
        assert d.dose_id in html


def test_dose_table_uses_delivered_truth_only_and_marks_the_tolerance(tmp_path):
    write_run_bag(tmp_path / "run")
    run = load_run(tmp_path / "run")
    assert [d.record.dose_id for d in run.doses] == [d.dose_id for d in DOSES] + ["RX-1/3/0/0"]
    first = run.doses[0]
    # the 0.5 g the bag says was spilled is not in the dose; only the bowl counts
    assert first.true_g == pytest.approx(first.record.measured_g, abs=0.1)
    assert all(d.goal is not None for d in run.doses)
    assert [d.goal.device for d in run.doses] == ["shelf_1", "shelf_1", "shelf_2", "claw_cell"]


def test_feedback_goals_pair_with_records_of_the_same_device_and_target(tmp_path):
    write_run_bag(tmp_path / "run")
    run = load_run(tmp_path / "run")
    shelf_1 = [d.goal for d in run.doses if d.goal.device == "shelf_1"]
    assert shelf_1[0].first_ns < shelf_1[1].first_ns
    assert [g.target for g in shelf_1] == [5.0, 3.0]
    lift = [g for g in run.goals if g.device == "lift"]
    assert len(lift) == 3 and all(g.phases[0][1] == "moving" for g in lift)
    assert all(g.end_ns is not None for g in run.goals if g.device.startswith("shelf"))


def test_a_further_cells_devices_are_named_by_their_whole_namespace(tmp_path):
    """A pharmacy's second powder cell has a shelf_1 and a shelf_2 too: its doses pair with its
    own shelves' feedback, and its shelves share the shelves' error plot."""
    write_run_bag(tmp_path / "run", namespace="/powder_2")
    run = load_run(tmp_path / "run")
    assert [d.goal.device for d in run.doses] == ["powder_2/shelf_1", "powder_2/shelf_1", "powder_2/shelf_2",
                                                  "claw_cell"]
    assert [g.target for g in run.goals if g.device == "powder_2/shelf_1"] == [5.0, 3.0]
    assert {g.device for g in run.goals} == {"powder_2/shelf_1", "powder_2/shelf_2", "powder_2/lift", "claw_cell"}
    out = tmp_path / "report.html"
    names = {p.name for p in make_report(tmp_path / "run", out)}
    html = out.read_text()
    assert {"errors_shelf.png", "errors_claw_cell.png"} <= names
    assert len([n for n in names if n.startswith("dose_")]) == 4
    assert "<td>powder_2/shelf_1</td>" in html and "<td>powder_2/shelf_2</td>" in html
    assert "shelf: 3 doses" in html and "No feedback for" not in html


def test_switch_found_in_the_report_where_the_bag_has_it(tmp_path):
    expected = write_run_bag(tmp_path / "run")
    out = tmp_path / "report.html"
    make_report(tmp_path / "run", out)
    html = out.read_text()
    for d in DOSES:
        found = re.search(re.escape(d.dose_id) + r" \(weight telemetry; ([^)]*)\)", html).group(1)
        if expected[d.dose_id] is None:
            assert found == "no coarse/fine switch found"
        else:  # on the cell clock, seconds since the goal started
            assert float(found.split()[-2]) == pytest.approx(expected[d.dose_id], abs=0.25)


def test_a_bag_with_only_weights_skips_every_plot_and_says_why(tmp_path):
    write_run_bag(tmp_path / "run", feedback=False, records=False, truth=False, calibration=False)
    out = tmp_path / "report.html"
    assert make_report(tmp_path / "run", out) == []
    html = out.read_text()
    assert images(html) == []
    assert html.count("Skipped") == 5
    assert "the bag has no dose records" in html and "no ClawCalibration messages" in html
    assert "the bag has no action feedback" in html


def test_without_truth_errors_are_against_the_measured_grams(tmp_path):
    write_run_bag(tmp_path / "run", truth=False, calibration=False)
    out = tmp_path / "report.html"
    pngs = make_report(tmp_path / "run", out)
    html = out.read_text()
    assert "against the <b>measured</b> grams" in html and "ground truth for 0 of 4 doses" in html
    assert "no ClawCalibration messages" in html
    assert all(p.exists() for p in pngs)


def test_feedback_without_records_still_draws_the_timeline(tmp_path):
    write_run_bag(tmp_path / "run", records=False, truth=False, calibration=False)
    pngs = make_report(tmp_path / "run", tmp_path / "report.html")
    assert [p.name for p in pngs] == ["timeline.png"]


def test_calibration_json_adds_its_herbs(tmp_path):
    import json

    write_run_bag(tmp_path / "run", calibration=False)
    cal = [{"herb": "chinese_angelica", "method": "least_squares", "coefficients": [8.0, 10.0],
            "r_squared": 0.85, "widths_mm": [40, 70, 100], "grams": [3.8, 7.4, 11.3],
            "results": [[50.0, 5.2, 5.0], [90.0, 10.1, 10.0]]}]
    (tmp_path / "cal.json").write_text(json.dumps(cal))
    pngs = make_report(tmp_path / "run", tmp_path / "report.html", tmp_path / "cal.json")
    assert "calibration_00.png" in {p.name for p in pngs}
    (tmp_path / "bad.json").write_text("{\"herb\": 1}")
    with pytest.raises(ValueError, match="must be a list of calibrations"):
        make_report(tmp_path / "run", tmp_path / "report.html", tmp_path / "bad.json")


def test_cell_clock_maps_recorder_time_through_stamped_readings():
    pairs = [(T0_NS + k * 100_000_000, int(k * 100_000_000 * RATE)) for k in range(1, 11)]
    clock = CellClock(pairs + [(T0_NS, 0)])  # an unstamped reading is ignored
    assert clock.mapped and clock.label == "cell clock"
    inside, before, after = clock.ns([T0_NS + 250_000_000, T0_NS, T0_NS + 2_000_000_000])
    assert inside == pytest.approx(2.5e9) and before == pytest.approx(0.0) and after == pytest.approx(20e9)
    identity = CellClock([])
    assert not identity.mapped and identity.ns([5])[0] == 5


def test_switch_detection_on_synthetic_curves():
    rng = np.random.default_rng(11)
    coarse_fine, constant = DOSES[0], DOSES[2]
    t, g = discharge_curve(coarse_fine, rng)
    switch = detect_switch(t, g)
    assert switch.t == pytest.approx(coarse_fine.switch_s(), abs=0.25)
    assert switch.coarse_g_per_s == pytest.approx(0.5, rel=0.1) and switch.fine_g_per_s == pytest.approx(0.05, rel=0.3)
    assert detect_switch(*discharge_curve(constant, rng)) is None
    assert detect_switch(t[:5], g[:5]) is None  # too few samples to tell


def test_a_recorded_switch_is_placed_where_the_controller_says_with_its_feed_rates():
    rng = np.random.default_rng(12)
    coarse_fine = DOSES[0]
    t, g = discharge_curve(coarse_fine, rng)
    switch = recorded_switch(t, g, coarse_fine.switch_s())
    assert switch.t == coarse_fine.switch_s()
    assert switch.coarse_g_per_s == pytest.approx(0.5, rel=0.15) and switch.fine_g_per_s == pytest.approx(0.05, rel=0.5)
    assert np.isnan(recorded_switch(t[:4], g[:4], t[2]).fine_g_per_s)  # two readings after it


@pytest.mark.parametrize("mode", ["coarse_fine", "constant"])
def test_switch_detection_on_the_simulated_shelf(mode):
    """The shelf firmware's own discharge: the reading's rate drops when the coarse feed is cut
    plus the time the powder takes to land (both reported by the firmware); the constant-speed
    feed of the paper has no switch."""
    from tests.unit.powder.conftest import at_gallipot, make_shelf

    fw, backend = make_shelf()
    at_gallipot(backend)
    backend.request("RATE", sps=80)  # the shelf node's default sample rate
    backend.request("TELEM", hz=10)
    readings = []
    tick = fw.tick

    def recording_tick(dt):
        events = tick(dt)
        readings.extend((float(e.fields["t"]), float(e.fields["grams"])) for e in events if e.name == "W")
        return events

    fw.tick = recording_tick
    extra = {"lead_s": 1.75, "inflight_s": 0.8, "fresh_g_per_s": 1.2} if mode == "coarse_fine" else {}
    start = fw.sim_time
    done = backend.run("DOSE", target=5.0, mode=mode, dose="d", **extra)
    t = np.array([r[0] for r in readings]) - start
    switch = detect_switch(t, [r[1] for r in readings])
    if mode == "constant":
        assert switch is None
    else:
        landed = float(done["cut_s"]) + float(done["lead_seen_s"])
        assert switch.t == pytest.approx(landed, abs=0.5)


def test_a_copy_refused_as_a_duplicate_does_not_replace_the_state_of_the_order(tmp_path):
    writer = BagWriter(tmp_path / "bag")
    writer.add_topic("/prescription_status", "dispense_msgs/msg/PrescriptionStatus")
    for k, (pid, state, code) in enumerate([
            ("RX-1", PrescriptionStatus.DONE, ""),
            ("RX-1", PrescriptionStatus.REJECTED, "DUPLICATE_PRESCRIPTION"),  # a copy, sent after it was done
            ("RX-2", PrescriptionStatus.REJECTED, "DUPLICATE_PRESCRIPTION")]):  # the order is not in this bag
        writer.write("/prescription_status", PrescriptionStatus(prescription_id=pid, state=state, code=code),
                     T0_NS + k * 10**9)
    writer.close()
    statuses = load_run(tmp_path / "bag").statuses
    assert statuses["RX-1"].state == PrescriptionStatus.DONE
    assert statuses["RX-2"].code == "DUPLICATE_PRESCRIPTION"
