import dataclasses

import pytest

from dispense_common import errors
from dispense_common.errors import FirmwareError
from shelf_weigher_node import motion
from sim_hardware.stepper import GUIDE, PLATFORM, StepperAxis


def homed_axis(params=GUIDE, **kwargs) -> StepperAxis:
    axis = StepperAxis(params, **kwargs)
    run = axis.plan_home()
    assert run.error is None
    run.commit()
    return axis


@pytest.mark.parametrize("profile", motion.PROFILES)
def test_move_arrives_with_steps_and_switch_agreeing(profile):
    axis = homed_axis()
    run = axis.plan_move(3, profile)
    run.commit()
    assert run.error is None
    assert run.fields["switch"] == "1" and run.fields["overshoot"] == "0"
    assert run.fields["steps"] == run.fields["expected"]
    assert abs(axis.x - GUIDE.switches_mm[3]) < 2.0  # §3.2: within 2 mm
    assert run.duration == pytest.approx(motion.guide_move(profile, GUIDE.switches_mm[3]).duration, abs=1e-3)


def test_move_needs_homing():
    with pytest.raises(FirmwareError) as exc:
        StepperAxis(GUIDE).plan_move(1, motion.SCURVE)
    assert exc.value.code == errors.NOT_HOMED


def test_jam_stalls_counts_all_steps_and_loses_home():
    axis = homed_axis()
    axis.inject_stall()
    run = axis.plan_move(2, motion.SCURVE)
    run.commit()
    assert run.error == errors.STALL
    assert run.fields["switch"] == "0" and int(run.fields["steps"]) == axis.nominal_steps(2)
    assert abs(axis.x) < 1.0  # never left A
    assert not axis.homed
    assert axis.extra_load_n == 0.0  # the injected jam lasted one move


def test_partial_overload_stalls_where_pull_out_force_runs_out():
    axis = homed_axis()
    axis.inject_stall(extra_load_n=12.0)  # more than the motor has left near cruise speed
    run = axis.plan_move(5, motion.TRAPEZOID)
    run.commit()
    assert run.error == errors.STALL
    assert 10.0 < axis.x < GUIDE.switches_mm[5] - 10.0  # moved, then lost steps


def test_starting_at_full_speed_stalls():
    # §2.2.2: starting the loaded guide directly at the requested speed stalls it.
    steep = dataclasses.replace(GUIDE, ramp_s={k: 1e-3 for k in motion.PROFILES})
    axis = StepperAxis(steep)
    run = axis.plan_home()
    run.commit()
    run = axis.plan_move(1, motion.TRAPEZOID)
    assert run.error == errors.STALL


def test_switch_before_the_planned_steps_is_an_overshoot_stop():
    offsets = [0.0, 0.0, -6.0, 0.0, 0.0, 0.0]  # gallipot base C mounted 6 mm towards A
    axis = homed_axis(switch_offsets_mm=offsets)
    run = axis.plan_move(2, motion.SCURVE)
    run.commit()
    assert run.error is None and run.fields["overshoot"] == "1"
    assert int(run.fields["steps"]) < int(run.fields["expected"])
    assert axis.steps == axis.nominal_steps(2)  # counter re-synchronised on the switch
    assert abs(axis.x - axis.switch_true_mm[2]) <= GUIDE.switch_half_width_mm  # still positioned right


def test_abrupt_stop_slides_on():
    assert GUIDE.brake_mm(0.0) == 0.0
    assert 0.5 < GUIDE.brake_mm(283.0) < 5.0


def test_stuck_open_target_with_switches_passed_on_the_way_is_a_switch_fault():
    axis = homed_axis()
    axis.inject_stuck(3, closed=False)
    run = axis.plan_move(3, motion.SCURVE)
    assert run.error == errors.LIMIT_SWITCH_FAULT


def test_stuck_open_neighbour_cannot_be_told_from_a_stall():
    axis = homed_axis()
    axis.inject_stuck(1, closed=False)
    assert axis.plan_move(1, motion.SCURVE).error == errors.STALL


def test_stuck_closed_switch_is_found_before_moving():
    axis = homed_axis()
    axis.inject_stuck(4, closed=True)
    run = axis.plan_move(2, motion.SCURVE)
    assert run.error == errors.LIMIT_SWITCH_FAULT and run.duration == 0.0


def test_stuck_closed_start_switch_is_found_on_arrival():
    axis = homed_axis()
    axis.inject_stuck(0, closed=True)
    run = axis.plan_move(2, motion.SCURVE)
    assert run.error == errors.LIMIT_SWITCH_FAULT and "stuck closed" in run.text


def test_homing_with_a_dead_home_switch_fails_at_the_min_end_switch():
    axis = StepperAxis(GUIDE, start_mm=300.0)
    axis.inject_stuck(0, closed=False)
    run = axis.plan_home()
    assert run.error == errors.LIMIT_SWITCH_FAULT and run.limit == "min"


@pytest.mark.parametrize("params, start_mm", [(PLATFORM, -2.5), (GUIDE, -10.0)])
def test_homing_from_past_the_home_switch_backs_off_the_min_end_and_centres_on_it(params, start_mm):
    axis = StepperAxis(params, start_mm=start_mm)
    run = axis.plan_home()
    run.commit()
    assert run.error is None, run.text
    assert axis.homed and axis.steps == 0 and abs(axis.x) < 0.5


def test_homing_backs_off_the_min_end_no_further_than_the_home_switch():
    axis = StepperAxis(PLATFORM, start_mm=-2.5)
    axis.inject_stuck(0, closed=False)
    run = axis.plan_home()
    assert run.error == errors.LIMIT_SWITCH_FAULT and run.limit == "min" and "not found" in run.text
    assert run.end_x < PLATFORM.switches_mm[0] + PLATFORM.switch_half_width_mm + PLATFORM.early_mm + 0.5


def test_homing_from_anywhere_centres_on_a():
    axis = StepperAxis(GUIDE, start_mm=400.0)
    run = axis.plan_home()
    run.commit()
    assert run.error is None and axis.homed and axis.steps == 0 and abs(axis.x) < 0.5


def test_estop_mid_move_stops_there_unhomed():
    axis = homed_axis()
    run = axis.plan_move(5, motion.SCURVE)
    run.stop(1.0)
    run.commit()
    assert run.error == errors.ESTOP and not axis.homed
    assert 0.0 < axis.x < GUIDE.switches_mm[5]


def test_a_jam_just_past_an_intermediate_switch_is_a_stall_not_a_switch_fault():
    # Slots close enough for the jam (where the pull-out force runs out, early in the move) to
    # fall just past the switch in between; the target's switch is sound.
    close = dataclasses.replace(GUIDE, switches_mm=(0.0, 56.0, 112.0), end_mm=(-15.0, 142.0))
    axis = homed_axis(params=close)
    axis.inject_stall(extra_load_n=12.8)
    run = axis.plan_move(2, motion.TRAPEZOID)
    assert run.error == errors.STALL, run.text
    assert 0.0 < run.end_x - (56.0 + GUIDE.switch_half_width_mm) < 2.0  # just past it, its switch open
