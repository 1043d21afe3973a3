"""PacketFiller, the claw cell's packets over its driver, on the simulated claw controller in
process: a herb's packets filled and its drawer closed after the last, and each way a packet
refuses or stops (wrong tag, herb left on the pan, a cancel, a defect, a resent or restarted
dose), each leaving the claw empty and the drawer closed."""
import json
import threading

import numpy as np
import pytest

from claw_cell_node import calibration, packets
from claw_cell_node.cell import DriverClawCell
from claw_cell_node.driver import ClawDriver
from claw_cell_node.packets import PacketFiller, PacketRequest
from claw_cell_node.retrieval import Scan
from dispense_common import errors
from dispense_common.device import SimBackend
from dispense_common.errors import DeviceError
from dispense_common.journal import DoseJournal
from dispense_msgs.action import FillPacketWithHerb
from sim_hardware.claw_firmware import ClawFirmware, default_drawers
from sim_hardware.herbs import HERBS
from vision_node import grasp_finder

SHIPPED = json.loads(open("config/claw_calibration.json").read())
DRAWER = default_drawers()[0]  # d0: Dwarf Lilyturf Tuber
CODE = "MAIDONG"
SLOTS = {d["id"]: d["slot"] for d in default_drawers()}


def locate(drawer, width_mm, xyz, joints, candidates, avoid_xy):
    return Scan(70.0, 85.0, 1.0, 25.0)  # the middle of a full drawer


def request(n, **changes):
    fields = dict(dose_id=f"RX-1/0/{n}/0", herb="Dwarf Lilyturf Tuber", herb_code=CODE, drawer="d0",
                  expected_tag=DRAWER["tag"], target_g=9.4, threshold_g=2.0, packet_index=n,
                  first_packet=n == 0, last_packet=n == 1, method="least_squares")
    return PacketRequest(**{**fields, **changes})


@pytest.fixture
def cell(tmp_path):
    driver = ClawDriver(SimBackend(ClawFirmware(seed=3)))
    driver.open()
    driver.home()
    driver.tare()
    stored, logged = [], []

    def model_for(code, method):
        return calibration.model_from_dict(SHIPPED[code][method])
    filler = PacketFiller(driver, locate, SLOTS, DoseJournal(tmp_path / "claw.doses"), model_for,
                          lambda code, model: stored.append(code), lambda level, text: logged.append((level, text)))
    yield filler, driver, stored, logged
    driver.close()


def assert_safe(driver):
    status = driver.status()
    assert status.open == "-" and status.holding == 0


def test_a_herbs_packets_are_filled_and_its_drawer_closed_after_the_last(cell):
    filler, driver, stored, _ = cell
    first = filler.fill(request(0), threading.Event())
    assert first.error_code == 0 and abs(first.measured_g - 9.4) <= 2.0 and first.grasps >= 1
    assert first.container_tag == DRAWER["tag"] and driver.status().open == "d0"
    last = filler.fill(request(1), threading.Event())
    assert last.error_code == 0 and abs(last.measured_g - 9.4) <= 2.0
    assert_safe(driver)
    assert filler.herb is None and stored == []  # only "ours" refines and stores its model


def test_the_refined_model_of_ours_is_stored_after_the_herbs_last_packet(cell):
    filler, _, stored, _ = cell
    for n in (0, 1):
        assert filler.fill(request(n, method="ours", threshold_g=0.8), threading.Event()).error_code == 0
    assert stored == [CODE]


def test_a_wrong_drawer_tag_is_refused_before_the_drawer_opens(cell):
    filler, driver, _, _ = cell
    out = filler.fill(request(0, expected_tag="TAG-other"), threading.Event())
    assert out.error_code == errors.TAG_MISMATCH and "TAG-other" in out.error_msg and DRAWER["tag"] in out.error_msg
    assert_safe(driver)


def test_herb_left_on_the_pan_keeps_it_from_another_packet(cell):
    filler, driver, _, _ = cell
    driver.open_drawer("d0")
    driver.grasp("d0", 70.0, 85.0, 60.0)
    driver.place()
    driver.close_drawer("d0")
    out = filler.fill(request(0), threading.Event())
    assert out.error_code == packets.DEVICE_FAULT and "herbs an earlier failure left" in out.error_msg
    assert driver.status().open == "-"


