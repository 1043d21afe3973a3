"""Host end of the serial protocol over pyserial (see docs/serial_protocol.md).

A reader thread turns bytes into frames: ACK/NAK go to the command waiting on that seq,
completions to the long command they name, telemetry and events to subscribers and to every
long command in flight. Commands are retransmitted under the same seq when a reply is lost or
damaged (the device answers a retransmission from its record, never executing twice). After a
disconnect the reader reopens the same path with backoff, and each long command in flight asks
`RESULT req=<seq>` so its outcome is neither lost nor repeated.
"""
import collections
import logging
import queue
import threading
import time

import serial

from dispense_common import errors, protocol
from dispense_common.errors import DeviceError
from dispense_common.protocol import ACK, CMD, DONE, ERR, NAK, Frame

log = logging.getLogger(__name__)

_RETRY = object()  # wakes a command waiter: resend now (reconnected, or its reply was damaged)
_CHECK = object()  # wakes a long command: something may have been lost, ask RESULT


class Job:
    """A long command in flight: its completion and the telemetry seen meanwhile arrive in
    `events`, in order."""

    def __init__(self, seq: int, name: str):
        self.seq = seq
        self.name = name
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        self.checked_at = time.monotonic()


class _Waiter:
    def __init__(self, name: str):
        self.name = name
        self.replies: queue.SimpleQueue = queue.SimpleQueue()


