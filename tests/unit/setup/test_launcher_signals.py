"""The launcher's own process (dispense_tools.launcher main), and a tool that runs a cell from
its own process (cell_with_client, as the demo does), on a stand-in cell: the signals that end a
terminal session or a service, and Ctrl-C however often it is pressed, stop the cell's processes
before it exits, so no node is left running with its serial port open."""
import contextlib
import os
import signal
import subprocess
import sys
import time

import pytest

from dispense_tools.launcher import ROOT
from tests.ros_graph import fresh_domain_id

# A node stand-in: marks that it is up, and on SIGTERM that it was stopped.
NODE = """
import os, pathlib, signal, sys, time
out = pathlib.Path(MARKER)
signal.signal(signal.SIGTERM, lambda *_: (out.with_suffix(".stopped").touch(), sys.exit(0)))
out.with_suffix(".up").write_text(str(os.getpid()))
while True:
    time.sleep(0.05)
"""


# A tool running the stand-in cell with a client node of its own, until a signal ends it.
TOOL = """
import pathlib, sys, time
from rclpy.node import Node
from std_msgs.msg import String
from dispense_tools.launcher import Launcher, cell_with_client, load_cell

class Client(Node):
    def __init__(self, context):
        super().__init__("standin_client", context=context)
        self.pub = self.create_publisher(String, "standin", 1)

try:
    with cell_with_client(Launcher(load_cell(CELL), pathlib.Path(RUN)), Client, listeners=0, domain_id=DOMAIN):
        while True:
            time.sleep(0.05)
except KeyboardInterrupt as exc:
    print(f"interrupted by {exc}", flush=True)
    sys.exit(130)
"""


def _standin_cell(tmp_path):
    """A cell file of one stand-in node; its marker, and the environment that finds it."""
    marker = tmp_path / "node"
    (tmp_path / "cell.yaml").write_text(
        "name: standin\nnodes:\n  - {name: standin, module: standin_node, params: {}}\n")
    (tmp_path / "standin_node.py").write_text(NODE.replace("MARKER", repr(str(marker))))
    env = dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return tmp_path / "cell.yaml", marker, env


def _signal_when_up(proc, marker, sigs):
    """Send sigs once the stand-in is up; the process's output and return code."""
    try:
        deadline = time.monotonic() + 30.0
        while not marker.with_suffix(".up").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "the stand-in did not start"
            time.sleep(0.05)
        for sig in sigs:
            proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        up = marker.with_suffix(".up")
        if up.exists() and not marker.with_suffix(".stopped").exists():
            with contextlib.suppress(ProcessLookupError, ValueError):  # left running: the failure says so
                os.kill(int(up.read_text()), signal.SIGKILL)
    return out, proc.returncode


@pytest.mark.parametrize("sigs", [[signal.SIGTERM], [signal.SIGHUP], [signal.SIGINT], [signal.SIGINT] * 2],
                         ids=["SIGTERM", "SIGHUP", "Ctrl-C", "Ctrl-C twice"])
def test_a_stop_signal_stops_every_process_of_the_cell(tmp_path, sigs):
    cell, marker, env = _standin_cell(tmp_path)
    # `timeout` passes the signal on to the launcher it runs. Ctrl-C pressed twice at once: the
    # second came while the launcher began to stop, and cut the stop short.
    launcher = subprocess.Popen(
        ["timeout", "-k", "5", "60", sys.executable, "-m", "dispense_tools.launcher",
         "--config", str(cell), "--run-dir", str(tmp_path / "run")],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, code = _signal_when_up(launcher, marker, sigs)
    assert code == 0, out
    assert "launcher: cell stopped" in out
    assert marker.with_suffix(".stopped").exists(), out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=["SIGTERM", "SIGHUP", "Ctrl-C"])
def test_a_tool_running_a_cell_stops_it_when_a_signal_ends_the_tool(tmp_path, sig):
    """`timeout 60 make demo` ended the demo and left every node of its cell running."""
    cell, marker, env = _standin_cell(tmp_path)
    script = (TOOL.replace("CELL", repr(str(cell))).replace("RUN", repr(str(tmp_path / "run")))
              .replace("DOMAIN", str(fresh_domain_id())))
    tool = subprocess.Popen(["timeout", "-k", "5", "60", sys.executable, "-c", script], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out, code = _signal_when_up(tool, marker, [sig])
    assert code == 130, out
    assert f"interrupted by {signal.Signals(sig).name if sig != signal.SIGINT else ''}" in out
    assert marker.with_suffix(".stopped").exists(), out
