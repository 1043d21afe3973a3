"""One master per state directory: a second one is refused, naming the first; the lock goes
with the process that held it, however it ended."""
import os
import subprocess
import sys

import pytest

from dispense_common import state_lock


def test_a_second_holder_is_refused_naming_the_first_and_may_hold_it_once_released(tmp_path):
    first = state_lock.hold(tmp_path, "master")
    with pytest.raises(state_lock.StateDirInUse, match=f"in use by another master \\(pid {os.getpid()}\\)"):
        state_lock.hold(tmp_path, "master")
    state_lock.hold(tmp_path, "recorder").close()  # another role has a lock of its own
    first.close()
    state_lock.hold(tmp_path, "master").close()


def test_a_holder_killed_leaves_no_stale_lock(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from dispense_common import state_lock; "
         f"lock = state_lock.hold({str(tmp_path)!r}, 'master'); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(state_lock.StateDirInUse, match=f"pid {holder.pid}"):
            state_lock.hold(tmp_path, "master")
    finally:
        holder.kill()
        holder.wait(timeout=10)
    state_lock.hold(tmp_path, "master").close()
