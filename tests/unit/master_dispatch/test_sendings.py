"""Which answer to a goal sent more than once the master acts on (master_node.sendings)."""
from types import SimpleNamespace

from master_node.sendings import FOLLOW, IGNORE, REFUSED, GoalSendings, StopWait

GOAL = SimpleNamespace(dose_id="RX-1/0/0/0", queue="shelf_1")
DOSE = GOAL.dose_id


def sent_twice() -> GoalSendings:
    s = GoalSendings()
    s.sent(GOAL, now=0.0)
    assert s.overdue(now=6.0, timeout_s=5.0) == [GOAL]
    s.sent(GOAL, now=6.0)
    return s


def test_one_sending_is_followed_or_refused_as_answered():
    s = GoalSendings()
    s.sent(GOAL, now=0.0)
    assert s.overdue(now=4.0, timeout_s=5.0) == []
    assert s.answered(DOSE, accepted=True) == FOLLOW
    assert s.overdue(now=100.0, timeout_s=5.0) == []  # an accepted goal is not sent again
    s = GoalSendings()
    s.sent(GOAL, now=0.0)
    assert s.answered(DOSE, accepted=False) == REFUSED


def test_a_late_refusal_waits_for_the_answer_to_the_sending_after_it():
    # The first sending is refused late; the second is accepted and dispenses: that is the record.
    s = sent_twice()
    assert s.answered(DOSE, accepted=False) == IGNORE
    assert s.answered(DOSE, accepted=True) == FOLLOW


def test_a_refusal_of_every_sending_is_one_refusal():
    s = sent_twice()
    assert s.answered(DOSE, accepted=False) == IGNORE
    assert s.answered(DOSE, accepted=False) == REFUSED


def test_after_one_sending_is_accepted_the_others_answers_change_nothing():
    s = sent_twice()
    assert s.answered(DOSE, accepted=True) == FOLLOW
    assert s.answered(DOSE, accepted=True) == IGNORE
    s = sent_twice()
    assert s.answered(DOSE, accepted=True) == FOLLOW
    assert s.answered(DOSE, accepted=False) == IGNORE


def test_a_refusal_while_the_goal_waits_to_be_sent_again_is_not_its_answer():
    s = GoalSendings()
    s.sent(GOAL, now=0.0)
    assert s.overdue(now=6.0, timeout_s=5.0) == [GOAL]  # in the outbox, not sent yet
    assert s.answered(DOSE, accepted=False) == IGNORE
    s.sent(GOAL, now=6.5)
    assert s.answered(DOSE, accepted=False) == REFUSED


def test_answers_after_the_dose_is_recorded_are_ignored():
    s = sent_twice()
    s.finished(DOSE)  # e.g. its device went out of service while the goal waited
    assert s.answered(DOSE, accepted=True) == IGNORE
    assert s.answered(DOSE, accepted=True) == IGNORE
    assert s.overdue(now=100.0, timeout_s=5.0) == []


def test_in_progress_names_each_dose_sent_until_it_is_recorded():
    s = GoalSendings()
    s.sent(GOAL, now=0.0)
    assert s.in_progress() == {DOSE: GOAL}
    assert s.answered(DOSE, accepted=True) == FOLLOW
    assert s.in_progress() == {DOSE: GOAL}  # accepted: its result is still to come
    s.finished(DOSE)
    assert s.in_progress() == {}


def test_a_stopping_master_gives_up_only_on_goals_whose_server_stays_gone():
    herb_goal = SimpleNamespace(dose_id="RX-2/0/0/0", queue="claw_cell")
    in_progress = {DOSE: GOAL, herb_goal.dose_id: herb_goal}
    ready = {"shelf_1": True, "claw_cell": True}
    wait = StopWait(gone_s=1.0)
    assert wait.still_waiting(in_progress, ready.get, now=0.0) == (in_progress, set())
    ready["shelf_1"] = False
    assert wait.still_waiting(in_progress, ready.get, now=0.5) == (in_progress, set())
    ready["shelf_1"] = True  # back (a blip in discovery): the wait starts again
    assert wait.still_waiting(in_progress, ready.get, now=1.2) == (in_progress, set())
    ready["shelf_1"] = False
    assert wait.still_waiting(in_progress, ready.get, now=1.4) == (in_progress, set())
    left, gone = wait.still_waiting(in_progress, ready.get, now=2.4)
    assert left == {herb_goal.dose_id: herb_goal} and gone == {DOSE}
    # Given up once: not named again, nor waited for, while the sendings still hold it.
    assert wait.still_waiting(in_progress, ready.get, now=3.0) == ({herb_goal.dose_id: herb_goal}, set())