def test_a_test_weight_left_on_the_pan_after_a_scale_check_is_named_and_keeps_the_packet_off(cell):
    filler, driver, _, _ = cell
    driver.backend.firmware.inject("test_weight", grams=500.0)
    out = filler.fill(request(0), threading.Event())
    assert out.error_code == packets.DEVICE_FAULT and "500.0 g" in out.error_msg, out.error_msg
    assert "a scale check's test weight" in out.error_msg and "pan" in filler.stranded
    assert driver.status().open == "-"
    driver.backend.firmware.inject("test_weight", grams=-500.0)
    assert "pan" in filler.recheck() and filler.stranded == {}
    assert filler.fill(request(0, dose_id="RX-2/0/0/0"), threading.Event()).error_code == 0


def test_a_cancel_puts_back_what_the_claw_holds_and_closes_the_drawer(cell):
    filler, driver, _, _ = cell
    cancel = threading.Event()

    def feedback(phase, grasps=0, grams=0.0):
        if phase == packets.PHASE_GRASPING:
            cancel.set()
    out = filler.fill(request(0), cancel, feedback)
    assert out.error_code == errors.CANCELLED, out.error_msg
    assert_safe(driver)
    assert filler.herb is None


def test_a_defect_ends_the_packet_as_a_fault_that_says_so_and_leaves_the_cell_safe(cell):
    filler, driver, _, logged = cell

    class Broken(calibration.LeastSquares):
        def width_for(self, grams, features=None):
            raise ZeroDivisionError("a defect")
    filler.model_for = lambda code, method: Broken(1.0, 1.0)
    out = filler.fill(request(0), threading.Event())
    assert out.error_code == packets.DEVICE_FAULT and "internal error" in out.error_msg
    assert logged and logged[0][0] == "error"
    assert_safe(driver)


def test_a_resent_dose_is_answered_again_and_a_restarted_one_refused(cell, tmp_path):
    filler, driver, _, _ = cell
    first = filler.fill(request(0, last_packet=True), threading.Event())
    t = driver.status().t
    assert filler.fill(request(0, last_packet=True), threading.Event()) is first  # nothing moved again
    assert driver.status().t == t
    restarted = PacketFiller(driver, locate, SLOTS, DoseJournal(tmp_path / "claw.doses"),
                             filler.model_for, filler.store_model, filler.log)
    out = restarted.fill(request(0, last_packet=True), threading.Event())
    assert out.error_code == packets.OUTCOME_UNKNOWN and "check the packet" in out.error_msg


def test_a_goal_this_cell_cannot_serve_is_refused_without_moving(cell):
    filler, driver, _, _ = cell
    for bad in (request(0, drawer="d9"), request(0, method="guess"), request(0, target_g=0.0),
                request(filler.holders)):  # a packet past the turntable's last holder
        assert filler.fill(bad, threading.Event()).error_code == packets.INVALID_GOAL
    assert driver.status().open == "-"


def test_result_codes_are_the_actions():
    Result = FillPacketWithHerb.Result
    assert (packets.DEVICE_FAULT, packets.INVALID_GOAL, packets.VISION_FAILED, packets.OUTCOME_UNKNOWN) == \
        (Result.DEVICE_FAULT, Result.INVALID_GOAL, Result.VISION_FAILED, Result.OUTCOME_UNKNOWN)
    Goal = FillPacketWithHerb.Goal
    assert (packets.PHASE_OPENING_DRAWER, packets.PHASE_CHECKING_TAG, packets.PHASE_GRASPING, packets.PHASE_WEIGHING,
            packets.PHASE_CORRECTING, packets.PHASE_POURING, packets.PHASE_CLOSING_DRAWER) == (
        Goal.PHASE_OPENING_DRAWER, Goal.PHASE_CHECKING_TAG, Goal.PHASE_GRASPING, Goal.PHASE_WEIGHING,
        Goal.PHASE_CORRECTING, Goal.PHASE_POURING, Goal.PHASE_CLOSING_DRAWER)


