import re

import pytest

from dispense_common import errors
from dispense_common.errors import DeviceError, FirmwareError
from sim_hardware.stepper import arg_float, arg_int

from .conftest import TAGS, at_gallipot, make_shelf


def fails_with(code, call, *args, **kwargs):
    with pytest.raises(DeviceError) as exc:
        call(*args, **kwargs)
    assert exc.value.code == code, exc.value
    return exc.value


def test_argument_parsing_names_the_argument_and_the_fault():
    def fault(parse, **given):
        with pytest.raises(FirmwareError) as exc:
            parse(given, "n", lo=0, hi=100)
        return exc.value.code, str(exc.value)

    assert arg_float({}, "n", default=2.5) == 2.5
    assert arg_float({"n": "3.25"}, "n") == 3.25
    assert arg_int({"n": "7"}, "n") == 7
    code, text = fault(arg_float)
    assert code == errors.BAD_ARGUMENT and "missing n=" in text
    code, text = fault(arg_float, n="heavy")
    assert code == errors.BAD_ARGUMENT and "'heavy' is not a number" in text
    assert fault(arg_float, n="nan")[0] == errors.OUT_OF_RANGE
    code, text = fault(arg_float, n="101")
    assert code == errors.OUT_OF_RANGE and "n=101 outside [0, 100]" in text
    code, text = fault(arg_int, n="7.5")
    assert code == errors.BAD_ARGUMENT and "'7.5' is not an integer" in text
    assert fault(arg_int, n="-1")[0] == errors.OUT_OF_RANGE


def test_id_and_status(shelf):
    fw, s = shelf
    assert s.request("ID") == {"device": "shelf_weigher", "fw": "1.0.0", "proto": "1", "shelf": "0", "slots": "5"}
    status = s.request("STATUS")
    grams = status.pop("grams")
    assert status == {"state": "idle", "slot": "-1", "steps": "0", "platform": "retracted", "homed": "0", "err": "0"}
    assert re.fullmatch(r"-?\d+\.\d\d", grams) and abs(float(grams)) <= 0.05  # an empty spoon, to 0.01 g


def test_unknown_command_and_bad_arguments(shelf):
    fw, s = shelf
    fails_with(errors.UNKNOWN_COMMAND, s.request, "FLY")
    fails_with(errors.BAD_ARGUMENT, s.request, "RATE", sps=40)
    fails_with(errors.BAD_ARGUMENT, s.request, "MOVE", slot="x")
    fails_with(errors.BAD_ARGUMENT, s.request, "MOVE", slot="1.5")
    fails_with(errors.BAD_ARGUMENT, s.request, "MOVE")


def test_home_then_move_reports_figure_24_fields(homed_shelf):
    fw, s = homed_shelf
    assert s.request("STATUS")["homed"] == "1" and s.request("STATUS")["slot"] == "0"
    done = s.run("MOVE", slot=3, profile="trapezoid")
    assert done["switch"] == "1" and done["overshoot"] == "0" and done["steps"] == done["expected"]
    assert float(done["t"]) == pytest.approx(2.4, rel=0.1)  # Table 2, point D
    assert s.request("STATUS")["slot"] == "3"


def test_move_refusals(shelf):
    fw, s = shelf
    fails_with(errors.NOT_HOMED, s.request, "MOVE", slot=1)
    s.run("HOME")
    fails_with(errors.OUT_OF_RANGE, s.request, "MOVE", slot=6)
    s.run("EXTEND", rate_hz=400)
    fails_with(errors.BAD_ARGUMENT, s.request, "MOVE", slot=1)  # platform out
    s.run("RETRACT", rate_hz=400)
    s.request("MOVE", slot=5)
    fails_with(errors.BUSY, s.request, "MOVE", slot=1)
    fails_with(errors.BUSY, s.request, "DOSE", target=1, dose="x")


def test_stall_fails_the_move_raises_a_fault_and_loses_home(homed_shelf):
    fw, s = homed_shelf
    seen = []
    s.subscribe(seen.append)
    fw.inject("stall")
    err = fails_with(errors.STALL, s.run, "MOVE", slot=2)
    assert err.fields["switch"] == "0"
    assert any(e.kind == "event" and e.name == "FAULT" and e.fields["code"] == str(errors.STALL) for e in seen)
    status = s.request("STATUS")
    assert status["homed"] == "0" and status["state"] == "fault" and status["err"] == str(errors.STALL)
    fails_with(errors.NOT_HOMED, s.request, "MOVE", slot=2)
    s.run("HOME")
    assert s.run("MOVE", slot=2)["switch"] == "1"


@pytest.mark.parametrize("kind, switch, code", [("switch_stuck_off", 3, errors.LIMIT_SWITCH_FAULT),
                                                ("switch_stuck_on", 4, errors.LIMIT_SWITCH_FAULT)])
