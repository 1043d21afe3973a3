"""The in-process simulated backend, the backend factory and typed replies."""
import dataclasses
import threading
import time

import pytest

from dispense_common import errors
from dispense_common.device import Identity, SerialBackend, SimBackend, make_backend, parse_reply
from dispense_common.errors import DeviceError
from lift_node.driver import LiftDriver
from sim_hardware.pty_host import PtyHost
from tests.unit.serial.fake_firmware import FakeFirmware

pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def sim():
    backend = SimBackend(FakeFirmware(seed=3))
    backend.open()
    yield backend
    backend.close()


def test_sim_backend_runs_long_commands_at_full_speed(sim):
    seen = []
    start = time.monotonic()
    done = sim.run("FILL", grams=10.0, dose="d1", on_event=seen.append)  # 45 s simulated
    assert time.monotonic() - start < 5.0
    assert sim.sim_time == pytest.approx(10.0 / 0.22, abs=0.05)
    assert float(done["grams"]) == pytest.approx(10.0, abs=0.3)
    assert len([e for e in seen if e.name == "W"]) > 3000


def test_sim_backend_errors_name_the_device_and_command(sim):
    with pytest.raises(DeviceError) as info:
        sim.run("JAM")
    assert info.value.code == errors.STALL and info.value.port == "sim:fake" and info.value.command == "JAM"
    with pytest.raises(DeviceError) as info:
        sim.request("NOPE")
    assert info.value.code == errors.UNKNOWN_COMMAND


def test_sim_backend_timeout_counts_simulated_seconds(sim):
    with pytest.raises(DeviceError) as info:
        sim.run("FILL", grams=10.0, dose="d1", timeout_s=5.0)
    assert info.value.code == errors.TIMEOUT
    assert sim.sim_time == pytest.approx(5.0, abs=0.1)


def test_sim_backend_cancel(sim):
    cancel = threading.Event()

    def cancel_at_two_grams(event):
        if float(event.fields["grams"]) >= 2.0:
            cancel.set()
    with pytest.raises(DeviceError) as info:
        sim.run("FILL", grams=5.0, dose="d1", on_event=cancel_at_two_grams, cancel=cancel)
    assert info.value.code == errors.CANCELLED
    assert sim.request("STATUS")["state"] == "idle"
    assert sim.firmware.truth() == []


def test_sim_backend_timeout_stops_the_controller(sim):
    with pytest.raises(DeviceError) as info:
        sim.run("FILL", grams=10.0, dose="d1", timeout_s=5.0)
    assert info.value.code == errors.TIMEOUT and info.value.command == "FILL" and "5 s" in info.value.text
    assert sim.request("STATUS")["state"] == "idle"
    assert sim.firmware.truth() == []
    sim.run("FILL", grams=0.5, dose="d2")  # not refused as BUSY


class CoastingFirmware(FakeFirmware):
    """Latches ESTOP but lets the running command finish, like a stop that takes effect late."""

    def handle(self, req_id, name, args):
        if name == "ESTOP":
            self._estop = True
            return {}
        return super().handle(req_id, name, args)


def test_sim_backend_timeout_returns_a_completion_that_beat_the_stop():
    with SimBackend(CoastingFirmware(seed=3)) as backend:
        # 1 g takes 4.55 s: past the 4.0 s limit, within the stop's wait after it
        done = backend.run("FILL", grams=1.0, dose="d1", timeout_s=4.0)
        [delivery] = backend.firmware.truth()
        assert float(done["grams"]) == pytest.approx(delivery["true_g"], abs=0.005)
        assert backend.request("STATUS")["state"] == "idle"  # reset after the stop


def test_sim_backend_with_rate_ticks_continuously():
    started = time.monotonic()
    backend = SimBackend(FakeFirmware(seed=3), rate=20.0)
    backend.open()
    try:
        seen = []
        backend.subscribe(seen.append)
        deadline = time.monotonic() + 10.0
        while backend.sim_time < 2.0 and time.monotonic() < deadline:  # idle time passes too
            time.sleep(0.01)
        assert backend.sim_time >= 2.0
        # paced at 20 x the wall clock, never ahead of it, however loaded the machine is
        assert backend.sim_time <= 20.0 * (time.monotonic() - started) + 0.1
        backend.run("FILL", grams=0.5, dose="d1")
        assert seen and all(e.name == "W" for e in seen)
    finally:
        backend.close()


def test_a_failing_subscriber_does_not_stop_the_controllers_clock():
    backend = SimBackend(FakeFirmware(seed=3), rate=20.0)
    backend.open()
    try:
        def broken(event):
            raise RuntimeError("a node's telemetry handler failed")
        backend.subscribe(broken)
        backend.run("FILL", grams=0.5, dose="d1", timeout_s=30.0)  # telemetry flows meanwhile
        before = backend.sim_time
        deadline = time.monotonic() + 10.0
        while backend.sim_time < before + 1.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert backend.sim_time >= before + 1.0
    finally:
        backend.close()


def fills(backend, targets):
    backend.open()
    try:
        return [backend.run("FILL", grams=g, dose=f"d{i}")["grams"] for i, g in enumerate(targets)]
    finally:
        backend.close()


def test_serial_and_sim_backends_agree_for_the_same_seed():
    targets = [0.3, 0.5, 0.2]
    in_process = fills(SimBackend(FakeFirmware(seed=11)), targets)
    with PtyHost({"fake": FakeFirmware(seed=11)}, rate=20.0) as host:
        over_pty = fills(SerialBackend(host.ports["fake"], ack_timeout_s=0.2), targets)
    assert over_pty == in_process


def test_make_backend_builds_either_kind():
    sim = make_backend("sim", firmware="tests.unit.serial.fake_firmware:FakeFirmware", firmware_args={"seed": 2})
    assert isinstance(sim, SimBackend) and sim.open()["device"] == "fake"
    assert isinstance(make_backend("serial", port="/dev/null-port", ack_timeout_s=0.1), SerialBackend)
    with pytest.raises(ValueError):
        make_backend("usb", port="x")


def test_serial_backend_open_fails_clearly_without_port():
    with pytest.raises(DeviceError) as info:
        SerialBackend("/nonexistent/serial-port").open()
    assert info.value.code == errors.DISCONNECTED and "/nonexistent/serial-port" in str(info.value)


@dataclasses.dataclass(frozen=True)
class Sample:
    grams: float
    steps: int
    stable: bool
    state: str = "idle"
    extra: dict = dataclasses.field(default_factory=dict)


def test_parse_reply_types_fields_and_keeps_the_rest():
    sample = parse_reply(Sample, {"grams": "5.01", "steps": "1200", "stable": "1", "t": "3.5"})
    assert sample == Sample(5.01, 1200, True, "idle", {"t": "3.5"})
    with pytest.raises(DeviceError) as info:
        parse_reply(Sample, {"grams": "5.01", "stable": "1"}, "sim:x", "WEIGH")
    assert info.value.code == errors.BAD_FRAME and "steps" in str(info.value)
    with pytest.raises(DeviceError):
        parse_reply(Sample, {"grams": "heavy", "steps": "1", "stable": "1"})
    assert parse_reply(Identity, {"device": "lift", "fw": "1.0", "proto": "1"}).device == "lift"


def test_driver_refuses_the_wrong_controller():
    with pytest.raises(DeviceError) as info:
        LiftDriver(SimBackend(FakeFirmware(seed=1))).open()
    assert info.value.code == errors.BAD_ARGUMENT and "fake" in str(info.value)
