"""Launcher.stop on stand-in processes (no ROS): the nodes stop first, all at once (the master
records what the device nodes answer as they stop), while the simulated hardware still answers
them (a node stopping makes its mechanism safe), then the simulated hardware, then the recorder,
so the bag keeps what they publish as they stop; and Ctrl-C works again afterwards."""
import signal
import sys
import time

from dispense_tools.launcher import Launcher
from tests.ros_graph import stop

# Writes its label and the time it got SIGTERM, then exits.
CHILD = """
import signal, sys, time
def bye(*_):
    open(sys.argv[2], "a").write(f"{sys.argv[1]} {time.monotonic()}\\n")
    time.sleep(0.3 if sys.argv[1] not in ("sim_hardware", "recorder") else 0.0)  # a node takes a moment
    sys.exit(0)
signal.signal(signal.SIGTERM, bye)
open(sys.argv[2] + "." + sys.argv[1], "w").close()
while True:
    time.sleep(0.05)
"""


def test_nodes_stop_before_the_hardware_the_recorder_last_and_ctrl_c_works_afterwards(tmp_path):
    launcher = Launcher({}, tmp_path)
    out = tmp_path / "stopped.txt"
    try:
        for label in ("sim_hardware", "shelf_1", "master", "recorder"):
            launcher._spawn(label, [sys.executable, "-c", CHILD, label, str(out)])
        deadline = time.monotonic() + 20.0
        while not all((tmp_path / f"stopped.txt.{label}").exists() for label in ("sim_hardware", "shelf_1", "master", "recorder")):
            assert time.monotonic() < deadline, "the stand-ins did not start"
            time.sleep(0.05)
        before = signal.getsignal(signal.SIGINT)
        launcher.stop(grace_s=10.0)
    finally:
        # Left only if something failed before stop cleared them; in sessions of their own,
        # they would otherwise outlive the test.
        for _, proc in launcher.procs:
            stop(proc)
    stopped = dict(line.split() for line in out.read_text().splitlines())
    assert set(stopped) == {"sim_hardware", "shelf_1", "master", "recorder"}
    # Each writes the time it was told to stop and then takes its moment: told after the others ended.
    assert abs(float(stopped["master"]) - float(stopped["shelf_1"])) < 0.25
    assert float(stopped["sim_hardware"]) > max(float(stopped[k]) for k in ("shelf_1", "master")) + 0.25
    assert float(stopped["recorder"]) > float(stopped["sim_hardware"])
    assert signal.getsignal(signal.SIGINT) is before and launcher.procs == []
