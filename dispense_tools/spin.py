"""Spinning an executor until the process is told to stop.

rclpy's signal handler ends the context from its own thread. An executor that has just found
the context valid can then fail to build its next wait set, and raises RCLError ("the given
context is not valid"; ros2/rclpy#398, ros2/ros2cli#854) where ExternalShutdownException was
meant. That is a shutdown like any other, so it is raised as one: no traceback in the logs.

A device node must not lose its context at the signal, though: a dose in progress is stopped
by the node (`DeviceNode.stop_goals`), and its result, the grams weighed and where they are,
goes out over that context. Device nodes therefore start rclpy without its signal handler and
spin with `spin_until_signal`, which stops their work first.
"""
import signal
import threading

from rclpy.executors import ExternalShutdownException

from dispense_tools.signals import stop_signals

# How long the main thread waits in the middleware at a time: a Python signal handler runs only
# once it is back, so this bounds how late a stop begins.
SIGNAL_POLL_S = 0.1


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
    """Spin on this, the main, thread until Ctrl-C, SIGTERM or SIGHUP; then call
    stop_work(why) on a thread of its own while the executor goes on spinning, so that what the
    work still sends (a goal's result, a last status) goes out; return once it has. The caller
    must have started rclpy with `signal_handler_options=SignalHandlerOptions.NO`, or rclpy
    ends the context at the signal, before any of that."""
    received = []
    with stop_signals(lambda signum, _frame: received.append(signum)):
        while not received and executor.context.ok():
            executor.spin_once(timeout_sec=SIGNAL_POLL_S)
        if not received:
            return
        stopping = threading.Thread(target=stop_work, args=(f"{signal.Signals(received[0]).name} received",),
                                    name="stopping")
        stopping.start()
        while stopping.is_alive() and executor.context.ok():
            executor.spin_once(timeout_sec=SIGNAL_POLL_S)
        stopping.join()
