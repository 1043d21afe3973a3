"""dispense_tools.spin: a context ended under a spinning executor is a shutdown, not a crash."""
import pytest
from rclpy.executors import ExternalShutdownException

from dispense_tools.spin import spin


class Context:
    def __init__(self, ok):
        self._ok = ok

    def ok(self):
        return self._ok


class Executor:
    """Fails in spin() as rclpy's does when the signal handler ends the context meanwhile."""

    def __init__(self, context_ok, error):
        self.context = Context(context_ok)
        self.error = error

    def spin(self):
        raise self.error


def test_a_wait_set_failing_on_a_shut_down_context_is_a_shutdown():
    with pytest.raises(ExternalShutdownException):
        spin(Executor(False, RuntimeError("failed to initialize wait set: the given context is not valid")))


def test_a_failure_while_the_context_is_valid_is_raised_as_it_is():
    with pytest.raises(ValueError, match="a real bug"):
        spin(Executor(True, ValueError("a real bug")))


def test_external_shutdown_passes_through():
    with pytest.raises(ExternalShutdownException):
        spin(Executor(True, ExternalShutdownException()))