def test_feedback_reports_each_grasp_and_the_pan_after_every_weighing(cell):
    """An operator watching a packet sees each grasp begin and land and the grams grow, not only
    its pour."""
    filler, _, _, _ = cell
    seen = []
    out = filler.fill(request(0, target_g=30.0), threading.Event(),
                      lambda phase, grasps=0, grams=0.0: seen.append((phase, grasps, grams)))
    assert out.error_code == 0 and out.grasps >= 2, out.error_msg
    weighed = [(grasps, grams) for phase, grasps, grams in seen if phase == packets.PHASE_WEIGHING]
    counts = [grasps for grasps, _ in weighed]  # a removal is weighed too, at the same count
    assert counts == sorted(counts) and set(range(1, out.grasps + 1)) <= set(counts), seen
    assert weighed[-1][1] == out.measured_g and weighed[0][1] < weighed[-1][1]
    phases = [phase for phase, _, _ in seen]
    assert phases.count(packets.PHASE_GRASPING) == out.grasps  # each grasp said as it begins
    assert seen[-1][0] == packets.PHASE_POURING


def test_a_new_herb_closes_the_drawer_a_herb_whose_last_packet_never_came_left_open(cell):
    """The master failed the herb's later packets without sending them (its device was out of
    service meanwhile); the next herb must not find the claw stuck on an open drawer."""
    filler, driver, _, _ = cell
    assert filler.fill(request(0), threading.Event()).error_code == 0 and driver.status().open == "d0"
    other = default_drawers()[1]
    nxt = request(0, dose_id="RX-2/0/0/0", herb=other["herb"], herb_code="BEISHASHEN", drawer=other["id"],
                  expected_tag=other["tag"], last_packet=True)
    out = filler.fill(nxt, threading.Event())
    assert out.error_code == 0 and abs(out.measured_g - 9.4) <= 2.0, out.error_msg
    assert_safe(driver)


def test_a_herb_whose_next_packet_never_comes_is_put_away_between_goals(cell):
    """Its prescription was cancelled after its first packet: the drawer must not stand open, and
    what the packet taught its width model is kept as after a last packet."""
    filler, driver, stored, logged = cell
    assert filler.put_away() == ""
    out = filler.fill(request(0, method="ours", threshold_g=0.8), threading.Event())
    assert out.error_code == 0 and driver.status().open == "d0" and stored == [], out.error_msg
    assert filler.put_away() == "d0"
    assert_safe(driver)
    assert filler.herb is None and filler.stranded == {} and logged == [] and stored == [CODE]


def test_ours_grasps_the_next_packets_portion_while_the_pan_pours(cell):
    filler, driver, _, _ = cell
    first = filler.fill(request(0, method="ours", threshold_g=0.8), threading.Event())
    assert first.error_code == 0 and abs(first.measured_g - 9.4) <= 0.8, first.error_msg
    assert driver.status().holding > 0  # packet 1's first portion, grasped during packet 0's pour
    last = filler.fill(request(1, method="ours", threshold_g=0.8), threading.Event())
    assert last.error_code == 0 and abs(last.measured_g - 9.4) <= 0.8 and last.grasps >= 1, last.error_msg
    assert_safe(driver)


def test_a_failed_grasp_ahead_leaves_the_poured_packet_as_it_is(cell):
    filler, driver, _, logged = cell
    grasp = driver.grasp
    calls = []

    def stalls_after_the_first(*args, **kwargs):
        calls.append(args)
        if len(calls) > 1 and driver.status().open == "d0" and filler.herb.result.packets[-1].finished:
            raise DeviceError(errors.STALL, "stall", command="GRASP")
        return grasp(*args, **kwargs)
    driver.grasp = stalls_after_the_first
    first = filler.fill(request(0, method="ours", threshold_g=0.8), threading.Event())
    assert first.error_code == 0 and first.poured, first.error_msg
    assert [level for level, text in logged if "grasped while packet 0 pours, failed" in text] == ["warning"]
    driver.grasp = grasp
    last = filler.fill(request(1, method="ours", threshold_g=0.8), threading.Event())
    assert last.error_code == 0 and last.grasps >= 1, last.error_msg
    assert_safe(driver)


