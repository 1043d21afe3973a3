"""The lift's schedule (lift_node.bowl.LiftSchedule), on a clock the test moves: shelves served
in the order they ask, one bowl per prescription, a hold that runs from the lift's arrival, and
a release only from the shelf that holds the lift, and a lapsed hold that leaves a shelf only once
its platform is seen in; the bowl kept across a restart."""
import json
import threading

import pytest

from lift_node.bowl import LiftSchedule


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def waiting(schedule: LiftSchedule, shelf: int, prescription_id: str) -> threading.Thread:
    thread = threading.Thread(target=schedule.wait_turn, args=(shelf, prescription_id), daemon=True)
    thread.start()
    return thread


def platforms_in(shelf: int) -> bool:
    return True


def test_the_hold_runs_from_the_arrival_not_from_the_turn():
    clock = Clock()
    schedule = LiftSchedule(platforms_in, hold_timeout_s=120.0, clock=clock)
    assert schedule.wait_turn(1, "RX-1") == 0
    clock.now = 100.0  # a long way to shelf 1
    schedule.arrived(1)
    other = waiting(schedule, 2, "RX-1")
    clock.now = 150.0  # shelf 1 pours: 50 s since the lift arrived
    other.join(0.3)
    assert other.is_alive() and schedule.held_by == 1
    assert schedule.release(1, "RX-1/0/0/0", "Chinese Angelica", 3.0)
    other.join(2.0)
    assert not other.is_alive() and schedule.held_by == 2
    assert (schedule.bowl.prescription_id, schedule.bowl.dose_ids, schedule.bowl.grams) == ("RX-1", ["RX-1/0/0/0"], [3.0])


def test_a_hold_never_released_lapses_and_its_late_release_is_refused():
    clock = Clock()
    schedule = LiftSchedule(platforms_in, hold_timeout_s=120.0, clock=clock)
    schedule.wait_turn(1, "RX-1")
    schedule.arrived(1)
    other = waiting(schedule, 2, "RX-1")
    clock.now = 121.0  # shelf 1 went quiet
    other.join(2.0)
    assert not other.is_alive() and schedule.held_by == 2
    assert not schedule.release(1, "RX-1/0/0/0", "Chinese Angelica", 3.0)  # the shelf hears it (sequence)
    assert schedule.bowl.dose_ids == []


def test_a_lapsed_hold_keeps_the_lift_while_the_holders_platform_is_out():
    clock = Clock()
    platform_in = {1: False}
    schedule = LiftSchedule(platform_in.get, hold_timeout_s=120.0, clock=clock)
    schedule.wait_turn(1, "RX-1")
    schedule.arrived(1)
    kept = []
    other = threading.Thread(target=schedule.wait_turn, args=(2, "RX-1"),
                             kwargs={"blocked": kept.append}, daemon=True)
    other.start()
    clock.now = 500.0  # shelf 1 went quiet with its platform out over the bowl
    other.join(0.5)
    assert other.is_alive() and schedule.held_by == 1
    assert kept == [1]  # told once, not at every look
    platform_in[1] = True  # homed again: the platform is back on its retracted switch
    other.join(2.0)
    assert not other.is_alive() and schedule.held_by == 2
    assert kept == [1]


def test_the_hold_does_not_lapse_while_the_lift_is_still_on_its_way():
    clock = Clock()
    schedule = LiftSchedule(platforms_in, hold_timeout_s=120.0, clock=clock)
    schedule.wait_turn(1, "RX-1")
    other = waiting(schedule, 2, "RX-1")
    clock.now = 300.0  # the way to shelf 1 took long: a stall, homing again, the move once more
    other.join(0.5)
    assert other.is_alive() and schedule.held_by == 1  # shelf 1 waits at A, its platform in
    schedule.arrived(1)
    clock.now = 350.0
    other.join(0.3)
    assert other.is_alive() and schedule.held_by == 1  # 50 s since the lift got there
    clock.now = 421.0
    other.join(2.0)
    assert not other.is_alive() and schedule.held_by == 2


def test_a_bowl_taken_away_leaves_a_clean_one_for_the_next_prescription():
    schedule = LiftSchedule(platforms_in, clock=Clock())
    assert not schedule.exchanged("RX-1")  # no bowl yet
    schedule.wait_turn(1, "RX-1")
    schedule.release(1, "RX-1/0/0/0", "Chinese Angelica", 3.0)
    first = schedule.bowl
    assert not schedule.exchanged("RX-0") and schedule.bowl is first  # not the bowl on the lift
    assert schedule.exchanged("RX-1")
    clean = schedule.bowl
    assert clean.bowl_id != first.bowl_id and (clean.prescription_id, clean.dose_ids, clean.total_g) == ("", [], 0.0)
    assert not schedule.exchanged("")  # a clean bowl is taken for no prescription
    schedule.wait_turn(2, "RX-2")
    assert schedule.bowl is clean and clean.prescription_id == "RX-2"
    schedule.release(2, "RX-2/0/0/0", "Barbary Wolfberry", 2.0)
    schedule.wait_turn(1, "RX-3")  # a prescription whose bowl was not confirmed taken away gets a new one all the same
    assert schedule.bowl is not clean and schedule.bowl.prescription_id == "RX-3"


def test_the_bowl_outlives_a_restart_through_its_state():
    schedule = LiftSchedule(platforms_in)
    assert schedule.state() == {"bowls": 0, "bowl": None}
    schedule.wait_turn(1, "RX-1")
    schedule.release(1, "RX-1/0/0/0", "Chinese Angelica", 3.0)
    restarted = LiftSchedule(platforms_in)
    restarted.restore(json.loads(json.dumps(schedule.state())))  # as the state file keeps it
    bowl = restarted.bowl
    assert (bowl.bowl_id, bowl.prescription_id, bowl.dose_ids, bowl.grams) == ("bowl_1", "RX-1", ["RX-1/0/0/0"], [3.0])
    restarted.wait_turn(2, "RX-1")  # the prescription's next dose goes on in the same bowl
    restarted.release(2, "RX-1/1/0/0", "Radix Glehniae", 2.0)
    assert restarted.bowl.bowl_id == "bowl_1" and restarted.bowl.total_g == 5.0
    assert restarted.exchanged("RX-1") and restarted.bowl.bowl_id == "bowl_2"


@pytest.mark.parametrize("state", [None, [], {"bowl": None}, {"bowls": "one", "bowl": None},
                                   {"bowls": 1, "bowl": {"bowl_id": "bowl_1", "grams": [3.0]}},
                                   {"bowls": 1, "bowl": {"bowl_id": "bowl_1", "lid": True}},
                                   {"bowls": 1, "bowl": {"bowl_id": 1}}])
def test_state_that_is_not_a_lifts_bowl_is_refused_and_nothing_changes(state):
    schedule = LiftSchedule(platforms_in)
    with pytest.raises(ValueError):
        schedule.restore(state)
    assert schedule.state() == {"bowls": 0, "bowl": None}
