"""Which status answers a submission. The order already under an id goes on publishing its
progress while a copy of it is submitted; only the master's refusal answers the copy."""
import pytest

from dispense_msgs.msg import PrescriptionStatus as S
from dispense_tools import cli


class Arrivals:
    """A session whose every spin delivers the next status, as the master would publish them."""

    def __init__(self, statuses: list, arriving: list):
        self.statuses, self.arriving = statuses, list(arriving)

    def spin_until(self, done, timeout_s: float) -> bool:
        while not done():
            if not self.arriving:
                return False
            self.statuses.append(self.arriving.pop(0))
        return True


def status(state: int, code: str = "") -> S:
    return S(prescription_id="RX-1", state=state, code=code)


def test_a_new_id_is_answered_by_its_first_status():
    statuses = []
    session = Arrivals(statuses, [status(S.ACCEPTED), status(S.IN_PROGRESS)])
    assert cli._answer_to_submission(session, statuses, "RX-1", 0, 5.0).state == S.ACCEPTED


def test_a_copy_is_answered_by_the_refusal_not_by_the_order_progress_that_comes_first():
    statuses = [status(S.ACCEPTED), status(S.IN_PROGRESS)]
    session = Arrivals(statuses, [status(S.IN_PROGRESS), status(S.ACCEPTED, "WAITING_FOR_LIFT"),
                                  status(S.REJECTED, "DUPLICATE_PRESCRIPTION")])
    answer = cli._answer_to_submission(session, statuses, "RX-1", 2, 5.0)
    assert (answer.state, answer.code) == (S.REJECTED, "DUPLICATE_PRESCRIPTION")


def test_a_copy_whose_order_history_comes_late_is_still_answered_by_the_refusal():
    statuses = []  # the order's latched statuses had not come when the copy was published
    session = Arrivals(statuses, [status(S.ACCEPTED), status(S.IN_PROGRESS),
                                  status(S.REJECTED, "DUPLICATE_PRESCRIPTION")])
    assert cli._answer_to_submission(session, statuses, "RX-1", 0, 5.0).code == "DUPLICATE_PRESCRIPTION"


def test_no_answer_names_the_prescription():
    statuses = [status(S.IN_PROGRESS)]
    session = Arrivals(statuses, [status(S.IN_PROGRESS), status(S.DONE)])
    with pytest.raises(cli.CliError, match="no status for RX-1") as err:
        cli._answer_to_submission(session, statuses, "RX-1", 1, 5.0)
    assert err.value.code == cli.EXIT_NO_CELL