def test_ours_closes_the_drawer_while_the_last_packet_pours(cell, monkeypatch):
    filler, driver, _, _ = cell
    order = []
    leave, settle = DriverClawCell.leave_drawer, DriverClawCell.settle
    monkeypatch.setattr(DriverClawCell, "leave_drawer",
                        lambda self, *a, **k: (order.append("leave"), leave(self, *a, **k)))
    monkeypatch.setattr(DriverClawCell, "settle", lambda self, group: (order.append(group), settle(self, group)))
    for n in (0, 1):
        assert filler.fill(request(n, method="ours", threshold_g=0.8), threading.Event()).error_code == 0
    assert order == ["pan", "leave", "pan"]
    assert_safe(driver)


def test_a_drawer_that_will_not_close_after_the_last_pour_records_what_the_packet_holds(cell):
    filler, driver, _, _ = cell
    close = driver.close_drawer
    refusals = []

    def jammed_once(drawer, **kwargs):
        if not refusals:
            refusals.append(drawer)
            raise DeviceError(errors.STALL, "stall", command="CLOSE")
        return close(drawer, **kwargs)
    driver.close_drawer = jammed_once
    first = filler.fill(request(0, last_packet=True, method="ours", threshold_g=0.8), threading.Event())
    assert first.error_code == errors.STALL and first.poured and refusals == ["d0"]
    assert f"packet 0 holds the {first.measured_g:.1f} g weighed for it" in first.error_msg
    assert_safe(driver)  # made safe: closed on the second try


def holding_what_it_cannot_put_back(filler, driver) -> None:
    """After a herb's packet, the claw holds pieces (carried over to the next packet) and its
    RETURN to the drawer stalls."""
    assert filler.fill(request(0), threading.Event()).error_code == 0
    driver.grasp("d0", 70.0, 85.0, 60.0)

    def jammed(drawer, **kwargs):
        raise DeviceError(errors.STALL, "stall", command="RETURN")
    driver.return_to_drawer = jammed


def test_a_herb_put_away_whose_claw_cannot_let_go_stops_the_cell(cell):
    filler, driver, _, logged = cell
    holding_what_it_cannot_put_back(filler, driver)
    assert filler.put_away() == "d0"
    assert driver.status().open == "-" and "take them out of the claw" in filler.stranded["claw"]
    assert logged and "making the claw cell safe after the last packet from d0" in logged[0][1]


@pytest.mark.parametrize("threshold_g", [9.4, 12.0, 0.0, -1.0, float("nan")])
def test_a_threshold_that_could_pass_an_empty_packet_is_refused(cell, threshold_g):
    filler, driver, _, _ = cell
    out = filler.fill(request(0, threshold_g=threshold_g), threading.Event())
    assert out.error_code == FillPacketWithHerb.Result.INVALID_GOAL and "within" in out.error_msg, out.error_msg
    assert out.grasps == 0
    assert_safe(driver)


def test_a_goal_without_a_usable_dose_id_is_refused(cell):
    filler, driver, _, _ = cell
    out = filler.fill(request(0, dose_id=""), threading.Event())
    assert out.error_code == FillPacketWithHerb.Result.INVALID_GOAL, out.error_msg
    assert_safe(driver)


def test_a_pan_fault_while_the_arm_parks_still_closes_the_drawer(tmp_path):
    # With "ours" the arm sets off to park over the drawer as the pan starts to weigh. The
    # controller runs in real time here (20x), so the park is still under way when the pan fails:
    # the RETURN and CLOSE of making safe were refused as busy, and the drawer stayed open.
    firmware = ClawFirmware(seed=3)
    driver = ClawDriver(SimBackend(firmware, rate=20.0))
    driver.open()
    driver.home()
    driver.tare()
    weighs, weigh = [0], driver.weigh

    def failing_second_weigh(*args, **kwargs):
        weighs[0] += 1
        if weighs[0] == 2:  # after the first grasp, as the arm parks
            firmware.inject("loadcell_spike", grams=1e7, samples=20)  # the HX711 saturates
        return weigh(*args, **kwargs)
    driver.weigh = failing_second_weigh
    logged = []
    filler = PacketFiller(driver, locate, SLOTS, DoseJournal(tmp_path / "claw.doses"),
                          lambda code, method: calibration.model_from_dict(SHIPPED[code][method]),
                          lambda code, model: None, lambda level, text: logged.append((level, text)))
    try:
        out = filler.fill(request(0, method="ours", last_packet=True), threading.Event())
        assert out.error_code == errors.LOADCELL_FAULT, out.error_msg
        assert_safe(driver)
        assert not [text for level, text in logged if level == "error"], logged
    finally:
        driver.close()


