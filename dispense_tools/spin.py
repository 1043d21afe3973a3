"""Spinning an executor until the process is told to stop.

rclpy's signal handler ends the context from its own thread. An executor that has just found
the context valid can then fail to build its next wait set, and raises RCLError ("the given
context is not valid"; ros2/rclpy#398, ros2/ros2cli#854) where ExternalShutdownException was
meant. That is a shutdown like any other, so it is raised as one: no traceback in the logs.

A device node must not lose its context at the signal, though: a dose in progress is stopped
by the node (`DeviceNode.stop_goals`), and its result, the grams weighed and where they are,
goes out over that context; nor may the master, which records that result
(`MasterNode.stop_dispatching`). They therefore start rclpy without its signal handler and spin
with `spin_until_signal`, which stops their work first.
"""
import signal
import threading
import time

from rclpy.executors import ExternalShutdownException

from dispense_tools.signals import stop_signals

# How often the main thread looks for a stop signal while the executor spins on its own thread.
SIGNAL_POLL_S = 0.2
# How long a stop waits for the callbacks still running: a goal's last result going out, a homing
# under way (a device node's goals have been stopped by then; the launcher kills it after 75 s).
STOP_TIMEOUT_S = 15.0


def spin(executor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        raise
    except Exception:
        if executor.context.ok():
            raise
        raise ExternalShutdownException() from None


def spin_until_signal(executor, stop_work) -> None:
    """Spin the executor on a thread of its own until Ctrl-C, SIGTERM or SIGHUP; then call
    stop_work(why) on this, the main, thread while the executor goes on spinning, so that what
    the work still sends (a goal's result, a last status) goes out; then stop the executor. The
    caller must have started rclpy with `signal_handler_options=SignalHandlerOptions.NO`, or
    rclpy ends the context at the signal, before any of that. A callback's exception is raised
    here, as spin() raises it."""
    failures = []

    def run():
        try:
            spin(executor)
        except ExternalShutdownException:
            pass
        except BaseException as exc:
            failures.append(exc)

    received = []
    # Python runs signal handlers on the main thread only, and only between its own steps: an
    # executor waiting in the middleware there would not see a signal until something woke it.
    with stop_signals(lambda signum, _frame: received.append(signum)):
        spinner = threading.Thread(target=run, name="executor", daemon=True)
        spinner.start()
        while spinner.is_alive() and not received:
            spinner.join(SIGNAL_POLL_S)
        if spinner.is_alive():
            try:
                stop_work(f"{signal.Signals(received[0]).name} received")
            finally:
                stop_executor(executor, spinner)
    if failures:
        raise failures[0]


def stop_executor(executor, spinner: threading.Thread, timeout_s: float = STOP_TIMEOUT_S) -> bool:
    """Shut the executor down and wait until the thread spinning it, and every callback it handed
    to its worker threads, has returned, so that its nodes can be destroyed; False if that took
    longer than timeout_s. Jazzy's Executor.shutdown() is meant to wait for callbacks in progress
    but does not (rclpy 7.1 tests the shutdown flag it has just set), and a MultiThreadedExecutor
    would not count an action's execute task among them anyway; a node destroyed under such a
    callback fails it with an invalid handle.

    The callbacks in progress get the first half of the time to end while the executor still
    spins: what they send as they end (an action's result) is scheduled on it, and an executor
    already shut down refuses that."""
    deadline = time.monotonic() + timeout_s
    running = getattr(executor, "_futures", [])  # a MultiThreadedExecutor's tasks on its workers

    def busy() -> bool:
        return any(task.executing() for task in list(running))
    while busy() and time.monotonic() < deadline - timeout_s / 2:
        time.sleep(0.01)
    executor.shutdown()
    spinner.join(max(0.0, deadline - time.monotonic()))
    while spinner.is_alive() or busy():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
