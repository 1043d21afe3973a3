"""The serial backend against the pty host, with transport faults injected on the way."""
import os
import threading
import time

import pytest

from dispense_common import errors, protocol
from dispense_common.device import SerialBackend
from dispense_common.errors import DeviceError
from sim_hardware.pty_host import PtyHost
from tests.ros_graph import wait_until
from tests.unit.serial.fake_firmware import FakeFirmware

pytestmark = pytest.mark.timeout(30)

RATE = 20.0  # simulated seconds per wall second: a 1 g fill (4.5 s) takes ~0.23 s


@pytest.fixture
def cell():
    firmware = FakeFirmware(seed=3)
    host = PtyHost({"fake": firmware}, rate=RATE).start()
    backend = SerialBackend(host.ports["fake"], ack_timeout_s=0.2, retries=3, reconnect_timeout_s=3.0,
                            poll_s=0.5)
    backend.open()
    yield host, backend, firmware
    backend.close()
    host.stop()


def executed(host, firmware, name):
    return host.call(lambda: firmware.executed.count(name))


def run_in_thread(fn, *args, **kwargs):
    outcome = {}

    def target():
        try:
            outcome["value"] = fn(*args, **kwargs)
        except Exception as exc:
            outcome["error"] = exc
    thread = threading.Thread(target=target)
    thread.start()
    return thread, outcome


def test_short_and_long_commands(cell):
    host, backend, firmware = cell
    assert backend.request("ECHO", label="two words", x=1.5) == {"label": "two words", "x": "1.5"}
    seen = []
    done = backend.run("FILL", grams=1.0, dose="d1", on_event=seen.append)
    weights = [float(e.fields["grams"]) for e in seen if e.name == "W"]
    assert len(weights) > 100 and weights == sorted(weights)
    [delivery] = host.call(firmware.truth)
    assert delivery["dose"] == "d1" and float(done["grams"]) == pytest.approx(delivery["true_g"], abs=0.005)


def test_nak_names_code_port_and_command(cell):
    host, backend, _ = cell
    with pytest.raises(DeviceError) as info:
        backend.run("FILL", dose="d1")
    assert info.value.code == errors.BAD_ARGUMENT
    assert host.ports["fake"] in str(info.value) and "FILL" in str(info.value)


def test_long_command_failure_raises_its_code(cell):
    _, backend, _ = cell
    with pytest.raises(DeviceError) as info:
        backend.run("JAM")
    assert info.value.code == errors.STALL and "stalled at 12 steps" in str(info.value)


def test_corrupted_command_is_nakked_then_retransmitted(cell):
    host, backend, firmware = cell
    host.corrupt("fake", direction="in")
    assert backend.request("ECHO", a="1") == {"a": "1"}
    assert backend.link.stats["retransmits"] == 1
    assert host.link("fake").stats["bad_frames"] == 1
    assert executed(host, firmware, "ECHO") == 1


def test_corrupted_ack_is_retransmitted_without_executing_twice(cell):
    host, backend, firmware = cell
    host.corrupt("fake", direction="out", match=b" ACK FILL ")
    backend.run("FILL", grams=0.5, dose="d1")
    assert backend.link.stats["bad_frames"] == 1
    assert host.link("fake").stats["duplicates"] == 1
    assert executed(host, firmware, "FILL") == 1
    assert len(host.call(firmware.truth)) == 1


def test_lost_ack_is_retransmitted_without_executing_twice(cell):
    host, backend, firmware = cell
    host.drop("fake", match=b" ACK ECHO ")
    assert backend.request("ECHO", a="1") == {"a": "1"}
    assert backend.link.stats["retransmits"] == 1
    assert executed(host, firmware, "ECHO") == 1


