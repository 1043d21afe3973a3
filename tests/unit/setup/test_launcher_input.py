"""The launcher's own checks, without starting a cell: a cell file it cannot run is refused in
one line naming the field, paths given relative mean the same to the cell's processes (which
start in the repository root) as to the caller, a process that outlives SIGKILL does not keep
the others from being stopped, and a client is not handed over before its listeners are there."""
import pathlib
import re
import subprocess

import pytest

from dispense_tools import launcher
from dispense_tools.launcher import Launcher, LaunchError, cell_with_client, load_cell
from tests.ros_graph import fresh_domain_id


@pytest.mark.parametrize("text, words", [
    ("nodes: 5\n", "has no 'nodes' list"),
    ("nodes:\n  - {name: master}\n", "nodes[0] has no module"),
    ("nodes:\n  - {module: master_node.node}\n", "nodes[0] has no name"),
    ("nodes:\n  - {name: a, module: m}\n  - 7\n", "nodes[1] is not a mapping"),
    ("sim: {rate: 2}\nnodes: []\n", "'sim' has no 'config'"),
])
def test_a_cell_file_it_cannot_run_is_refused_in_one_line(tmp_path, capsys, text, words):
    cell = tmp_path / "cell.yaml"
    cell.write_text(text)
    with pytest.raises(LaunchError, match=re.escape(words)):
        load_cell(cell)
    assert launcher.main(["--config", str(cell), "--run-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("launcher: ") and str(cell) in err[0] and words in err[0]


def test_relative_paths_are_the_callers(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cell = Launcher({}, pathlib.Path("runs/x"), bag="runs/x/bag", state_dir=pathlib.Path("state"))
    assert cell.run_dir == tmp_path / "runs" / "x"
    assert cell.bag == str(tmp_path / "runs" / "x" / "bag")
    assert cell.state_dir == tmp_path / "state"
    assert Launcher({}, tmp_path / "logs").state_dir is None and Launcher({}, tmp_path / "logs").bag is None


class Unkillable:
    """A process stuck in the kernel: SIGTERM and SIGKILL leave it there."""

    def __init__(self, pid):
        self.pid = pid
        self.waits = 0

    def poll(self):
        return None

    def wait(self, timeout=None):
        self.waits += 1
        raise subprocess.TimeoutExpired("stand-in", timeout)


def test_a_process_that_outlives_sigkill_does_not_keep_the_others_from_being_stopped(monkeypatch, capsys):
    signalled = []
    monkeypatch.setattr(launcher.os, "killpg", lambda pid, sig: signalled.append((pid, sig)))
    monkeypatch.setattr(launcher, "KILL_WAIT_S", 0.0)
    procs = [("shelf_1", Unkillable(101)), ("master", Unkillable(102))]
    Launcher._terminate(procs, grace_s=0.0)
    assert [pid for pid, _ in signalled] == [101, 102, 101, 102]  # all told, then all killed
    assert [p.waits for _, p in procs] == [2, 2]
    err = capsys.readouterr().err
    assert "shelf_1 (pid 101) is still there" in err and "master (pid 102) is still there" in err


class Unheard:
    """A cell that starts at once and whose processes never subscribe."""

    def __init__(self):
        self.stopped = False

    def start(self):
        pass

    def stop(self):
        self.stopped = True


def test_a_client_nobody_listens_to_is_not_handed_over(monkeypatch):
    from rclpy.node import Node
    from std_msgs.msg import String

    class Client(Node):
        def __init__(self, context):
            super().__init__("unheard_client", context=context)
            self.pub = self.create_publisher(String, "/unheard_prescriptions", 1)

    monkeypatch.setattr(launcher, "LISTENERS_WAIT_S", 0.2)
    cell = Unheard()
    with pytest.raises(LaunchError, match=r"0 of 1 subscribers on /unheard_prescriptions within 0.2 s"):
        with cell_with_client(cell, Client, listeners=1, domain_id=fresh_domain_id()):
            pytest.fail("handed over a client nobody listens to")
    assert cell.stopped
