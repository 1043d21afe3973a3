"""The doses a device node has started, kept on disk so that they outlive the node.

A device node that restarts forgets what it was doing, and a master restarting with it sends
the goals it had in flight again. With the journal the node tells a dose it never saw (dispense
it) from one it had started before the restart (whether that reached the bowl or the packet is
unknown: refuse it, never dispense twice). A line per dose id, fsynced before the first motion.
It lives in the master's state directory, beside the ledger whose prescription ids make dose ids
unique.
"""
import os
import pathlib


def is_dose_id(text: str) -> bool:
    """A dose id as the journal and the dose records keep it: one line, not blank."""
    return bool(text.strip()) and "\n" not in text


class DoseJournal:
    def __init__(self, path: str | os.PathLike):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        text = self.path.read_bytes() if self.path.exists() else b""
        # A line cut short by a crash mid-write names no dose that began to move: drop it.
        whole = text[:text.rfind(b"\n") + 1]
        if len(whole) < len(text):
            with open(self.path, "r+b") as f:
                f.truncate(len(whole))
        self._started = {line for line in whole.decode("utf-8").split("\n") if line}
        self._file = open(self.path, "a", encoding="utf-8")

    def __contains__(self, dose_id: str) -> bool:
        return dose_id in self._started

    def start(self, dose_id: str) -> None:
        """Note that dose_id is about to move the mechanism; on disk when this returns."""
        if dose_id in self._started:
            return
        if not is_dose_id(dose_id):
            raise ValueError(f"a dose id is one non-empty line, not {dose_id!r}")
        self._file.write(dose_id + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        self._started.add(dose_id)

    def close(self) -> None:
        self._file.close()