class SerialLink:
    """One serial port to one controller.

    `ack_timeout_s` is how long to wait for an ACK before resending (`retries` times);
    `reconnect_timeout_s` how long a call waits for a vanished port to come back before it
    raises DISCONNECTED; a long command that hears nothing for `poll_s` asks RESULT.
    """

    def __init__(self, port: str, baud: int = 115200, *, ack_timeout_s: float = 0.3, retries: int = 5,
                 read_timeout_s: float = 0.05, write_timeout_s: float = 1.0,
                 reconnect_timeout_s: float = 10.0, poll_s: float = 2.0):
        self.port = port
        self.baud = baud
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.read_timeout_s = read_timeout_s
        self.write_timeout_s = write_timeout_s
        self.reconnect_timeout_s = reconnect_timeout_s
        self.poll_s = poll_s
        self.stats = collections.Counter()
        self._serial: serial.Serial | None = None
        self._connected = threading.Event()
        self._closing = threading.Event()
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._seq = 0
        self._waiters: dict[int, _Waiter] = {}
        self._jobs: dict[int, Job] = {}
        self._subscribers: list = []
        self._expected_device_seq: int | None = None
        self._last_rx = time.monotonic()
        self._reader = protocol.LineReader()
        self._thread: threading.Thread | None = None

    # ----- lifecycle

    def open(self) -> None:
        try:
            self._serial = self._open_port()
        except (serial.SerialException, OSError) as exc:
            raise DeviceError(errors.DISCONNECTED, f"cannot open port: {exc}", self.port, "open") from None
        self._closing.clear()
        self._reader.clear()
        self._connected.set()
        self._thread = threading.Thread(target=self._read_loop, name=f"serial-{self.port}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._closing.set()
        with self._lock:
            port = self._serial
        if port is not None:
            port.cancel_read()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        with self._lock:
            port, self._serial = self._serial, None
            self._connected.clear()
        if port is not None:
            _close_quietly(port)

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def subscribe(self, callback):
        """Call callback(Event) for every telemetry and event frame, in the reader thread.
        Returns a function that unsubscribes."""
        with self._lock:
            self._subscribers.append(callback)
        return lambda: self._unsubscribe(callback)

    def _unsubscribe(self, callback) -> None:
        with self._lock:
            if callback in self._subscribers:
                self._subscribers.remove(callback)

    # ----- commands

    def command(self, name: str, args: dict | None = None) -> dict:
        """Send one command and return its ACK fields; a NAK raises DeviceError(code)."""
        return self._transact(self._next_seq(), name, args or {})

    def start(self, name: str, args: dict | None = None) -> tuple[Job, dict]:
        """Send a long command; returns the Job (for next_event) and the ACK fields."""
        seq = self._next_seq()
        job = Job(seq, name)
        with self._lock:  # registered before sending so a quick completion is not missed
            self._jobs[seq] = job
        try:
            return job, self._transact(seq, name, args or {})
        except BaseException:
            self.finish(job)
            raise

    def next_event(self, job: Job, wait_s: float):
        """The job's next Event (telemetry, event, done or error), or None if none came within
        wait_s. Asks RESULT when frames may have been lost or the link has been silent."""
        try:
            item = job.events.get(timeout=wait_s)
        except queue.Empty:
            if time.monotonic() - max(self._last_rx, job.checked_at) < self.poll_s:
                return None
            item = _CHECK
        if item is _CHECK:
            self._check(job)
            return None
        return item

    def finish(self, job: Job) -> None:
        with self._lock:
            self._jobs.pop(job.seq, None)

    def _check(self, job: Job) -> None:
        self._count("result_queries")
        job.checked_at = time.monotonic()
        reply = self.command("RESULT", {"req": str(job.seq)})
        state = reply.get("state")
        if state == "unknown":
            raise DeviceError(errors.DISCONNECTED, f"controller has no record of seq {job.seq} "
                              "(it restarted or another host opened a session); outcome unknown",
                              self.port, job.name)
        if state == "rejected":
            raise DeviceError(*protocol.error_of(reply), self.port, job.name)
        # done/error: the controller sends the completion again; accepted: still running.

    def _next_seq(self) -> int:
        with self._lock:
            self._seq = protocol.next_seq(self._seq)
            return self._seq

    def _transact(self, seq: int, name: str, args: dict) -> dict:
        data = protocol.encode(Frame(seq, CMD, name, {k: protocol.format_value(v) for k, v in args.items()}))
        waiter = _Waiter(name)
        with self._lock:
            self._waiters[seq] = waiter
        try:
            attempts, damaged = 0, None
            while attempts <= self.retries:
                self._write(data, name)
                attempts += 1
                try:
                    reply = waiter.replies.get(timeout=self.ack_timeout_s)
                except queue.Empty:
                    if not self._connected.is_set():
                        attempts -= 1  # a vanished port is waited for in _write, not counted
                    self._count("retransmits")
                    continue
                if reply is _RETRY:
                    self._count("retransmits")
                    continue
                if reply.type == NAK:
                    code, text = protocol.error_of(reply.fields)
                    if code in (errors.BAD_CHECKSUM, errors.BAD_FRAME):
                        damaged = reply
                        self._count("retransmits")
                        continue
                    raise DeviceError(code, text, self.port, name)
                return dict(reply.fields)
            if damaged is not None:
                code, text = protocol.error_of(damaged.fields)
                raise DeviceError(code, f"{text} (every one of {attempts} tries)", self.port, name)
            raise DeviceError(errors.TIMEOUT, f"no reply after {attempts} tries of "
                              f"{self.ack_timeout_s:g} s", self.port, name)
        finally:
            with self._lock:
                self._waiters.pop(seq, None)

    def _write(self, data: bytes, name: str) -> None:
        deadline = time.monotonic() + self.reconnect_timeout_s
        while True:
            if self._closing.is_set():
                raise DeviceError(errors.DISCONNECTED, "link closed", self.port, name)
            if not self._connected.wait(max(0.0, deadline - time.monotonic())):
                raise DeviceError(errors.DISCONNECTED, f"port did not come back within "
                                  f"{self.reconnect_timeout_s:g} s", self.port, name)
            port = self._current_port()
            if port is None:
                continue
            try:
                with self._write_lock:
                    port.write(data)
                return
            except (serial.SerialException, OSError):
                self._lost(port)

    # ----- reader thread

    def _open_port(self) -> serial.Serial:
        return serial.Serial(self.port, self.baud, timeout=self.read_timeout_s,
                             write_timeout=self.write_timeout_s)

    def _read_loop(self) -> None:
        while not self._closing.is_set():
            port = self._current_port()
            if port is None:
                self._reconnect()
                continue
            try:
                data = port.read(port.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError):
                # TypeError: pyserial reading a port that a writer just closed after an error.
                self._lost(port)
                continue
            if data:
                self._last_rx = time.monotonic()
                for item in self._reader.feed(data):
                    self._on_frame_guarded(item)

    def _count(self, key: str, n: int = 1) -> None:
        # `+=` on a Counter is a read then a write: the reader thread and callers would lose counts.
        with self._lock:
            self.stats[key] += n

    def counts(self) -> dict[str, int]:
        """A copy of `stats` (retransmits, bad frames, gaps, ...): copied while the reader thread
        adds a key, the Counter would raise."""
        with self._lock:
            return dict(self.stats)

    def _current_port(self) -> serial.Serial | None:
        with self._lock:
            return self._serial if self._connected.is_set() else None

    def _lost(self, port: serial.Serial) -> None:
        with self._lock:
            if port is not self._serial:
                return  # another thread already noticed
            self._serial = None
            self._connected.clear()
        self._count("disconnects")
        log.warning("%s: link lost", self.port)
        _close_quietly(port)

    def _reconnect(self) -> None:
        delay = 0.02
        while not self._closing.is_set():
            try:
                port = self._open_port()
            except (serial.SerialException, OSError):
                self._closing.wait(delay)
                delay = min(delay * 2, 0.5)
                continue
            self._reader.clear()
            with self._lock:
                self._serial = port
                self._connected.set()
                waiters, jobs = list(self._waiters.values()), list(self._jobs.values())
            self._count("reconnects")
            log.info("%s: link back", self.port)
            for waiter in waiters:
                waiter.replies.put(_RETRY)
            for job in jobs:
                job.events.put(_CHECK)
            return

    def _on_frame_guarded(self, item) -> None:
        """_on_frame, but no single frame may end the reader thread: without it the link never
        reconnects and every later command times out."""
        try:
            self._on_frame(item)
        except protocol.FrameError as exc:
            # CRC-valid but meaningless (req=x1): recover as from a damaged frame, by retrying
            # the command it answers or asking RESULT.
            log.warning("%s: %s in %s", self.port, exc.text, item)
            self._on_frame(exc)
        except Exception:
            self._count("bad_frames")
            log.exception("%s: could not handle %s", self.port, item)

    def _on_frame(self, item) -> None:
        if isinstance(item, protocol.FrameError):
            self._count("bad_frames")
            with self._lock:
                waiter = self._waiters.get(item.seq) if item.type in (ACK, NAK) else None
                jobs = list(self._jobs.values())
            if waiter is not None:
                waiter.replies.put(_RETRY)
            elif item.type != CMD:
                for job in jobs:
                    job.events.put(_CHECK)
            return
        if item.type in (ACK, NAK):
            with self._lock:
                waiter = self._waiters.get(item.seq)
                if item.type == ACK and item.name == "ID" and "dseq" in item.fields:
                    # Synchronised here, in stream order, not when the caller sees the reply.
                    self._expected_device_seq = protocol.seq_field(item, "dseq") % protocol.SEQ_MOD
            if waiter is not None and waiter.name == item.name:
                waiter.replies.put(item)
            else:
                self._count("stray_replies")
            return
        if item.type == CMD:
            self._count("ignored_frames")
            return
        self._on_device_frame(item)

    def _on_device_frame(self, frame: Frame) -> None:
        with self._lock:
            expected, self._expected_device_seq = self._expected_device_seq, protocol.next_seq(frame.seq)
            jobs = list(self._jobs.values())
            subscribers = list(self._subscribers)
        lost = protocol.seq_gap(expected, frame.seq) if expected is not None else 0
        if lost:
            self._count("gaps")
            self._count("lost_frames", lost)
            for job in jobs:
                job.events.put(_CHECK)
        event = protocol.frame_event(frame)
        if frame.type in (DONE, ERR):
            for job in jobs:
                if job.seq == event.req_id and job.name == event.name:
                    job.events.put(event)
            return
        for job in jobs:
            job.events.put(event)
        for callback in subscribers:
            try:
                callback(event)
            except Exception:
                log.exception("%s: telemetry subscriber failed", self.port)


def _close_quietly(port: serial.Serial) -> None:
    try:
        port.close()
    except (serial.SerialException, OSError):
        pass  # the device is already gone
