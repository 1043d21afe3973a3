"""A load cell checked against a test weight (dispense_common.scale_check), and the simulated
shelf controller's WEIGH and SPAN that the check runs on."""
import pytest

from dispense_common import errors, scale_check
from dispense_common.errors import DeviceError
from shelf_weigher_node.driver import ShelfWeigherDriver
from tests.unit.powder.conftest import make_shelf


def test_the_tolerance_is_usp_41s_tenth_of_a_percent_and_never_below_one_display_step():
    assert scale_check.tolerance_g(100.0, 0.01) == pytest.approx(0.1)
    assert scale_check.tolerance_g(5.0, 0.01) == pytest.approx(0.01)


def test_a_check_passes_within_the_tolerance_and_an_adjustment_keeps_what_it_read_before():
    readings = iter([100.08, 100.11, 100.0])
    spans = []
    ok = scale_check.run(lambda: next(readings), spans.append, 100.0, False, 1000.0, 0.01, "op", clock=lambda: 5.0)
    assert ok.passed and ok.text() == "test weight 100.00 g read 100.08 g (within 0.10 g): passed" and ok.time == 5.0
    adjusted = scale_check.run(lambda: next(readings), spans.append, 100.0, True, 1000.0, 0.01, "op")
    assert spans == [100.0] and adjusted.passed and adjusted.adjusted_from_g == 100.11
    assert adjusted.text() == "test weight 100.00 g read adjusted from 100.11 g, now 100.00 g (within 0.10 g): passed"
    assert not scale_check.ScaleCheck(100.0, 100.11, 0.1, "op").passed


@pytest.mark.parametrize("reference_g,operator,message", [
    (20.0, "op", "take one of 50 to 1000 g"), (1200.0, "op", "take one of 50 to 1000 g"), (100.0, " ", "operator")])
def test_a_check_the_standard_does_not_take_is_refused(reference_g, operator, message):
    with pytest.raises(ValueError, match=message):
        scale_check.run(lambda: 0.0, lambda g: None, reference_g, False, 1000.0, 0.01, operator)


def test_a_check_falls_due_on_its_schedule_and_a_failed_one_is_its_own_fault():
    passed = scale_check.ScaleCheck(100.0, 100.02, 0.1, "op", None, time=1000.0)
    failed = scale_check.ScaleCheck(100.0, 100.4, 0.1, "op", None, time=1000.0)
    hours = 3600.0
    assert scale_check.due(passed, 24.0, 1000.0 + 24 * hours) == ""
    assert "over 24 h ago, and one is due every 24 h" in scale_check.due(passed, 24.0, 1001.0 + 24 * hours)
    assert scale_check.due(None, 24.0, 0.0) == "no scale check on record, and one is due every 24 h"
    assert scale_check.due(failed, 24.0, 1000.0 + 99 * hours) == ""
    assert scale_check.due(None, 0.0, 0.0) == scale_check.due(passed, 0.0, 1e12) == ""


def test_the_log_keeps_every_check_and_gives_the_last(tmp_path):
    log = scale_check.CheckLog(tmp_path / "shelf_1.scale_checks.jsonl")
    assert log.last() is None
    log.add(scale_check.ScaleCheck(100.0, 101.0, 0.1, "op", None, 1.0))
    log.add(scale_check.ScaleCheck(100.0, 100.0, 0.1, "op", 101.0, 2.0))
    assert log.last() == scale_check.ScaleCheck(100.0, 100.0, 0.1, "op", 101.0, 2.0)
    assert len(log.path.read_text().splitlines()) == 2


@pytest.fixture
def weigher():
    firmware, backend = make_shelf(seed=4)
    driver = ShelfWeigherDriver(backend)
    driver.tare()
    yield driver, firmware
    driver.close()


def test_a_cell_whose_span_moved_reads_a_test_weight_heavy_until_its_span_is_set_to_it(weigher):
    driver, firmware = weigher
    firmware.inject("test_weight", grams=100.0)
    assert driver.weigh().grams == pytest.approx(100.0, abs=0.05)
    firmware.inject("test_weight", grams=-100.0)
    firmware.inject("loadcell_span", fraction=0.01)  # the cell now gives 1 % more per gram ...
    driver.tare()  # ... and the spoon is tared before each dose
    firmware.inject("test_weight", grams=100.0)
    assert driver.weigh().grams == pytest.approx(101.0, abs=0.05)
    done = driver.span(100.0)
    assert done.grams == 100.0 and float(done.extra["was"]) == pytest.approx(101.0, abs=0.05)
    assert driver.weigh().grams == pytest.approx(100.0, abs=0.03)
    firmware.inject("test_weight", grams=-100.0)
    assert driver.weigh().grams == pytest.approx(0.0, abs=0.05)  # creep and noise of the HX711 model


def test_span_refuses_a_reading_too_far_from_the_test_weight(weigher):
    driver, firmware = weigher
    with pytest.raises(DeviceError) as refused:  # no test weight on the spoon
        driver.span(100.0)
    assert refused.value.code == errors.OUT_OF_RANGE and "g for a 100 g test weight: not adjusted" in str(refused.value)
