"""A device node's small state kept as JSON in the state directory, beside its journal, so
that it outlives a restart of the node. The file is replaced whole after each change: a crash
leaves the previous file or the new one, never a part."""
import json
import os
import pathlib


class StateFile:
    def __init__(self, path: str | os.PathLike):
        self.path = pathlib.Path(path)

    def read(self):
        """The state as last written, None if none was. Raises OSError when the file cannot be
        read and ValueError when it is not JSON."""
        try:
            text = self.path.read_bytes()
        except FileNotFoundError:
            return None
        return json.loads(text)

    def write(self, data) -> None:
        """Raises OSError when the file cannot be written; the previous one stays."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        part = self.path.with_name(self.path.name + ".part")
        with open(part, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(part, self.path)
