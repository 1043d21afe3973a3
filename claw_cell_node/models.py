"""Which claw width model a herb's packets start from, and when a refined one is stored back.
Pure: no ROS; the node adapts the master's calibration services to it.

The master's database holds each herb's calibration as its packets refined it; the shipped file
(the §3.1 grasp-volume experiment's fits) stands in for a herb the master has none of. A master
that does not answer (restarting, busy) is not a master without one. The packet is then still
dispensed, on the shipped fit: the loop weighs and corrects every packet to its threshold, so
the model only sets how many grasps that takes, and a cell that stopped whenever the master was
slow to answer would cost a pharmacy more than a few grasps. But that model is not kept (the
next goal asks the master again), and it is never stored back: refined from a few grasps over
the shipped fit, it would overwrite all the master's had learnt.
"""
import json
import pathlib
from typing import Callable

from claw_cell_node import calibration
from dispense_common import errors
from dispense_common.errors import DeviceError


class ModelStore:
    """`fetch(herb_code, method)` gives the master's calibration of a herb by that method as
    {method: params} ({} when it has none), or None when it did not answer; `save(herb_code,
    model)` stores a refined one in the master's database; `log(level, text)` is the node's
    logger."""

    def __init__(self, fetch: Callable[[str, str], dict | None], save: Callable, shipped_file: str,
                 log: Callable[[str, str], None]):
        self.fetch = fetch
        self.save = save
        self.shipped_file = shipped_file
        self.log = log
        self.models: dict[str, calibration.WidthModel] = {}  # from the master, or shipped as it has none

    def model(self, code: str, method: str) -> calibration.WidthModel:
        """The width model for a packet of herb `code`; raises DeviceError BAD_ARGUMENT when there
        is none to be had."""
        cached = self.models.get(code)
        if cached is not None and cached.method == method:
            return cached
        stored = self.fetch(code, method)
        params = (stored or {}).get(method)
        if params is None:
            shipped = json.loads(pathlib.Path(self.shipped_file).read_text(encoding="utf-8"))
            params = shipped.get(code, {}).get(method)
            if stored is None:
                self.log("warning", f"claw calibration of {code} ({method}): the master did not answer, so this "
                                    f"packet is dispensed on the shipped calibration ({self.shipped_file}); it is "
                                    "not kept nor stored over the master's, and the next packet asks the master again")
        if params is None:
            unanswered = "the master did not answer and " if stored is None else ""
            raise DeviceError(errors.BAD_ARGUMENT, f"no claw calibration of {code} for method {method}: "
                                                   f"{unanswered}the shipped file has none; run the grasp-volume "
                                                   "experiment (dispense calibrate) first")
        try:
            model = calibration.model_from_dict(params)
        except (KeyError, TypeError, ValueError) as exc:
            raise DeviceError(errors.BAD_ARGUMENT, f"claw calibration of {code} for method {method} "
                                                   f"unusable: {exc}") from exc
        if stored is not None:
            self.models[code] = model
        return model

    def store(self, code: str, model: calibration.WidthModel) -> None:
        """After the herb's last packet: store its refined model, unless it started from the shipped
        fit in place of the master's."""
        if self.models.get(code) is not model:
            self.log("warning", f"the refined claw calibration of {code} is not stored: it started from the "
                                "shipped calibration because the master did not answer, and would overwrite "
                                "the master's")
            return
        self.save(code, model)
