"""The signals that ask a process of the cell to stop: Ctrl-C, SIGTERM (the launcher's, a
service manager's, `timeout`'s) and SIGHUP (a closed terminal)."""
import contextlib
import signal
import threading

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextlib.contextmanager
def stop_signals(handler):
    """Handle Ctrl-C, SIGTERM and SIGHUP with `handler` while the block runs. A signal this
    process was given ignored stays ignored (a background job's SIGINT), and signal handlers
    belong to the main thread: elsewhere the block runs with them as they are."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS
                if signal.getsignal(sig) is not signal.SIG_IGN}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