def failing_locate(fail_at: int, error):
    """The fake locate, raising `error` on its `fail_at`-th call (1 = the first grasp's image)."""
    calls = [0]

    def locate_or_fail(*args):
        calls[0] += 1
        if calls[0] == fail_at:
            raise error
        return locate(*args)
    return locate_or_fail


def pan_truth(driver) -> float:
    pan = driver.backend.firmware.world.pan
    return pan.grams if pan is not None else 0.0


def test_a_packet_that_fails_with_herbs_on_the_pan_records_them_and_says_where_they_are(cell):
    """30 g of lilyturf takes two grasps; the second grasp's image fails after the first is on the pan."""
    filler, driver, _, _ = cell
    filler.locate = failing_locate(2, packets.vision_error("d0", "d0: camera capture failed: no answer"))
    out = filler.fill(request(0, target_g=30.0), threading.Event())
    assert out.error_code == packets.VISION_FAILED, out.error_msg
    assert out.grasps == 1 and out.measured_g > 10.0
    assert out.measured_g == pytest.approx(pan_truth(driver), abs=0.3)  # every gram weighed is on record
    assert f"{out.measured_g:.1f} g of Dwarf Lilyturf Tuber weighed for it are on the pan, not in packet 0" \
        in out.error_msg
    assert out.container_tag == DRAWER["tag"] and not out.poured
    assert_safe(driver)
    assert "take it off the pan" in filler.stranded["pan"]


def test_a_packet_poured_before_the_arm_failed_records_what_it_holds(cell, monkeypatch):
    """The arm's park, beside the pour, fails after the herbs went into the packet: the record
    said the empty pan's 0.1 g."""
    filler, driver, _, _ = cell
    settle_all = DriverClawCell.settle_all

    def park_stalls(self):
        settle_all(self)
        raise DeviceError(errors.STALL, "arm stalled while parking")
    monkeypatch.setattr(DriverClawCell, "settle_all", park_stalls)
    out = filler.fill(request(0), threading.Event())
    assert out.error_code == errors.STALL and out.poured and out.grasps >= 1
    assert abs(out.measured_g - 9.4) <= 2.0, out.error_msg
    assert f"packet 0 holds the {out.measured_g:.1f} g weighed for it" in out.error_msg
    assert not filler.stranded


def test_a_cancelled_packet_records_what_is_on_the_pan(cell):
    filler, driver, _, _ = cell
    cancel = threading.Event()

    def cancel_at_second_image(*args):  # the cancel comes as the second grasp is on its way
        if len(driver.backend.firmware.world.packets) == 0 and pan_truth(driver) > 0:
            cancel.set()
        return locate(*args)
    filler.locate = cancel_at_second_image
    out = filler.fill(request(0, target_g=30.0), cancel)
    assert out.error_code == errors.CANCELLED, out.error_msg
    assert out.grasps >= 1 and out.measured_g == pytest.approx(pan_truth(driver), abs=0.3) and out.measured_g > 0
    assert "on the pan, not in packet 0" in out.error_msg
    assert_safe(driver)


def test_herbs_left_on_the_pan_stop_the_cell_until_the_pan_is_emptied(cell):
    filler, driver, _, _ = cell
    filler.locate = failing_locate(2, packets.vision_error("d0", "d0: camera capture failed: no answer"))
    assert filler.fill(request(0, target_g=30.0), threading.Event()).error_code == packets.VISION_FAILED
    filler.locate = locate
    t = driver.status().t
    refused = filler.fill(request(0, dose_id="RX-2/0/0/0", last_packet=True), threading.Event())
    assert refused.error_code == packets.DEVICE_FAULT and refused.error_msg.count("not dispensed: claw cell: "
                                                                                  "the pan holds") == 1
    assert refused.measured_g == 0.0 and driver.status().open == "-"
    assert filler.recheck() == {} and "pan" in filler.stranded  # still on it
    assert driver.status().t - t < 5.0  # nothing but weighing the pan
    driver.backend.firmware.inject("pan_emptied")  # a person takes the herbs off the pan
    assert list(filler.recheck()) == ["pan"] and filler.stranded == {}
    again = filler.fill(request(0, dose_id="RX-3/0/0/0", last_packet=True), threading.Event())
    assert again.error_code == 0 and abs(again.measured_g - 9.4) <= 2.0, again.error_msg


