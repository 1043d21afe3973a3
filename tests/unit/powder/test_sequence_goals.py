"""Goals the shelf sequence must end safely, on the simulated shelf controller in process: a dose
cancelled while an axis command runs (the cancel stops the axis by ESTOP, which loses its
position, and the sequence must still leave the platform in and the guide in front of the lift,
homing first, not merely log that it could not), and a goal without a usable dose id (refused
before anything moves). And the lift: given back only once the platform is in, and a release
the lift refused (its hold lapsed mid-pour) makes the dose's outcome unknown, not a success."""
import threading

import pytest

from dispense_common import errors
from dispense_common.errors import DeviceError
from shelf_weigher_node.driver import ShelfWeigherDriver
from shelf_weigher_node.sequence import (INVALID_GOAL, LIFT_SLOT, OUTCOME_UNKNOWN, PHASE_HOMING, PHASE_POURING,
                                         PHASE_RETURNING, PHASE_WAITING_FOR_LIFT, DispenseRequest, DispenseSequence)

from .conftest import make_shelf


@pytest.mark.parametrize("command", ["MOVE", "EXTEND"])
def test_a_cancel_during_an_axis_command_leaves_the_mechanism_safe(command):
    fw, backend = make_shelf()
    driver = ShelfWeigherDriver(backend)
    cancel = threading.Event()
    tick = backend._tick

    def tick_and_cancel_mid_command():
        tick()
        job = fw._job
        if job is not None and job.name == command and fw.sim_time - job.t_start > 0.3:
            cancel.set()
    backend._tick = tick_and_cancel_mid_command
    logged = []

    class Log:
        def warning(self, text):
            logged.append(text)
        error = warning

    seq = DispenseSequence(driver, shelf=1, slots=5, bring_bowl=lambda *a: None, release_bowl=lambda *a: None,
                           log=Log())
    seq.home()
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2), lambda *a: None, cancel)
    assert cancel.is_set() and out.error_code == errors.CANCELLED, out.error_msg
    assert not any("could not make the mechanism safe" in text for text in logged), logged
    status = driver.status()
    assert status.homed and status.slot == LIFT_SLOT and status.state == "idle"
    assert fw.platform.x == pytest.approx(0.0, abs=0.5)  # truly in, not only reported so
    assert fw.guide.x == pytest.approx(fw.guide.switch_true_mm[LIFT_SLOT], abs=2.0)


@pytest.mark.parametrize("dose_id", ["", "  ", "RX-1/0/0/0\nRX-2/0/0/0"])
def test_a_goal_without_a_usable_dose_id_is_refused_before_anything_moves(dose_id):
    fw, backend = make_shelf()
    driver = ShelfWeigherDriver(backend)
    seq = DispenseSequence(driver, shelf=1, slots=5, bring_bowl=lambda *a: None, release_bowl=lambda *a: None)
    seq.home()
    at = fw.guide.x
    out = seq.run(DispenseRequest(dose_id, "p1", "m", "M5", 5, "M5", 1.0, 0.2), lambda *a: None, threading.Event())
    assert out.error_code == INVALID_GOAL and "dose id" in out.error_msg, out.error_msg
    assert fw.guide.x == at


def test_a_goal_with_an_unknown_profile_is_refused_before_anything_moves():
    fw, backend = make_shelf()
    seq = DispenseSequence(ShelfWeigherDriver(backend), shelf=1, slots=5, bring_bowl=lambda *a: None,
                           release_bowl=lambda *a: None)
    seq.home()
    at = fw.guide.x
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2, profile="linear"), lambda *a: None,
                  threading.Event())
    assert out.error_code == INVALID_GOAL and "profile 'linear'" in out.error_msg, out.error_msg
    assert fw.guide.x == at


