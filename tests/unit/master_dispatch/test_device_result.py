"""How the master reads a device action's answer (master_node.node.device_result)."""
import pytest
from action_msgs.msg import GoalStatus

from dispense_common import errors
from dispense_common.ledger import Ledger
from dispense_msgs.action import DispenseFromGallipot
from master_node.dispatcher import Dispatcher
from master_node.formulary import Formulary
from master_node.node import device_result
from master_node.planning import Goal

Result = DispenseFromGallipot.Result


@pytest.fixture
def dispatcher(tmp_path):
    formulary, ledger = Formulary(str(tmp_path / "f.sqlite")), Ledger(str(tmp_path / "l.sqlite"))
    yield Dispatcher(formulary, ledger, lambda s: None, lambda r: None, lambda g: None)
    formulary.close()
    ledger.close()


GOAL = Goal(dose_id="RX-1/0/0/0", prescription_id="RX-1", kind="granules", queue="shelf_1", item_index=0,
            packet_index=0, part=0, medicine_code="DANGGUI", medicine="Chinese Angelica",
            container="shelf_1/slot_1", expected_tag="GP-S1-1", shelf=1, slot=1, target_g=1.0,
            tolerance_g=0.2, first_packet=True, last_packet=True)


@pytest.mark.parametrize("status", [GoalStatus.STATUS_ABORTED, GoalStatus.STATUS_UNKNOWN, GoalStatus.STATUS_CANCELED])
def test_a_goal_ended_without_a_result_is_of_unknown_outcome_not_0_g(dispatcher, status):
    """rclpy aborts the goal of an execute callback that raised with an empty result."""
    got = device_result(GOAL, status, Result(), dispatcher.unsent_result, 1.0, 2.0)
    assert got.error_code == errors.DISCONNECTED and "check the bowl" in got.error_msg
    assert f"status {status}" in got.error_msg


def test_a_device_error_and_a_success_are_taken_as_they_come(dispatcher):
    failed = device_result(GOAL, GoalStatus.STATUS_ABORTED, Result(error_code=Result.STALL, error_msg="jam"),
                           dispatcher.unsent_result, 1.0, 2.0)
    assert failed.error_code == Result.STALL and failed.error_msg == "jam"
    done = device_result(GOAL, GoalStatus.STATUS_SUCCEEDED, Result(measured_g=1.02, device_time_s=30.0),
                         dispatcher.unsent_result, 1.0, 2.0)
    assert done.error_code == 0 and done.measured_g == 1.02 and done.device == "/shelf_1" and done.end == 2.0
