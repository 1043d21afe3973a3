"""Goals the shelf sequence must end safely, on the simulated shelf controller in process: a dose
cancelled while an axis command runs (the cancel stops the axis by ESTOP, which loses its
position, and the sequence must still leave the platform in and the guide in front of the lift,
homing first, not merely log that it could not), and a goal without a usable dose id (refused
before anything moves)."""
import threading

import pytest

from dispense_common import errors
from shelf_weigher_node.driver import ShelfWeigherDriver
from shelf_weigher_node.sequence import INVALID_GOAL, LIFT_SLOT, DispenseRequest, DispenseSequence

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
