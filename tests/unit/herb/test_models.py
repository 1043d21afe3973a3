"""ModelStore: which claw width model a packet starts from when the master has the herb's
calibration, has none, or does not answer (restarting), and when a refined one is stored back."""
import json

import pytest

from claw_cell_node import calibration
from claw_cell_node.models import ModelStore
from dispense_common import errors
from dispense_common.errors import DeviceError

SHIPPED_FILE = "config/claw_calibration.json"
SHIPPED = json.loads(open(SHIPPED_FILE).read())
CODE = "DANGGUI"


class Master:
    """The master's calibration services: `up` False is a master that does not answer."""

    def __init__(self, stored=None):
        self.stored = dict(stored or {})  # herb -> {method: params}
        self.up = True
        self.asked = 0
        self.saved = []

    def fetch(self, code, method):
        self.asked += 1
        if not self.up:
            return None
        return {m: p for m, p in self.stored.get(code, {}).items() if m == method}

    def save(self, code, model):
        self.saved.append(code)
        self.stored[code] = {model.method: model.to_dict()}


def learned():
    """The master's calibration of CODE after many packets: more grams per width than shipped."""
    model = calibration.model_from_dict(SHIPPED[CODE]["ours"])
    for _ in range(40):
        model.update(calibration.GraspSample(width_mm=60.0, grams=12.0, fill=1.0, bed_mm=20.0))
    return model.to_dict()


def store(master):
    logged = []
    return ModelStore(master.fetch, master.save, SHIPPED_FILE, lambda level, text: logged.append((level, text))), logged


def test_the_masters_calibration_is_used_kept_and_stored_back():
    master = Master({CODE: {"ours": learned()}})
    models, logged = store(master)
    model = models.model(CODE, "ours")
    assert model.to_dict() == learned() and models.model(CODE, "ours") is model and master.asked == 1
    models.store(CODE, model)
    assert master.saved == [CODE] and logged == []


def test_a_herb_the_master_has_none_of_starts_from_the_shipped_calibration_and_is_stored():
    master = Master()
    models, logged = store(master)
    model = models.model(CODE, "ours")
    assert model.to_dict() == calibration.model_from_dict(SHIPPED[CODE]["ours"]).to_dict()
    models.store(CODE, model)
    assert master.saved == [CODE] and logged == []


def test_a_silent_master_is_not_taken_for_one_without_a_calibration():
    """The master restarting: the packet is dispensed on the shipped calibration, with a warning
    naming the herb; the next packet asks again, and what was refined from the shipped one never
    overwrites the master's."""
    master = Master({CODE: {"ours": learned()}})
    master.up = False
    models, logged = store(master)
    provisional = models.model(CODE, "ours")
    assert provisional.to_dict() == calibration.model_from_dict(SHIPPED[CODE]["ours"]).to_dict()
    assert [level for level, _ in logged] == ["warning"]
    assert CODE in logged[0][1] and "shipped calibration" in logged[0][1] and "did not answer" in logged[0][1]
    provisional.update(calibration.GraspSample(width_mm=60.0, grams=3.0, fill=1.0, bed_mm=20.0))
    models.store(CODE, provisional)
    assert master.saved == [] and master.stored[CODE]["ours"] == learned()
    assert "not stored" in logged[-1][1]
    master.up = True
    assert models.model(CODE, "ours").to_dict() == learned() and master.asked == 2


def test_no_calibration_anywhere_is_a_clear_refusal():
    master = Master()
    master.up = False
    models, _ = store(master)
    with pytest.raises(DeviceError) as raised:
        models.model("NOT_A_HERB", "ours")
    assert raised.value.code == errors.BAD_ARGUMENT and "the master did not answer" in str(raised.value)