def test_timeout_names_port_and_command(cell):
    host, backend, _ = cell
    host.drop("fake", frames=100, match=b" ACK ECHO ")
    start = time.monotonic()
    with pytest.raises(DeviceError) as info:
        backend.request("ECHO", a="1")
    assert info.value.code == errors.TIMEOUT
    assert info.value.port == host.ports["fake"] and info.value.command == "ECHO"
    assert time.monotonic() - start == pytest.approx(4 * 0.2, abs=0.3)  # 1 try + 3 retries


def test_sequence_gap_is_detected(cell):
    host, backend, _ = cell
    host.drop("fake", frames=3, match=b" TEL W ")
    backend.run("FILL", grams=0.5, dose="d1")
    assert backend.link.stats["gaps"] == 1 and backend.link.stats["lost_frames"] == 3


def test_lost_completion_is_recovered_with_result(cell):
    host, backend, firmware = cell
    host.drop("fake", match=b" DONE FILL ")
    done = backend.run("FILL", grams=0.5, dose="d1")
    assert backend.link.stats["result_queries"] >= 1
    [delivery] = host.call(firmware.truth)
    assert float(done["grams"]) == pytest.approx(delivery["true_g"], abs=0.005)


def test_corrupted_completion_is_recovered_with_result(cell):
    host, backend, firmware = cell
    host.corrupt("fake", direction="out", match=b" DONE FILL ")
    backend.run("FILL", grams=0.5, dose="d1")
    assert backend.link.stats["bad_frames"] == 1 and backend.link.stats["result_queries"] >= 1
    assert executed(host, firmware, "FILL") == 1


def on_first_reading(reading: threading.Event):
    """on_event for FILL: sets `reading` at the first weight reading, so a fault is injected
    while the fill runs, not after a fixed sleep (under load the host loses pace)."""
    return lambda event: event.name == "W" and reading.set()


def test_disconnect_mid_command_gives_outcome_exactly_once(cell):
    host, backend, firmware = cell
    reading = threading.Event()
    thread, outcome = run_in_thread(backend.run, "FILL", grams=2.0, dose="d1", on_event=on_first_reading(reading))
    assert reading.wait(10)
    host.disconnect("fake", down_s=0.2)  # the fill (0.45 s wall) goes on meanwhile
    thread.join(timeout=10)
    assert "value" in outcome, outcome
    # The reader counts a reconnect just after the port is back, which the outcome may beat.
    assert wait_until(lambda: backend.link.stats["reconnects"] == 1, 5.0)
    assert backend.link.stats["disconnects"] == 1
    assert executed(host, firmware, "FILL") == 1
    [delivery] = host.call(firmware.truth)
    assert float(outcome["value"]["grams"]) == pytest.approx(delivery["true_g"], abs=0.005)


def test_completion_during_disconnect_is_fetched_after_reconnect(cell):
    host, backend, firmware = cell
    reading = threading.Event()
    thread, outcome = run_in_thread(backend.run, "FILL", grams=0.5, dose="d1", on_event=on_first_reading(reading))
    assert reading.wait(10)
    host.disconnect("fake", down_s=1.0)
    delivered = []  # the fill (0.11 s wall) ends while the port is down, so its DONE is lost
    assert wait_until(lambda: delivered.extend(host.call(firmware.truth)) or delivered, 10.0)
    assert not os.path.exists(host.ports["fake"]), "the fill ended only after the port was back"
    thread.join(timeout=10)
    assert "value" in outcome, outcome
    assert backend.link.stats["result_queries"] >= 1
    assert executed(host, firmware, "FILL") == 1
    assert len(delivered) == 1 and host.call(firmware.truth) == []


def test_port_gone_too_long_is_disconnected_error(cell):
    host, backend, _ = cell
    backend.link.reconnect_timeout_s = 0.3
    host.disconnect("fake", down_s=3.0)
    time.sleep(0.1)
    with pytest.raises(DeviceError) as info:
        backend.request("ECHO", a="1")
    assert info.value.code == errors.DISCONNECTED and info.value.command == "ECHO"


