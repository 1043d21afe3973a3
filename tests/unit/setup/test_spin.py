"""dispense_tools.spin: a context ended under a spinning executor is a shutdown, not a crash;
and spin_until_signal, as the device nodes' main() uses it: a stop signal starts the node's own
stop while the executor still spins, so what the stopping work sends still goes out, and the
process's signal handlers are as they were afterwards; and stop_executor, which waits for the
callbacks still running before the nodes are destroyed."""
import os
import signal
import threading
import time

import pytest
import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

from dispense_tools.spin import spin, spin_until_signal, stop_executor
from tests.ros_graph import fresh_domain_id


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


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_stop_signal_runs_the_stop_while_the_executor_still_spins(sig):
    if signal.getsignal(sig) is signal.SIG_IGN:
        pytest.skip(f"{signal.Signals(sig).name} is ignored in this process (a background job's)")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = Node("spin_test", context=context)
    ticks = []
    timer = node.create_timer(0.02, lambda: ticks.append(time.monotonic()))
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    executor.add_node(node)
    stops = []

    def stop_work(why):
        begun = len(ticks)
        time.sleep(0.5)  # as a dose takes a moment to stop and answer
        stops.append((why, len(ticks) - begun, context.ok()))

    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)}
    threading.Timer(0.3, os.kill, (os.getpid(), sig)).start()
    try:
        spin_until_signal(executor, stop_work)
    finally:
        timer.cancel()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert len(stops) == 1
    why, ticks_while_stopping, context_ok = stops[0]
    assert why == f"{signal.Signals(sig).name} received"
    assert ticks_while_stopping >= 10 and context_ok  # callbacks still ran; the context was valid
    assert {s: signal.getsignal(s) for s in before} == before


@pytest.mark.timeout(60)
@pytest.mark.parametrize("callback_s, timeout_s, waited", [(0.6, 10.0, True), (3.0, 0.3, False)])
def test_a_stop_waits_for_the_callbacks_still_running_on_the_worker_threads(callback_s, timeout_s, waited):
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=fresh_domain_id())
    node = Node("stop_test", context=context)
    began, ended = threading.Event(), threading.Event()

    def long_callback():  # as a homing or a goal's last result takes a while
        timer.cancel()
        began.set()
        time.sleep(callback_s)
        ended.set()

    timer = node.create_timer(0.01, long_callback)
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        assert began.wait(10.0)
        assert stop_executor(executor, spinner, timeout_s) is waited
        assert ended.is_set() is waited and not spinner.is_alive()
    finally:
        ended.wait(callback_s + 1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