@pytest.mark.parametrize("tolerance_g", [0.0, 0.005, -0.2, float("nan")])
def test_a_goal_whose_tolerance_no_weighing_can_check_is_refused_before_anything_moves(tolerance_g):
    fw, backend = make_shelf()
    seq = DispenseSequence(ShelfWeigherDriver(backend), shelf=1, slots=5, bring_bowl=lambda *a: None,
                           release_bowl=lambda *a: None)
    seq.home()
    at = fw.guide.x
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, tolerance_g), lambda *a: None,
                  threading.Event())
    assert out.error_code == INVALID_GOAL, out.error_msg
    assert out.error_msg.endswith("g is finer than the spoon's load cell reads (0.01 g)"), out.error_msg
    assert fw.guide.x == at


def test_a_malformed_tag_reply_is_a_bad_frame_not_an_internal_error():
    fw, backend = make_shelf()
    fw.commands["TAG"] = lambda req_id, args: {"slot": "5"}  # the tag lost on the way
    seq = DispenseSequence(ShelfWeigherDriver(backend), shelf=1, slots=5, bring_bowl=lambda *a: None,
                           release_bowl=lambda *a: None)
    seq.home()
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2), lambda *a: None, threading.Event())
    assert out.error_code == errors.BAD_FRAME and "lacks field 'tag'" in out.error_msg, out.error_msg


def test_homing_after_a_stall_on_the_way_back_to_the_lift_resumes_returning():
    fw, backend = make_shelf()
    phases = []

    def feedback(phase, name, grams):
        if phase == PHASE_RETURNING and PHASE_HOMING not in phases:
            fw.inject("stall", axis="guide", extra_load_n=500.0)
        if not phases or phases[-1] != phase:
            phases.append(phase)
    seq = DispenseSequence(ShelfWeigherDriver(backend), shelf=1, slots=5, bring_bowl=lambda *a: None,
                           release_bowl=lambda *a: True)
    seq.home()
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2), feedback, threading.Event())
    assert out.error_code == 0 and out.retries == 1, out.error_msg
    i = phases.index(PHASE_HOMING)
    assert phases[i - 1:i + 3] == [PHASE_RETURNING, PHASE_HOMING, PHASE_RETURNING, PHASE_WAITING_FOR_LIFT], phases


def test_a_test_weight_left_in_the_spoon_is_named_and_never_reaches_the_bowl():
    fw, backend = make_shelf()
    driver = ShelfWeigherDriver(backend)
    poured = []
    seq = DispenseSequence(driver, shelf=1, slots=5, bring_bowl=lambda *a: poured.append(a),
                           release_bowl=lambda *a: None)
    seq.home()
    fw.inject("test_weight", grams=100.0)  # a scale check's, not taken off
    assert driver.weigh().grams == pytest.approx(100.0, abs=0.05)
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2), lambda *a: None, threading.Event())
    assert out.error_code == errors.DEVICE_FAULT and "a scale check's test weight" in out.error_msg, out.error_msg
    assert poured == [] and fw.guide.x == pytest.approx(fw.guide.switch_true_mm[LIFT_SLOT], abs=2.0)


def test_a_failure_while_pouring_gives_the_lift_back_only_with_the_platform_in():
    fw, backend = make_shelf()
    driver = ShelfWeigherDriver(backend)
    cancel = threading.Event()
    phase = []
    tick = backend._tick

    def tick_and_cancel_while_extending_over_the_bowl():
        tick()
        job = fw._job
        if phase and phase[-1] == PHASE_POURING and job is not None and job.name == "EXTEND" \
                and fw.sim_time - job.t_start > 5.0:
            cancel.set()
    backend._tick = tick_and_cancel_while_extending_over_the_bowl
    released = []

    def release_bowl(dose_id, medicine, grams):
        released.append((fw.platform.x, grams))  # where the platform is as the lift may leave
        return True

    seq = DispenseSequence(driver, shelf=1, slots=5, bring_bowl=lambda *a: None, release_bowl=release_bowl)
    seq.home()
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2),
                  lambda p, name, g: phase.append(p), cancel)
    assert cancel.is_set() and out.error_code == errors.CANCELLED, out.error_msg
    assert len(released) == 1 and released[0][1] == 0.0, released
    assert released[0][0] == pytest.approx(0.0, abs=0.5), f"lift given back with the platform {released[0][0]:.1f} mm out"