def test_a_claw_that_cannot_put_its_herbs_back_stops_the_cell_until_emptied(cell):
    filler, driver, _, _ = cell
    places, returns = driver.place, driver.return_to_drawer

    def stalls(**kwargs):  # on its way to the pan, the first grasp still in the claw
        raise DeviceError(errors.STALL, "stall", command="PLACE")

    def jammed(drawer, **kwargs):
        raise DeviceError(errors.STALL, "stall", command="RETURN")
    driver.place, driver.return_to_drawer = stalls, jammed
    out = filler.fill(request(0, method="ours", threshold_g=0.8, target_g=30.0), threading.Event())
    driver.place, driver.return_to_drawer = places, returns
    assert out.error_code == errors.STALL and out.measured_g == 0.0
    assert "the claw still holds" in out.error_msg and "take them out of the claw" in filler.stranded["claw"]
    assert list(filler.stranded) == ["claw"]
    driver.backend.firmware.inject("claw_emptied")
    assert "claw" in filler.recheck() and "claw" not in filler.stranded


def test_every_packet_names_its_drawers_tag(cell):
    filler, _, _, _ = cell
    assert [filler.fill(request(n), threading.Event()).container_tag for n in (0, 1)] == [DRAWER["tag"]] * 2


def test_a_drawer_that_runs_out_ends_the_packet_as_empty_with_its_grams_on_the_pan(tmp_path):
    """Whatever the book says, the drawer holds 12 g: a thin layer, each grasp brings up a few pieces."""
    drawers = [dict(d, stock=12.0) if d["id"] == "d0" else d for d in default_drawers()]
    driver = ClawDriver(SimBackend(ClawFirmware(drawers, seed=3)))
    driver.open()
    driver.home()
    driver.tare()
    filler = PacketFiller(driver, locate, SLOTS, DoseJournal(tmp_path / "claw.doses"),
                          lambda code, method: calibration.model_from_dict(SHIPPED[code][method]),
                          lambda code, model: None, lambda level, text: None)
    try:
        out = filler.fill(request(0), threading.Event())
        assert out.error_code == errors.EMPTY, out.error_msg
        assert "d0 yields next to nothing" in out.error_msg and out.grasps == 3
        assert out.measured_g == pytest.approx(pan_truth(driver), abs=0.3) and out.measured_g > 0.5
        assert "on the pan, not in packet 0" in out.error_msg and "pan" in filler.stranded
        assert driver.backend.firmware.world.packets == {}  # nothing poured short as if dispensed
        assert_safe(driver)
    finally:
        driver.close()


def test_a_camera_that_sees_no_herb_reports_the_drawer_empty():
    blank = np.zeros((480, 640, 3), np.uint8)
    herb = HERBS["dwarf_lilyturf_tuber"]
    with pytest.raises(grasp_finder.NoHerbInView) as seen:  # the vision node answers no_herb_in_view
        grasp_finder.find_grasp(blank, blank, None, None, herb.hsv_lo, herb.hsv_hi, (40, 40), (100.0, 300.0))
    empty = packets.vision_error("d0", f"d0: {seen.value}", no_herb_in_view=True)
    assert empty.code == errors.EMPTY and "d0 looks empty to the camera" in str(empty)
    assert packets.vision_error("d0", "no answer").code == packets.VISION_FAILED


def test_a_drawer_the_camera_sees_empty_mid_packet_ends_it_as_empty(cell):
    filler, driver, _, _ = cell
    filler.locate = failing_locate(2, packets.vision_error("d0", "d0: no herb in view: ...", no_herb_in_view=True))
    out = filler.fill(request(0, target_g=30.0), threading.Event())
    assert out.error_code == errors.EMPTY and out.grasps == 1
    assert out.measured_g == pytest.approx(pan_truth(driver), abs=0.3) and "on the pan" in out.error_msg


