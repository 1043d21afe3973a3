"""`dispense` prints its answer before ROS is torn down, and a teardown that does not finish in
TEARDOWN_S does not hold the process: it exits with the command's own code, or, stuck in a call
that keeps the GIL, with every thread's stack and code 1."""
import argparse
import subprocess
import sys
import threading
import time

import pytest

from dispense_tools import cli


class StandInSession:
    """Closes as it is told to: at once, or never (a middleware teardown that hangs)."""

    def __init__(self, events: list, hangs: bool = False):
        self.events, self.hangs = events, hangs

    def close(self):
        self.events.append("closed")
        if self.hangs:
            threading.Event().wait()


def run(monkeypatch, command, session):
    monkeypatch.setattr(cli.Session, "opened", [session])
    monkeypatch.setattr(cli, "_parser", lambda: argparse.Namespace(
        parse_args=lambda argv: argparse.Namespace(func=command)))
    return cli.main([])


def test_the_answer_is_out_before_the_session_closes(monkeypatch, capsys):
    events = []

    def command(args):
        print("bowl of RX-1 taken off cell 'powder'")
        events.append("answered")
        return cli.EXIT_OK

    assert run(monkeypatch, command, StandInSession(events)) == cli.EXIT_OK
    assert events == ["answered", "closed"] and not cli.Session.opened
    assert capsys.readouterr().out == "bowl of RX-1 taken off cell 'powder'\n"


@pytest.mark.timeout(30)
def test_a_teardown_that_hangs_exits_with_the_commands_code(monkeypatch, capsys):
    exits = []
    monkeypatch.setattr(cli, "TEARDOWN_S", 0.2)
    monkeypatch.setattr(cli.os, "_exit", exits.append)

    def refused(args):
        raise cli.CliError("bowl exchange refused: no bowl waits to be taken off cell 'powder'")

    run(monkeypatch, refused, StandInSession([], hangs=True))
    assert exits == [cli.EXIT_ERROR]
    err = capsys.readouterr().err
    assert err.startswith("dispense: bowl exchange refused: no bowl waits")
    assert "dispense: ROS did not shut down within 0.2 s; exiting without it" in err


# A session whose close is a C call that keeps the GIL (ctypes.PyDLL does not release it), behind
# a command that answers at once.
GIL_KEPT = """
import argparse, ctypes, sys
from dispense_tools import cli

class Stuck:
    def close(self):
        ctypes.PyDLL(None).sleep(60)

def answers(args):
    print("bowl of RX-1 taken off cell 'powder'", flush=True)
    return cli.EXIT_OK

cli.TEARDOWN_S, cli.TEARDOWN_GRACE_S = 0.5, 0.5
cli.Session.opened = [Stuck()]
cli._parser = lambda: argparse.Namespace(parse_args=lambda argv: argparse.Namespace(func=answers))
sys.exit(cli.main([]))
"""


def test_a_teardown_stuck_with_the_gil_held_still_ends_the_process():
    started = time.monotonic()
    out = subprocess.run([sys.executable, "-c", GIL_KEPT], capture_output=True, text=True, timeout=50)
    took_s = time.monotonic() - started
    assert out.stdout == "bowl of RX-1 taken off cell 'powder'\n"
    assert out.returncode == cli.EXIT_ERROR and took_s < 20, (out.returncode, took_s, out.stderr)
    assert "Timeout" in out.stderr and "in close" in out.stderr, out.stderr  # faulthandler's stacks