def test_garbage_between_frames_is_skipped(cell):
    host, backend, _ = cell
    reading = threading.Event()
    # 3 g: 0.68 s wall, so the noise comes while the fill's frames still flow
    thread, outcome = run_in_thread(backend.run, "FILL", grams=3.0, dose="d1", on_event=on_first_reading(reading))
    assert reading.wait(10)
    for noise in (b"\x00\xff\xfe", b"boot v0.1\r\n", b"$$$ 12 ACK\n"):
        time.sleep(0.03)
        host.send_raw("fake", noise)
    thread.join(timeout=10)
    assert "value" in outcome, outcome
    assert backend.link.stats["bad_frames"] >= 2


def send_frame(host, ftype, name, fields):
    """A well-formed frame with a valid CRC, written to the host as if the controller sent it."""
    host.send_raw("fake", protocol.encode(protocol.Frame(0, ftype, name, fields)))


def assert_reader_still_serves(backend):
    # The ECHO reply is written after the injected frame, so it is read after it, too.
    assert backend.request("ECHO", a="1") == {"a": "1"}
    assert backend.link._thread.is_alive()
    assert backend.link.stats["bad_frames"] == 1 and backend.link.stats["disconnects"] == 0


def test_completion_with_non_numeric_req_does_not_end_the_reader(cell):
    host, backend, firmware = cell
    thread, outcome = run_in_thread(backend.run, "FILL", grams=1.0, dose="d1")
    time.sleep(0.05)
    send_frame(host, protocol.DONE, "FILL", {"req": "x1"})
    thread.join(timeout=10)
    assert "value" in outcome, outcome
    assert_reader_still_serves(backend)
    assert executed(host, firmware, "FILL") == 1


def test_id_reply_with_non_numeric_dseq_does_not_end_the_reader(cell):
    host, backend, _ = cell
    send_frame(host, protocol.ACK, "ID", {"device": "fake", "dseq": "zz"})
    assert_reader_still_serves(backend)


def test_reader_survives_any_failure_to_handle_a_frame(cell, monkeypatch):
    host, backend, _ = cell
    frame_event = protocol.frame_event

    def fails_on_boom(frame):
        if frame.name == "BOOM":
            raise RuntimeError("handler bug")
        return frame_event(frame)
    monkeypatch.setattr(protocol, "frame_event", fails_on_boom)
    send_frame(host, protocol.EVT, "BOOM", {})
    assert_reader_still_serves(backend)


def test_timeout_stops_the_controller(cell):
    host, backend, firmware = cell
    with pytest.raises(DeviceError) as info:
        backend.run("FILL", grams=5.0, dose="d1", timeout_s=0.1)  # the fill needs ~1.1 s
    assert info.value.code == errors.TIMEOUT and info.value.command == "FILL" and "0.1 s" in info.value.text
    assert backend.request("STATUS")["state"] == "idle"
    assert host.call(firmware.truth) == []
    backend.run("FILL", grams=0.5, dose="d2")  # not refused as BUSY


def test_added_latency_below_ack_timeout_needs_no_retransmit(cell):
    host, backend, _ = cell
    backend.link.ack_timeout_s = 0.5  # well above the latency, which a loaded machine adds to
    host.set_latency("fake", 0.1)
    start = time.monotonic()
    backend.request("ECHO", a="1")
    assert time.monotonic() - start >= 0.1
    assert backend.link.stats["retransmits"] == 0


def test_latency_beyond_ack_timeout_retransmits_but_executes_once(cell):
    host, backend, firmware = cell
    host.set_latency("fake", 0.3)
    backend.run("FILL", grams=0.5, dose="d1")
    assert backend.link.stats["retransmits"] >= 1
    assert executed(host, firmware, "FILL") == 1


