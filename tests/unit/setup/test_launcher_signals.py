"""The launcher's own process (dispense_tools.launcher main) on a stand-in cell (no ROS): the
signals that end a terminal session or a service, and Ctrl-C however often it is pressed, stop
the cell's processes before it exits, so no node is left running with its serial port open."""
import contextlib
import os
import signal
import subprocess
import sys
import time

import pytest

from dispense_tools.launcher import ROOT

# A node stand-in: marks that it is up, and on SIGTERM that it was stopped.
NODE = """
import os, pathlib, signal, sys, time
out = pathlib.Path(MARKER)
signal.signal(signal.SIGTERM, lambda *_: (out.with_suffix(".stopped").touch(), sys.exit(0)))
out.with_suffix(".up").write_text(str(os.getpid()))
while True:
    time.sleep(0.05)
"""


@pytest.mark.parametrize("sigs", [[signal.SIGTERM], [signal.SIGHUP], [signal.SIGINT], [signal.SIGINT] * 2],
                         ids=["SIGTERM", "SIGHUP", "Ctrl-C", "Ctrl-C twice"])
def test_a_stop_signal_stops_every_process_of_the_cell(tmp_path, sigs):
    marker = tmp_path / "node"
    (tmp_path / "cell.yaml").write_text(
        "name: standin\nnodes:\n  - {name: standin, module: standin_node, params: {}}\n")
    env = dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    (tmp_path / "standin_node.py").write_text(NODE.replace("MARKER", repr(str(marker))))
    launcher = subprocess.Popen(
        ["timeout", "-k", "5", "60", sys.executable, "-m", "dispense_tools.launcher",
         "--config", str(tmp_path / "cell.yaml"), "--run-dir", str(tmp_path / "run")],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30.0
        while not marker.with_suffix(".up").exists():
            assert launcher.poll() is None and time.monotonic() < deadline, "the stand-in did not start"
            time.sleep(0.05)
        # `timeout` passes the signal on to the launcher it runs. Ctrl-C pressed twice at once:
        # the second came while the launcher began to stop, and cut the stop short.
        for sig in sigs:
            launcher.send_signal(sig)
        out, _ = launcher.communicate(timeout=30.0)
    finally:
        if launcher.poll() is None:
            launcher.kill()
        up = marker.with_suffix(".up")
        if up.exists() and not marker.with_suffix(".stopped").exists():
            with contextlib.suppress(ProcessLookupError, ValueError):  # left running: the failure below says so
                os.kill(int(up.read_text()), signal.SIGKILL)
    assert launcher.returncode == 0, out
    assert "launcher: cell stopped" in out
    assert marker.with_suffix(".stopped").exists(), out
