"""Launcher.stop on stand-in processes (no ROS): the recorder stops after every other process,
so the bag keeps what they publish as they stop, and Ctrl-C works again afterwards."""
import signal
import sys
import time

from dispense_tools.launcher import Launcher

# Writes its label and the time it got SIGTERM, then exits.
CHILD = """
import signal, sys, time
def bye(*_):
    open(sys.argv[2], "a").write(f"{sys.argv[1]} {time.monotonic()}\\n")
    time.sleep(0.3 if sys.argv[1] != "recorder" else 0.0)  # a node takes a moment to stop
    sys.exit(0)
signal.signal(signal.SIGTERM, bye)
open(sys.argv[2] + "." + sys.argv[1], "w").close()
while True:
    time.sleep(0.05)
"""


def test_the_recorder_stops_last_and_ctrl_c_works_afterwards(tmp_path):
    launcher = Launcher({}, tmp_path)
    out = tmp_path / "stopped.txt"
    for label in ("sim", "shelf_1", "master", "recorder"):
        launcher._spawn(label, [sys.executable, "-c", CHILD, label, str(out)])
    deadline = time.monotonic() + 20.0
    while not all((tmp_path / f"stopped.txt.{label}").exists() for label in ("sim", "shelf_1", "master", "recorder")):
        assert time.monotonic() < deadline, "the stand-ins did not start"
        time.sleep(0.05)
    before = signal.getsignal(signal.SIGINT)
    launcher.stop(grace_s=10.0)
    stopped = dict(line.split() for line in out.read_text().splitlines())
    assert set(stopped) == {"sim", "shelf_1", "master", "recorder"}
    assert float(stopped["recorder"]) > max(float(stopped[k]) for k in ("sim", "shelf_1", "master"))
    assert signal.getsignal(signal.SIGINT) is before and launcher.procs == []