def test_stuck_switches(homed_shelf, kind, switch, code):
    fw, s = homed_shelf
    fw.inject(kind, switch=switch)
    fails_with(code, s.run, "MOVE", slot=3)


def test_platform_screw_extends_in_25_s_at_100_hz(homed_shelf):
    fw, s = homed_shelf
    done = s.run("EXTEND")
    assert float(done["t"]) == pytest.approx(100.0 / (100 * 8.0 / 200), rel=0.02)  # 100 mm at 4 mm/s
    assert s.request("STATUS")["platform"] == "extended"
    s.run("RETRACT", rate_hz=400)
    assert s.request("STATUS")["platform"] == "retracted"
    fails_with(errors.OUT_OF_RANGE, s.request, "EXTEND", rate_hz=1000)  # beyond the motor limit


def test_tare_waits_for_a_stable_reading(homed_shelf):
    fw, s = homed_shelf
    fw.cell.add_mass(3.0)
    done = s.run("TARE")
    assert done["grams"] == "0.00" and float(done["t"]) >= 0.5
    assert abs(float(s.request("STATUS")["grams"])) <= 0.05


def test_dose_constant_speed_matches_its_reading_and_the_truth(shelf):
    fw, s = shelf
    at_gallipot(s)
    done = s.run("DOSE", target=2.0, mode="constant", dose="d1")
    truth = fw.truth()
    spoon = [t for t in truth if t["destination"] == "spoon"]
    assert len(spoon) == 1 and spoon[0]["dose"] == "d1" and spoon[0]["medicine"] == "M1"
    assert spoon[0]["true_g"] >= 2.0  # the paper's controller overshoots by what is in flight
    assert float(done["grams"]) == pytest.approx(spoon[0]["true_g"], abs=0.05)
    assert int(done["teeth"]) > 0 and float(done["t"]) > 0
    assert float(done["stop_g"]) >= 2.0


def test_dose_coarse_fine_is_accurate(shelf):
    fw, s = shelf
    at_gallipot(s)
    s.request("RATE", sps=80)
    done = s.run("DOSE", target=3.0, mode="coarse_fine", dose="d2", lead_s=1.75, inflight_s=0.8,
                 fresh_g_per_s=1.2)
    true_g = fw.truth()[0]["true_g"]
    assert true_g == pytest.approx(3.0, abs=0.08)
    assert {"cut_s", "stop_g", "first_settled_g", "lead_seen_s", "topups"} <= set(done)


def test_dose_needs_the_platform_out_at_a_gallipot(homed_shelf):
    fw, s = homed_shelf
    fails_with(errors.BAD_ARGUMENT, s.request, "DOSE", target=1.0, dose="x")  # at A
    s.run("MOVE", slot=1)
    fails_with(errors.BAD_ARGUMENT, s.request, "DOSE", target=1.0, dose="x")  # retracted
    s.run("EXTEND", rate_hz=400)
    fails_with(errors.BAD_ARGUMENT, s.request, "DOSE", target=1.0)  # no dose id
    fails_with(errors.OUT_OF_RANGE, s.request, "DOSE", target=1.0, dose="x", rate_hz=800)  # motor limit


def test_empty_gallipot_reports_empty(shelf):
    fw, s = shelf
    at_gallipot(s, slot=2)
    fw.inject("empty", slot=2)
    fw.handle(1, "DOSE", {"target": "2.0", "dose": "d3", "no_gain_s": "3"})
    events = fw.tick(30.0)
    error = [e for e in events if e.kind == "error"][0]
    assert error.fields["code"] == str(errors.EMPTY) and float(error.fields["grams"]) < 0.3
    assert fw.truth()[0]["true_g"] < 0.3


def test_misplaced_gallipot_shows_in_its_tag_and_in_the_truth(shelf):
    fw, s = shelf
    fw.inject("misplaced", a=1, b=4)
    at_gallipot(s, slot=1)
    assert s.request("TAG") == {"tag": "M4", "slot": "1"}
    s.run("DOSE", target=0.5, dose="d4")
    assert fw.truth()[0]["medicine"] == "M4"


def test_tag_unreadable(homed_shelf):
    fw, s = homed_shelf
    fails_with(errors.TAG_UNREADABLE, s.request, "TAG")  # A has no gallipot
    s.run("MOVE", slot=2)
    assert s.request("TAG")["tag"] == TAGS[1]
    fw.inject("tag_unreadable", slot=2)
    fails_with(errors.TAG_UNREADABLE, s.request, "TAG")


def test_loadcell_spike_stops_the_papers_controller_early(shelf):
    fw, s = shelf
    at_gallipot(s)
    s.request("DOSE", target=2.0, dose="d5")
    fw.tick(3.0)
    fw.inject("loadcell_spike", grams=5.0, samples=1)
    while s.firmware.busy:
        fw.tick(0.1)
    assert fw.truth()[0]["true_g"] < 1.5


