"""A shelf weighing controller's firmware driven through ShelfWeigherDriver, over a pty and in
process."""
import dataclasses
import threading

import pytest

from dispense_common import errors
from dispense_common.device import SerialBackend, SimBackend
from dispense_common.errors import DeviceError
from shelf_weigher_node.driver import DoseResult, ShelfWeigherDriver, weight_sample
from sim_hardware.pty_host import PtyHost
from sim_hardware.shelf_firmware import ShelfFirmware
from tests.ros_graph import wait_until

pytestmark = pytest.mark.timeout(60)

SEED = 3
SLOTS = [{"tag": f"M{i}", "powder": "reference", "stock_g": 100.0} for i in (1, 2, 3)]


def shelf_firmware():
    return ShelfFirmware(1, SLOTS, seed=SEED)


def at_gallipot(shelf: ShelfWeigherDriver, slot: int = 2) -> None:
    shelf.home()
    shelf.move_to(slot)
    shelf.extend()
    shelf.tare()


def dose_and_pour(shelf: ShelfWeigherDriver) -> list:
    out = [shelf.home(), shelf.move_to(2), shelf.read_tag(), shelf.extend(), shelf.tare()]
    out.append(shelf.dose(3.0, "coarse_fine", "rx1"))
    out += [shelf.retract(), shelf.move_to(0), shelf.extend(), shelf.pour("rx1"), shelf.retract(), shelf.status()]
    return out


def test_same_results_over_pty_and_in_process():
    firmware = shelf_firmware()
    with ShelfWeigherDriver(SimBackend(firmware)) as shelf:
        local = dose_and_pour(shelf)
    local_truth = firmware.truth()

    firmware = shelf_firmware()
    with PtyHost({"shelf": firmware}, rate=50.0) as host:
        with ShelfWeigherDriver(SerialBackend(host.ports["shelf"])) as shelf:
            assert shelf.identity.extra == {"shelf": "1", "slots": "3"}
            remote = dose_and_pour(shelf)
        remote_truth = host.call(firmware.truth)

    assert remote[:-1] == local[:-1]
    # The idle load cell keeps sampling while the pty host's clock runs between commands, so
    # only the status' reading may differ, by noise.
    assert dataclasses.replace(remote[-1], grams=0.0) == dataclasses.replace(local[-1], grams=0.0)
    assert remote[-1].grams == pytest.approx(local[-1].grams, abs=0.05)
    dose = local[5]
    assert isinstance(dose, DoseResult) and dose.grams == pytest.approx(3.0, abs=0.2)
    assert [d["destination"] for d in remote_truth] == [d["destination"] for d in local_truth] == ["spoon", "bowl"]
    # Equal but for float rounding: the commands started at other absolute times.
    assert [d["true_g"] for d in remote_truth] == pytest.approx([d["true_g"] for d in local_truth], abs=1e-9)


def test_dose_reports_weight_telemetry():
    with ShelfWeigherDriver(SimBackend(shelf_firmware())) as shelf:
        at_gallipot(shelf)
        shelf.set_rates(sps=80, telemetry_hz=20)
        samples = []
        shelf.dose(2.0, "constant", "rx2", on_event=lambda e: e.name == "W" and samples.append(weight_sample(e)))
    assert len(samples) > 20
    assert samples[-1].grams > samples[0].grams + 1.0


# The no-gain watchdog (no_gain_s, default 10 s) is the firmware's; timeout_s is the host's own.
@pytest.mark.parametrize("dose_args, after", [({}, "10 s"), ({"timeout_s": 120.0, "no_gain_s": 3}, "3 s")])
def test_empty_gallipot_fails_with_the_reading_after_the_no_gain_watchdog(dose_args, after):
    firmware = shelf_firmware()
    with ShelfWeigherDriver(SimBackend(firmware)) as shelf:
        at_gallipot(shelf)
        firmware.inject("empty", slot=2)
        with pytest.raises(DeviceError) as info:
            shelf.dose(2.0, "coarse_fine", "rx3", **dose_args)
    assert info.value.code == errors.EMPTY and "grams" in info.value.fields and after in str(info.value)


def test_unreadable_tag_is_a_nak():
    firmware = shelf_firmware()
    with ShelfWeigherDriver(SimBackend(firmware)) as shelf:
        shelf.home()
        shelf.move_to(1)
        firmware.inject("tag_unreadable", slot=1)
        with pytest.raises(DeviceError) as info:
            shelf.read_tag()
    assert info.value.code == errors.TAG_UNREADABLE


def test_disconnect_mid_dose_delivers_exactly_once_over_pty():
    firmware = shelf_firmware()
    with PtyHost({"shelf": firmware}, rate=20.0) as host:
        with ShelfWeigherDriver(SerialBackend(host.ports["shelf"], reconnect_timeout_s=3.0)) as shelf:
            at_gallipot(shelf)
            outcome, dosing = {}, threading.Event()
            # Unplugged from the dose's first reading, not after a fixed sleep: under load the host loses pace.
            thread = threading.Thread(target=lambda: outcome.setdefault("dose", shelf.dose(
                3.0, "coarse_fine", "rx4", on_event=lambda e: e.name == "W" and dosing.set())))
            thread.start()
            assert dosing.wait(10)
            host.disconnect("shelf", down_s=0.2)  # the dose (0.87 s wall) goes on meanwhile
            thread.join(timeout=20)
            # The reader counts a reconnect just after the port is back, which the outcome may beat.
            assert wait_until(lambda: shelf.backend.link.stats["reconnects"] == 1, 5.0)
        [delivery] = host.call(firmware.truth)
    assert delivery["dose"] == "rx4" and outcome["dose"].extra["dose"] == "rx4"


def test_estop_during_dose_over_pty():
    firmware = shelf_firmware()
    with PtyHost({"shelf": firmware}, rate=10.0) as host:  # a 5 g dose lasts ~2.5 s of wall time
        with ShelfWeigherDriver(SerialBackend(host.ports["shelf"])) as shelf:
            at_gallipot(shelf)
            outcome, poured = {}, threading.Event()

            def on_event(event):
                if event.name == "W" and weight_sample(event).grams >= 0.5:
                    poured.set()

            def dose():
                try:
                    shelf.dose(5.0, "constant", "rx5", on_event=on_event)
                except DeviceError as exc:
                    outcome["error"] = exc
            thread = threading.Thread(target=dose)
            thread.start()
            # Stopped once powder has fallen (0.3 s wall in), not after a fixed sleep: under load
            # the host loses pace, and an ESTOP before the first grams left nothing to stop.
            assert poured.wait(20)
            shelf.estop()
            thread.join(timeout=10)
            assert outcome["error"].code == errors.ESTOP
            assert shelf.status().state == "estop"
            with pytest.raises(DeviceError) as info:
                shelf.retract()
            assert info.value.code == errors.ESTOP
            shelf.reset()
            assert shelf.status().state == "idle"
        [partial] = host.call(firmware.truth)
    assert 0.0 < partial["true_g"] < 5.0
