"""A shelf's scale check: a load cell whose span has moved fails against a test weight and takes
the shelf out of service; adjusted to the weight it passes, and the shelf serves again once the
weight is off the spoon. A restarted shelf whose last check on record failed stays out of
service, and on a schedule a device serves only with a recent passing check. The claw cell's
pan is checked the same way. One device node over its simulated
controller in process, on a domain of its own."""
import time

import pytest
from rclpy.parameter import Parameter

from claw_cell_node.node import ClawCellNode
from dispense_common import scale_check, signing
from dispense_msgs.action import DispenseFromGallipot, FillPacketWithHerb
from dispense_msgs.msg import DeviceStatus
from dispense_msgs.srv import CheckScale
from shelf_weigher_node.node import ShelfWeigherNode
from tests.graph.sim_device import active_device, dose, fill
from tests.ros_graph import wait_until

pytestmark = pytest.mark.timeout(120)


def request(device, grams: float, adjust: bool = False, request_id: str = "") -> CheckScale.Request:
    return CheckScale.Request(device=device.get_namespace(), reference_g=grams, adjust=adjust, operator_id="op_wu",
                              request_id=request_id)


def check(device, grams: float, adjust: bool = False):
    return device.scale._check(request(device, grams, adjust), CheckScale.Response())


def test_a_load_cell_out_of_span_fails_its_check_until_adjusted_to_the_test_weight(tmp_path):
    with active_device(ShelfWeigherNode, "/shelf_1", "shelf_1", tmp_path, sim_rate=20.0,
                       require_signatures=False) as shelf:
        firmware = shelf.backend.firmware
        firmware.inject("loadcell_span", fraction=0.01)  # the cell reads 1 % heavy since ...
        shelf.driver.tare()  # ... before the last dose tared the spoon
        shelf._spoon.tared()
        assert not check(shelf, 20.0).success, "below 5 % of the 1 kg cell"
        firmware.inject("test_weight", grams=100.0)
        failed = check(shelf, 100.0)
        assert not failed.success and failed.reading_g == pytest.approx(101.0, abs=0.05)
        assert failed.tolerance_g == pytest.approx(0.1)
        assert failed.message.endswith("(within 0.10 g): FAILED (by op_wu)")
        assert shelf.state == DeviceStatus.FAULT and "out of tolerance" in shelf.last_error

        adjusted = check(shelf, 100.0, adjust=True)
        assert adjusted.success and adjusted.reading_g == pytest.approx(100.0, abs=0.03), adjusted.message
        assert "adjusted from 101.0" in adjusted.message and "out of tolerance" not in shelf.last_error
        firmware.inject("test_weight", grams=-100.0)
        assert wait_until(lambda: shelf.state != DeviceStatus.FAULT, 30.0), shelf.last_error
        assert "passed" in shelf.diagnostic_values()["last scale check"]
        checks = (tmp_path / "shelf_1_shelf_weigher.scale_checks.jsonl").read_text().splitlines()
        assert len(checks) == 2 and '"passed": false' in checks[0] and '"passed": true' in checks[1]
        shelf.trigger_deactivate()


def test_a_shelf_whose_last_check_failed_stays_out_of_service_after_a_restart(tmp_path):
    scale_check.CheckLog(tmp_path / "shelf_1_shelf_weigher.scale_checks.jsonl").add(
        scale_check.ScaleCheck(100.0, 100.4, 0.1, "op_wu", None, 1.0))
    with active_device(ShelfWeigherNode, "/shelf_1", "shelf_1", tmp_path, sim_rate=20.0,
                       require_signatures=False) as shelf:
        assert shelf.state == DeviceStatus.FAULT and "read 100.40 g" in shelf.last_error
        shelf.trigger_deactivate()