def test_estop_while_busy_fails_the_command_and_latches(cell):
    _, backend, _ = cell
    thread, outcome = run_in_thread(backend.run, "FILL", grams=5.0, dose="d1")
    time.sleep(0.1)
    backend.estop()
    thread.join(timeout=10)
    assert outcome["error"].code == errors.ESTOP
    assert backend.request("STATUS")["state"] == "estop"
    with pytest.raises(DeviceError) as info:
        backend.run("FILL", grams=1.0, dose="d2")
    assert info.value.code == errors.ESTOP
    backend.request("RESET")
    assert backend.request("STATUS")["state"] == "idle"


def test_cancel_stops_the_controller(cell):
    host, backend, firmware = cell
    cancel = threading.Event()
    threading.Timer(0.1, cancel.set).start()
    with pytest.raises(DeviceError) as info:
        backend.run("FILL", grams=5.0, dose="d1", cancel=cancel)
    assert info.value.code == errors.CANCELLED
    assert backend.request("STATUS")["state"] == "idle"
    assert host.call(firmware.truth) == []


def test_telemetry_subscription(cell):
    _, backend, _ = cell
    seen = []
    unsubscribe = backend.subscribe(seen.append)
    backend.run("FILL", grams=0.5, dose="d1")
    unsubscribe()
    count = len(seen)
    backend.run("FILL", grams=0.5, dose="d2")
    assert count > 50 and all(e.kind == "telemetry" for e in seen) and len(seen) == count


def test_new_host_session_is_not_taken_for_retransmissions(cell):
    host, backend, firmware = cell
    backend.request("ECHO", a="1")
    backend.close()
    again = SerialBackend(host.ports["fake"], ack_timeout_s=0.2)
    again.open()  # counts seqs from 1 again
    try:
        assert again.request("ECHO", a="1") == {"a": "1"}
    finally:
        again.close()
    assert executed(host, firmware, "ECHO") == 2


def test_command_damaged_on_every_try_reports_the_nak(cell):
    host, backend, firmware = cell
    host.corrupt("fake", frames=100, direction="in")
    with pytest.raises(DeviceError) as info:
        backend.request("ECHO", a="1")
    assert info.value.code == errors.BAD_CHECKSUM and "4 tries" in str(info.value)
    assert executed(host, firmware, "ECHO") == 0


def reply_to_pending(host, backend, ftype, name, fields):
    """A CRC-valid frame answering the command the backend is waiting on (its seq)."""
    pending = backend.link._jobs if ftype == protocol.ERR else backend.link._waiters
    deadline = time.monotonic() + 5
    while not pending and time.monotonic() < deadline:
        time.sleep(0.005)
    seq = next(iter(pending))
    if ftype == protocol.ERR:
        fields = {"req": str(seq), **fields}
    host.send_raw("fake", protocol.encode(protocol.Frame(seq, ftype, name, fields)))


def test_nak_with_a_code_that_is_not_a_number_is_a_device_error_naming_it(cell):
    host, backend, _ = cell
    host.drop("fake", frames=100, match=b" ACK ECHO ")
    thread, outcome = run_in_thread(backend.request, "ECHO", a="1")
    reply_to_pending(host, backend, protocol.NAK, "ECHO", {"code": "x7", "text": "odd"})
    thread.join(timeout=10)
    error = outcome.get("error")
    assert isinstance(error, DeviceError), outcome
    assert error.code == errors.INTERNAL and "'x7'" in error.text and "odd" in error.text


def test_failed_long_command_with_a_code_that_is_not_a_number_is_a_device_error(cell):
    host, backend, _ = cell
    host.drop("fake", match=b" DONE FILL ")
    thread, outcome = run_in_thread(backend.run, "FILL", grams=1.0, dose="d1")
    reply_to_pending(host, backend, protocol.ERR, "FILL", {"code": "", "text": "jammed"})
    thread.join(timeout=10)
    error = outcome.get("error")
    assert isinstance(error, DeviceError), outcome
    assert error.code == errors.INTERNAL and "''" in error.text and "jammed" in error.text
