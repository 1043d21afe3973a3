"""A device node's small state kept as JSON in the state directory, beside its journal, so
that it outlives a restart of the node. The file is replaced whole after each change: a crash
leaves the previous file or the new one, never a part. A state the same as the one the file
holds already is not written again (a node publishes its state more often than it changes it,
and each write is an fsync)."""
import json
import os
import pathlib


def _text(data) -> str:
    return json.dumps(data, indent=1, sort_keys=True)


class StateFile:
    def __init__(self, path: str | os.PathLike):
        self.path = pathlib.Path(path)
        self._held: str | None = None  # what the file holds, as this object last read or wrote it

    def read(self):
        """The state as last written, None if none was. Raises OSError when the file cannot be
        read and ValueError when it is not JSON."""
        try:
            text = self.path.read_bytes()
        except FileNotFoundError:
            return None
        data = json.loads(text)
        self._held = _text(data)
        return data

    def write(self, data) -> None:
        """Raises OSError when the file cannot be written; the previous one stays."""
        text = _text(data)
        if text == self._held:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        part = self.path.with_name(self.path.name + ".part")
        with open(part, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(part, self.path)
        self._held = text