def test_loadcell_drift_shifts_the_reading(homed_shelf):
    fw, s = homed_shelf
    s.run("TARE")
    fw.inject("loadcell_drift", g_per_s=0.05)
    fw.tick(10.0)
    assert float(s.request("STATUS")["grams"]) == pytest.approx(0.5, abs=0.1)


def test_telemetry(homed_shelf):
    fw, s = homed_shelf
    s.request("TELEM", hz=10)
    events = fw.tick(1.0)
    weights = [e for e in events if e.name == "W"]
    axes = [e for e in events if e.name == "AX"]
    assert len(weights) == 10 and set(weights[0].fields) == {"grams", "counts", "stable", "t"}
    assert {e.fields["axis"] for e in axes} == {"guide", "platform"}
    s.request("TELEM", hz=0)
    assert fw.tick(1.0) == []


def test_telemetry_at_rest_comes_at_the_idle_rate_and_at_full_rate_while_moving(homed_shelf):
    fw, s = homed_shelf
    assert s.request("TELEM", hz=10, idle_hz=1) == {"hz": "10", "idle_hz": "1"}
    resting = [e for e in fw.tick(3.0) if e.name == "W"]
    assert len(resting) == 3
    s.request("MOVE", slot=5)
    moving = [e for e in fw.tick(1.0) if e.name == "W"]
    assert len(moving) == 10, "a command at work is reported at hz"


def test_axis_telemetry_while_moving(homed_shelf):
    fw, s = homed_shelf
    s.request("TELEM", hz=20)
    s.request("MOVE", slot=5)
    events = fw.tick(2.0)
    guide = [e.fields for e in events if e.name == "AX" and e.fields["axis"] == "guide"]
    mm = [float(f["mm"]) for f in guide]
    assert guide[5]["moving"] == "1" and mm == sorted(mm) and 0 < mm[-1] < 894


def test_estop_latches_until_reset(homed_shelf):
    fw, s = homed_shelf
    s.request("MOVE", slot=5)
    fw.tick(1.0)
    s.request("ESTOP")
    events = fw.tick(0.05)
    assert [e for e in events if e.kind == "error"][0].fields["code"] == str(errors.ESTOP)
    assert s.request("STATUS")["state"] == "estop"
    fails_with(errors.ESTOP, s.request, "MOVE", slot=1)
    s.request("RESET")
    assert s.request("STATUS")["state"] == "idle" and s.request("STATUS")["homed"] == "0"
    s.run("HOME")


def test_pour_goes_to_the_bowl_only_at_a(shelf):
    fw, s = shelf
    at_gallipot(s)
    s.run("DOSE", target=1.0, dose="d6")
    s.run("POUR", dose="d6")  # still at the gallipot: spilled
    assert [t["destination"] for t in fw.truth()] == ["spoon", "spill"]
    s.run("DOSE", target=1.0, dose="d7")
    s.run("RETRACT", rate_hz=400)
    s.run("MOVE", slot=0)
    s.run("EXTEND", rate_hz=400)
    s.run("POUR", dose="d7")
    truth = fw.truth()
    assert truth[-1]["destination"] == "bowl" and truth[-1]["true_g"] == pytest.approx(truth[0]["true_g"], abs=0.05)
    assert fw.spoon_g == 0.0


def test_same_commands_give_the_same_grams_at_any_tick():
    results = []
    for dt in (0.05, 0.5):
        fw, s = make_shelf(seed=3)
        s.dt = dt
        at_gallipot(s)
        s.run("DOSE", target=1.5, dose="d")
        results.append(fw.truth()[0]["true_g"])
    assert results[0] == pytest.approx(results[1], rel=1e-12)


def test_inject_rejects_unknown_faults(shelf):
    fw, _ = shelf
    with pytest.raises(ValueError):
        fw.inject("meteor")


def test_home_sent_while_a_dose_runs_is_busy_and_leaves_the_dose_alone():
    # Planning a HOME's retract stops the gallipot's feed into the spoon: a HOME refused must plan nothing.
    def dose(home_meanwhile: bool):
        fw, s = make_shelf(seed=3)
        at_gallipot(s)
        fw.handle(1, "DOSE", {"target": "2.0", "mode": "constant", "dose": "d"})
        events = fw.tick(1.0)
        if home_meanwhile:
            with pytest.raises(FirmwareError) as exc:
                fw.handle(2, "HOME", {})
            assert exc.value.code == errors.BUSY
        events += fw.tick(60.0)
        return [e for e in events if e.kind in ("done", "error")], fw.truth()

    assert dose(home_meanwhile=True) == dose(home_meanwhile=False)
