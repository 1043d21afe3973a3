"""The pty host itself: ports, clock, hooks, the command line."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from dispense_common.device import SerialBackend
from sim_hardware.pty_host import PtyHost
from tests.ros_graph import wait_until
from tests.unit.serial.fake_firmware import FakeFirmware

pytestmark = pytest.mark.timeout(30)


def test_ports_are_stable_symlinks_to_ptys_and_listed_in_the_ports_file(tmp_path):
    ports_file = tmp_path / "ports.json"
    host = PtyHost({"a": FakeFirmware(1), "b": FakeFirmware(2)}, rate=10.0, link_dir=tmp_path / "by-id",
                   ports_file=ports_file)
    host.start()
    try:
        assert json.loads(ports_file.read_text()) == host.ports
        first = os.path.realpath(host.ports["a"])
        assert first.startswith("/dev/pts/")
        with SerialBackend(host.ports["a"]) as a, SerialBackend(host.ports["b"]) as b:
            assert a.request("ECHO", who="a") == {"who": "a"}
            assert b.request("ECHO", who="b") == {"who": "b"}
        host.disconnect("a", down_s=2.0)  # gone when disconnect returns; down long, as a loaded test looks late
        assert not os.path.exists(host.ports["a"])
        assert wait_until(lambda: os.path.exists(host.ports["a"]), 10.0)
        with SerialBackend(host.ports["a"]) as a:  # a fresh pty behind the same path
            assert a.request("ECHO", who="a again") == {"who": "a again"}
    finally:
        host.stop()
    assert not ports_file.exists() and not os.path.exists(host.ports["a"])


def test_clock_is_paced_by_rate_and_ticks_call_the_hook():
    ticks = []
    host = PtyHost({"a": FakeFirmware(1)}, rate=20.0, on_tick=ticks.append)
    start = time.monotonic()  # the pacing starts after this
    with host:
        time.sleep(1.0)
        # All three between the same two ticks: read here, under load they drift apart.
        now, count, at = host.call(lambda: (host.sim_time, len(ticks), time.monotonic()))
    assert now == pytest.approx(20.0 * (at - start), rel=0.2)
    assert ticks[:3] == pytest.approx([1 / 80, 2 / 80, 3 / 80])
    assert count == round(now * 80)


def test_call_runs_in_the_host_thread_between_ticks():
    firmware = FakeFirmware(1)
    with PtyHost({"a": firmware}, rate=10.0) as host:
        assert host.call(lambda: firmware.sim_time) == pytest.approx(host.sim_time, abs=0.2)
        with pytest.raises(ValueError):
            host.call(host.corrupt, "a", direction="sideways")


@pytest.mark.parametrize("held", [False, True])
def test_a_held_call_is_not_caught_up_afterwards(held):
    """A plain call's wall time is made up in ticks once it returns (the clock keeps its pace);
    a held one's is not: after it, the clock runs on from where it stood."""
    # 10 x, a pace a loaded 2-core machine keeps; the work is well under the 0.25 s the pacing
    # catches up, with room for scheduling delay
    rate, work_s = 10.0, 0.1
    host = PtyHost({"a": FakeFirmware(1)}, rate=rate)
    start = time.monotonic()  # the pacing starts after this
    with host:
        time.sleep(0.05)
        s0, w0 = host.call(lambda: (host.sim_time, time.monotonic()))
        called = time.monotonic()
        (host.call_held if held else host.call)(time.sleep, work_s)
        call_s = time.monotonic() - called
        if held:
            time.sleep(0.3)  # time to make it up, were it made up
            now, held_s, lag_s = host.call(lambda: (host.sim_time, host.held_s, host.lag_s))
            wall = time.monotonic() - start
            # The clock is never ahead of its pace less the time it stood still or dropped, however
            # the threads are scheduled; made up, the held call would put it ahead by rate * work_s.
            assert now <= rate * (wall - held_s - lag_s) + host.dt
            assert work_s <= held_s <= call_s
        else:
            # Made up: the clock gets back within half the work of its pace since s0. A loaded
            # host falls behind for a while, so that is waited for.
            def behind():
                return host.call(lambda: rate * (time.monotonic() - w0) - (host.sim_time - s0))
            assert wait_until(lambda: behind() < 0.5 * rate * work_s, 5.0), f"lag_s={host.lag_s}"
            assert host.held_s == 0.0


def test_command_line_serves_firmware(tmp_path):
    ports_file = tmp_path / "ports.json"
    spec = 'fake=tests.unit.serial.fake_firmware:FakeFirmware:{"seed": 4}'
    proc = subprocess.Popen([sys.executable, "-m", "sim_hardware.pty_host", "--rate", "10",
                             "--ports-file", str(ports_file), spec],
                            cwd=os.getcwd(), stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    try:
        line = proc.stdout.readline()
        name, _, port = line.strip().partition(": ")
        assert name == "fake" and json.loads(ports_file.read_text()) == {"fake": port}
        with SerialBackend(port) as backend:
            assert backend.request("STATUS")["state"] == "idle"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)  # bounded; a loaded 2-core machine is slow to stop threads
        except subprocess.TimeoutExpired:
            proc.kill()  # nothing is left running, and the test fails
            proc.wait()
            raise
        finally:
            proc.stdout.close()
    assert not ports_file.exists()