def test_a_drawer_found_empty_at_the_first_grasp_records_no_grams(cell):
    """The empty pan reads a little above zero (its zero drifts): that is no herb of the packet."""
    filler, driver, _, _ = cell
    driver.backend.firmware.inject("empty", drawer="d0")
    driver.backend.firmware.inject("loadcell_drift", g_per_s=0.005)
    out = filler.fill(request(0), threading.Event())
    assert out.error_code == errors.EMPTY and out.measured_g == 0.0 and out.grasps == 0, out
    assert 0.05 < driver.weigh().grams <= packets.PAN_EMPTY_G and filler.stranded == {}
    assert_safe(driver)


def test_a_packet_whose_pour_was_not_seen_to_end_records_what_it_holds(cell, monkeypatch):
    """Ours goes on while the pan pours; the controller's STATUS reply right after the pour has
    begun is lost. The herbs are in the packet all the same: its record is not 0 g, not poured."""
    filler, driver, _, _ = cell
    status, lost = driver.status, []

    def status_lost_once():
        if lost:
            lost.pop()
            raise DeviceError(errors.TIMEOUT, "no reply within timeout", command="STATUS")
        return status()
    driver.status = status_lost_once
    pour = DriverClawCell.pour
    monkeypatch.setattr(DriverClawCell, "pour", lambda self, *a, **k: (lost.append(True), pour(self, *a, **k)))
    out = filler.fill(request(0, method="ours", threshold_g=0.8), threading.Event())
    assert out.error_code == errors.TIMEOUT and out.poured, out.error_msg
    in_packet = sum(p.grams for p in driver.backend.firmware.world.packets[0])
    assert abs(out.measured_g - 9.4) <= 0.8 and out.measured_g == pytest.approx(in_packet, abs=0.3)
    assert f"packet 0 holds the {out.measured_g:.1f} g weighed for it" in out.error_msg
    assert filler.stranded == {} and pan_truth(driver) == 0.0
    assert_safe(driver)


def test_a_failed_image_ahead_of_the_next_packet_keeps_its_portion_in_the_claw(cell):
    """The vision times out on the image taken after the next packet's portion is grasped (or sees
    the drawer empty once its last pieces are up): that packet still weighs the portion first."""
    filler, driver, _, logged = cell

    def times_out_ahead(*args):
        herb = filler.herb
        if herb.result.packets[-1].finished and driver.status().holding > 0:
            raise packets.vision_error("d0", "no answer")
        return locate(*args)
    filler.locate = times_out_ahead
    first = filler.fill(request(0, method="ours", threshold_g=0.8), threading.Event())
    assert first.error_code == 0 and logged == [], (first.error_msg, logged)
    assert filler.herb.prefetched is not None and driver.status().holding > 0
    filler.locate = locate
    last = filler.fill(request(1, method="ours", threshold_g=0.8), threading.Event())
    assert last.error_code == 0 and abs(last.measured_g - 9.4) <= 0.8 and last.grasps >= 1, last.error_msg
    assert_safe(driver)


def another_herbs_first_packet():
    other = default_drawers()[1]
    return request(0, dose_id="RX-2/0/0/0", herb=other["herb"], herb_code="BEISHASHEN", drawer=other["id"],
                   expected_tag=other["tag"], last_packet=True)


def test_a_herb_whose_last_packet_never_came_keeps_its_refined_model_when_another_herb_comes(cell):
    filler, driver, stored, _ = cell
    assert filler.fill(request(0, method="ours", threshold_g=0.8), threading.Event()).error_code == 0
    assert stored == []
    out = filler.fill(another_herbs_first_packet(), threading.Event())
    assert out.error_code == 0 and stored == [CODE], out.error_msg
    assert_safe(driver)


def test_another_herb_is_refused_while_the_claw_holds_pieces_of_the_last_it_could_not_put_back(cell):
    filler, driver, _, _ = cell
    holding_what_it_cannot_put_back(filler, driver)
    opened, open_drawer = [], driver.open_drawer
    driver.open_drawer = lambda drawer, **kwargs: (opened.append(drawer), open_drawer(drawer, **kwargs))[1]
    out = filler.fill(another_herbs_first_packet(), threading.Event())
    assert out.error_code == packets.DEVICE_FAULT and "take them out of the claw" in out.error_msg, out.error_msg
    assert opened == [] and driver.status().open == "-" and "claw" in filler.stranded