def test_a_release_the_lift_refused_makes_the_dose_outcome_unknown():
    fw, backend = make_shelf()
    driver = ShelfWeigherDriver(backend)
    seq = DispenseSequence(driver, shelf=1, slots=5, bring_bowl=lambda *a: None, release_bowl=lambda *a: False)
    seq.home()
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2), lambda *a: None, threading.Event())
    assert out.poured and out.error_code == OUTCOME_UNKNOWN, (out.error_code, out.error_msg)
    assert "hold lapsed" in out.error_msg and "check the bowl" in out.error_msg
    status = driver.status()
    assert status.homed and status.slot == LIFT_SLOT and fw.platform.x == pytest.approx(0.0, abs=0.5)


def test_a_pour_whose_answer_was_lost_is_of_unknown_outcome_not_left_in_the_spoon():
    fw, backend = make_shelf()

    class AnswerLost(ShelfWeigherDriver):
        def pour(self, dose_id, cancel=None, timeout_s=None):
            super().pour(dose_id, cancel, timeout_s)  # the spoon flips; its answer never arrives
            raise DeviceError(errors.DISCONNECTED, "port did not come back", "/dev/ttyACM1", "POUR")

    released = []
    seq = DispenseSequence(AnswerLost(backend), shelf=1, slots=5, bring_bowl=lambda *a: None,
                           release_bowl=lambda dose_id, medicine, grams: released.append(grams) or True)
    seq.home()
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2), lambda *a: None, threading.Event())
    assert out.error_code == OUTCOME_UNKNOWN and "check the bowl and the spoon" in out.error_msg, out.error_msg
    assert "left in the spoon" not in out.error_msg and fw.spoon_g == pytest.approx(0.0, abs=0.01)
    assert released == [0.0]  # the bowl record does not claim it either way


def test_a_platform_jammed_out_over_the_bowl_keeps_the_lift_and_says_so():
    # After the pour the platform's RETRACT stalls, and so does every HOME of making safe: the
    # lift was given back all the same, and the next shelf's bowl drove into the platform.
    fw, backend = make_shelf()

    class JamsAfterPour(ShelfWeigherDriver):
        def pour(self, *args, **kwargs):
            answer = super().pour(*args, **kwargs)
            fw.inject("stall", axis="platform", extra_load_n=500.0, moves=20)
            return answer
    driver = JamsAfterPour(backend)
    released = []
    seq = DispenseSequence(driver, shelf=1, slots=5, bring_bowl=lambda *a: None,
                           release_bowl=lambda *a: released.append(a) or True)
    seq.home()
    out = seq.run(DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2), lambda *a: None, threading.Event())
    assert out.error_code == errors.STALL and not out.platform_in, out.error_msg
    assert released == [] and fw.platform.x == pytest.approx(100.0, abs=1.0)
    assert "may still be out, over the lift, which stays here" in out.error_msg and "home shelf 1" in out.error_msg
    platform = next(e.fields for e in fw.telemetry() if e.name == "AX" and e.fields["axis"] == "platform")
    assert platform["homed"] == "0"  # its telemetry tells the lift it is not known to be in


def test_one_node_logger_takes_a_shelfs_warnings_after_its_errors():
    # rclpy's logger refuses a call site whose severity changes: once making safe had logged an
    # error, the next stall retry's warning raised, and failed its dose as an internal error.
    from rclpy.logging import get_logger

    from shelf_weigher_node.sequence import DispenseOutcome, _Steps
    seq = DispenseSequence(None, shelf=1, slots=5, bring_bowl=lambda *a: None, release_bowl=lambda *a: None,
                           log=get_logger("shelf_logging_test"))
    step = _Steps(seq, DispenseRequest("d1", "p1", "m", "M5", 5, "M5", 1.0, 0.2), DispenseOutcome(),
                  lambda *a: None, threading.Event())
    for level in ("error", "warning", "error", "warning"):
        step._log(level, f"a {level}")
