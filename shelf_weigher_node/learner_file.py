"""The shelf's discharge learner (discharge.InflightLearner) kept in a file, so that what it has
learned of each powder outlives a restart or a re-activation of the node: a learner started
afresh doses from its deliberately slow defaults again (a 5 g dose took 23 s instead of 18.5 s).

The file is the shelf's own, beside its journal in the state directory: the shelf, not the
master, learns and uses it. It is replaced whole after each dose, atomically. One that cannot
be read is reported and the shelf starts from the defaults, which err on the safe side.
"""
import os

from dispense_common.state_file import StateFile
from shelf_weigher_node.discharge import InflightLearner


class LearnerFile:
    def __init__(self, path: str | os.PathLike, log=None):
        self.file = StateFile(path)
        self.path = self.file.path
        self.log = log
        self.learner = self._read()

    def _read(self) -> InflightLearner:
        try:
            data = self.file.read()
            return InflightLearner() if data is None else InflightLearner.from_dict(data)
        except OSError as exc:
            return self._defaults(f"cannot read {self.path} ({exc})")
        except ValueError as exc:
            return self._defaults(f"{self.path} is not a discharge learner's state ({exc})")

    def _defaults(self, why: str) -> InflightLearner:
        self._warn(f"{why}; starting from the default discharge parameters, and the file is "
                   "written anew after the next dose")
        return InflightLearner()

    def save(self) -> None:
        """Write the learner. A write that fails costs only what was learned since the last one,
        so the dose goes on."""
        try:
            self.file.write(self.learner.to_dict())
        except OSError as exc:
            self._warn(f"cannot write {self.path} ({exc}): what the shelf learns of its powders "
                       "is lost when its node stops; check the state directory")

    def _warn(self, text: str) -> None:
        if self.log is not None:
            self.log.warning(text)