def test_on_a_schedule_a_device_serves_only_with_a_recent_passing_check(tmp_path):
    scale_check.CheckLog(tmp_path / "shelf_1_shelf_weigher.scale_checks.jsonl").add(
        scale_check.ScaleCheck(100.0, 100.02, 0.1, "op_wu", None, time.time() - 25 * 3600.0))
    with active_device(ShelfWeigherNode, "/shelf_1", "shelf_1", tmp_path, sim_rate=20.0,
                       require_signatures=False, scale_check_interval_h=24.0) as shelf:
        assert shelf.state == DeviceStatus.FAULT, "a day and an hour since the last check"
        assert "over 24 h ago" in shelf.last_error and "dispense check-scale shelf_1" in shelf.last_error
        refused = dose(shelf, "RX-S/0/0/0")  # sent by hand: the master sends a faulted shelf nothing
        assert refused.error_code == DispenseFromGallipot.Result.LOADCELL_FAULT and refused.measured_g == 0.0
        assert refused.error_msg.startswith("not dispensed: shelf 1: the last scale check passed")
        assert shelf.diagnostic_values()["next scale check due"] < time.strftime("%Y-%m-%d %H:%M")
        shelf.backend.firmware.inject("test_weight", grams=100.0)
        assert check(shelf, 100.0).success
        shelf.backend.firmware.inject("test_weight", grams=-100.0)
        assert wait_until(lambda: shelf.state != DeviceStatus.FAULT, 30.0), shelf.last_error
        assert wait_until(lambda: abs(shelf.driver.status().grams) < 0.05, 10.0)  # the weight is off
        shelf.sequence.bring_bowl, shelf.sequence.release_bowl = lambda *a: None, lambda *a: True  # no lift here
        served = dose(shelf, "RX-S/1/0/0")
        assert served.error_code == 0 and served.measured_g == pytest.approx(2.0, abs=0.2), served.error_msg
        assert shelf.diagnostic_values()["next scale check due"] == time.strftime(
            "%Y-%m-%d %H:%M", time.localtime(shelf.scale.last.time + 24 * 3600.0))
        shelf.scale._judge_due()  # the schedule's timer, before the next check is due
        assert shelf.state != DeviceStatus.FAULT
        shelf.set_parameters([Parameter("scale_check_interval_h", value=1e-5)])  # 36 ms
        time.sleep(0.1)
        shelf.scale._judge_due()
        assert shelf.state == DeviceStatus.FAULT and "one is due every 1e-05 h" in shelf.last_error
        shelf.trigger_deactivate()


def test_the_claw_cells_pan_is_checked_and_adjusted_the_same_way(tmp_path):
    with active_device(ClawCellNode, "/claw_cell", "claw_cell", tmp_path, sim_rate=60.0,
                       require_signatures=False) as cell:
        firmware = cell.backend.firmware
        firmware.inject("loadcell_span", fraction=-0.02)  # the pan's cell reads 2 % light since ...
        cell.driver.tare()  # ... before the last packet
        assert "take one of 250 to 5000 g" in check(cell, 100.0).message
        firmware.inject("test_weight", grams=500.0)
        failed = check(cell, 500.0)
        assert not failed.success and failed.reading_g == pytest.approx(490.0, abs=0.3)
        assert cell.state == DeviceStatus.FAULT and "out of tolerance" in cell.last_error
        refused = fill(cell, "RX-C/0/0/0", 9.4)  # sent by hand: the master sends a faulted cell nothing
        assert refused.error_code == FillPacketWithHerb.Result.LOADCELL_FAULT and refused.grasps == 0
        assert "not dispensed: claw cell" in refused.error_msg and cell.driver.status().open == "-"
        adjusted = check(cell, 500.0, adjust=True)
        assert adjusted.success and adjusted.tolerance_g == pytest.approx(0.5), adjusted.message
        firmware.inject("test_weight", grams=-500.0)
        assert cell.state != DeviceStatus.FAULT and "passed" in cell.diagnostic_values()["last scale check"]
        assert abs(cell.driver.weigh().grams) <= 0.3
        cell.trigger_deactivate()


def test_with_authentication_on_a_check_is_signed_for_this_device_and_used_once(tmp_path):
    private, _ = signing.make_key_pair(tmp_path / "keys", "op_wu")
    key = signing.load_private_key(private)
    with active_device(ShelfWeigherNode, "/shelf_1", "shelf_1", tmp_path, sim_rate=20.0,
                       trusted_keys=str(tmp_path / "keys")) as shelf:
        shelf.backend.firmware.inject("test_weight", grams=100.0)

        def signed(req):
            req.signature = signing.sign(req, key, "op_wu", kind="check_scale")
            return req
        unsigned = shelf.scale._check(request(shelf, 100.0, True, "check_scale/1"), CheckScale.Response())
        assert not unsigned.success and "authentication failed: the check_scale is not signed" in unsigned.message
        other = signed(request(shelf, 100.0, True, "check_scale/2"))
        other.device = "/shelf_2"
        other = signed(other)
        assert "the request is for '/shelf_2', not /shelf_1" in shelf.scale._check(other, CheckScale.Response()).message
        first = signed(request(shelf, 100.0, False, "check_scale/3"))
        assert shelf.scale._check(first, CheckScale.Response()).success
        replayed = shelf.scale._check(first, CheckScale.Response())
        assert not replayed.success and "authentication failed" in replayed.message
        assert len((tmp_path / "shelf_1_shelf_weigher.scale_checks.jsonl").read_text().splitlines()) == 1
        shelf.trigger_deactivate()
