"""One process per role on a state directory.

Two masters on one ledger keep two order books: each answers the other's prescriptions as
duplicates and sends the same doses again after the other's restart. The lock is an advisory
flock on `<role>.lock` in the directory, held while the process lives and dropped by the kernel
when it ends however it ends, so a crashed master never leaves a stale lock behind.
"""
import fcntl
import os
import pathlib


class StateDirInUse(RuntimeError):
    pass


def hold(state_dir: pathlib.Path, role: str):
    """Lock `state_dir` for `role`; returns the open lock file (keep it; close it to release).
    Raises StateDirInUse naming the process that holds it."""
    path = pathlib.Path(state_dir) / f"{role}.lock"
    lock = open(path, "a+")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.seek(0)
        holder = lock.read().strip() or "another process"
        lock.close()
        raise StateDirInUse(f"{state_dir} is in use by another {role} ({holder}): stop it, or give this "
                            f"one a state_dir of its own") from None
    lock.seek(0)
    lock.truncate()
    lock.write(f"pid {os.getpid()}")
    lock.flush()
    return lock
