"""Which telemetry frames a controller sends at rest and at work (sim_hardware.telemetry)."""
from sim_hardware.telemetry import TelemetryRate


def sent(rate: TelemetryRate, hz: float, seconds: float, busy: bool) -> list[float]:
    grid = [k / hz for k in range(1, int(seconds * hz) + 1)]
    return [t for t in grid if rate.due(t, busy)]


def test_at_rest_one_frame_per_idle_period_on_the_fast_grid():
    rate = TelemetryRate(10.0)
    rate.set(10.0, 2.0)
    assert sent(rate, 10.0, 2.0, busy=False) == [0.1, 0.6, 1.1, 1.6]


def test_at_work_every_frame():
    rate = TelemetryRate(10.0)
    rate.set(10.0, 1.0)
    assert len(sent(rate, 10.0, 2.0, busy=True)) == 20


def test_idle_rate_defaults_to_the_rate_and_never_exceeds_it():
    rate = TelemetryRate(5.0)
    assert rate.set(5.0) == {"hz": "5", "idle_hz": "5"}
    assert len(sent(rate, 5.0, 1.0, busy=False)) == 5
    assert rate.set(5.0, 50.0)["idle_hz"] == "5"


def test_idle_rate_zero_is_silent_at_rest():
    rate = TelemetryRate(10.0)
    rate.set(10.0, 0.0)
    assert sent(rate, 10.0, 3.0, busy=False) == []
