"""Device front ends over interchangeable backends.

A driver (shelf weigher, lift, claw cell) talks to a backend and never knows which one it got:
`SerialBackend` speaks the serial protocol to a real controller or to the pty host;
`SimBackend` calls a firmware model in process and ticks it on its own simulated clock. Both
offer the same operations; `make_backend(kind, **params)` picks one from a node parameter.
"""
import dataclasses
import importlib
import logging
import queue
import threading
import time

from dispense_common import errors, protocol
from dispense_common.errors import DeviceError, FirmwareError
from dispense_common.serial_link import Job, SerialLink

log = logging.getLogger(__name__)

# How often a waiting long command looks at its cancel flag and deadline.
POLL_S = 0.05
# assumption: a controller ends its command within a second of ESTOP (the papers' steppers
# stop on the next pulse; 1 s leaves room for a slow serial link).
CANCEL_WAIT_S = 1.0


class Backend:
    """What every backend offers. Subclasses supply _start, _next_event, _finish and _now."""

    label = ""
    # assumption: ample for the longest operation, a 15 g dose (powder paper Table 7: 80.5 s)
    long_timeout_s = 600.0

    def open(self) -> dict:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def request(self, name: str, **args) -> dict:
        """A short command: its ACK fields, or DeviceError."""
        raise NotImplementedError

    def subscribe(self, callback):
        """callback(Event) for telemetry and unsolicited events; returns an unsubscribe function."""
        raise NotImplementedError

    @property
    def sim_time(self) -> float | None:
        return None

    def estop(self) -> dict:
        return self.request("ESTOP")

    def run(self, name: str, on_event=None, cancel: threading.Event | None = None,
            timeout_s: float | None = None, **args) -> dict:
        """A long command: wait for its completion and return the DONE fields. Telemetry and
        events seen meanwhile go to on_event(Event) in the caller's thread. If `cancel` is set,
        or the command is still running after `timeout_s`, the controller is stopped (see
        _stop_job) and DeviceError(CANCELLED) or DeviceError(TIMEOUT) is raised; an ERR
        completion raises DeviceError with the controller's code."""
        limit = self.long_timeout_s if timeout_s is None else timeout_s
        job = self._start(name, args)
        try:
            deadline = self._now() + limit
            while True:
                event = self._next_event(job, POLL_S)
                if event is not None:
                    if event.kind == "done":
                        return dict(event.fields)
                    if event.kind == "error":
                        code, text = protocol.error_of(event.fields)
                        fields = {k: v for k, v in event.fields.items() if k not in ("code", "text")}
                        raise DeviceError(code, text, self.label, name, fields)
                    if on_event is not None:
                        on_event(event)
                if cancel is not None and cancel.is_set():
                    return self._stop_job(job, DeviceError(
                        errors.CANCELLED, "stopped with ESTOP and RESET", self.label, name))
                if self._now() > deadline:
                    # A host that gives up must not leave the controller working (a dose still
                    # discharging) and refusing the next command as BUSY.
                    return self._stop_job(job, DeviceError(
                        errors.TIMEOUT, f"not finished within {limit:g} s; stopped with ESTOP and RESET",
                        self.label, name))
        finally:
            self._finish(job)

    def _stop_job(self, job: Job, failure: DeviceError) -> dict:
        """No controller offers a gentler stop for its long commands, so stopping one means ESTOP,
        waiting for the command to end, then RESET; then `failure` is raised. If it finished
        before the stop took effect its DONE fields are returned instead: the work was done and
        must be recorded."""
        self.estop()
        deadline = self._now() + CANCEL_WAIT_S
        while self._now() < deadline:
            event = self._next_event(job, POLL_S)
            if event is not None and event.kind == "done":
                self.request("RESET")
                return dict(event.fields)
            if event is not None and event.kind == "error":
                break
        self.request("RESET")
        raise failure

    def _start(self, name: str, args: dict) -> Job:
        raise NotImplementedError

    def _next_event(self, job: Job, wait_s: float):
        raise NotImplementedError

    def _finish(self, job: Job) -> None:
        raise NotImplementedError

    def _now(self) -> float:
        raise NotImplementedError

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()


class SerialBackend(Backend):
    """A controller on a serial port (real, or a pty served by sim_hardware.pty_host).
    Timeouts are wall-clock seconds; keyword options go to SerialLink."""

    def __init__(self, port: str, baud: int = 115200, long_timeout_s: float = Backend.long_timeout_s,
                 **link_options):
        self.link = SerialLink(port, baud, **link_options)
        self.label = port
        self.long_timeout_s = long_timeout_s

    def open(self) -> dict:
        self.link.open()
        try:
            identity = self.link.command("ID")
            identity.pop("dseq", None)  # link bookkeeping, already used by the reader
            _check_protocol(identity, self.label)
        except BaseException:
            self.link.close()
            raise
        return identity

    def close(self) -> None:
        self.link.close()

    def request(self, name: str, **args) -> dict:
        return self.link.command(name, args)

    def subscribe(self, callback):
        return self.link.subscribe(callback)

    def _start(self, name, args):
        return self.link.start(name, args)[0]

    def _next_event(self, job, wait_s):
        return self.link.next_event(job, wait_s)

    def _finish(self, job):
        self.link.finish(job)

    def _now(self):
        return time.monotonic()


class SimBackend(Backend):
    """A firmware model in this process, on its own simulated clock.

    rate 0: simulated time advances only while a long command runs, as fast as the model
    allows (tests, benchmarks). rate > 0: a thread ticks the model continuously at `rate`
    simulated seconds per wall second, like a powered controller. Timeouts count simulated
    seconds, so a test behaves the same at any rate. Long commands of two motion groups
    overlap in simulated time only with rate > 0: at rate 0 each caller ticks until its own
    command ends, so which one the other's ticks cover depends on thread scheduling.
    """

    def __init__(self, firmware, rate: float = 0.0, dt: float = 1 / 80,
                 long_timeout_s: float = Backend.long_timeout_s, label: str = ""):
        if dt <= 0 or rate < 0:
            raise ValueError("dt must be > 0 and rate >= 0")
        self.firmware = firmware
        self.rate = rate
        self.dt = dt  # assumption: 1/80 s, the pty host's tick, so both backends step alike
        self.long_timeout_s = long_timeout_s
        self.label = label or f"sim:{getattr(firmware, 'device_kind', type(firmware).__name__)}"
        self._lock = threading.RLock()
        self._req = 0
        self._jobs: dict[int, Job] = {}
        self._subscribers: list = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def open(self) -> dict:
        identity = self.request("ID")
        identity.setdefault("proto", protocol.PROTOCOL_VERSION)
        if self.rate > 0 and self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._tick_loop, name=self.label, daemon=True)
            self._thread.start()
        return identity

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    @property
    def sim_time(self) -> float:
        return self.firmware.sim_time

    def request(self, name: str, **args) -> dict:
        with self._lock:
            self._req = protocol.next_seq(self._req)
            return self._handle(self._req, name, args)

    def subscribe(self, callback):
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe():
            with self._lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)
        return unsubscribe

    def _handle(self, req: int, name: str, args: dict) -> dict:
        try:
            return dict(self.firmware.handle(req, name, {k: protocol.format_value(v) for k, v in args.items()}))
        except FirmwareError as exc:
            raise DeviceError(exc.code, exc.text, self.label, name) from None

    def _start(self, name, args):
        with self._lock:
            self._req = protocol.next_seq(self._req)
            job = Job(self._req, name)
            self._jobs[job.seq] = job
            try:
                self._handle(job.seq, name, args)
            except DeviceError:
                del self._jobs[job.seq]
                raise
            return job

    def _next_event(self, job, wait_s):
        if self.rate == 0:
            with self._lock:
                for _ in range(max(1, round(wait_s / self.dt))):
                    if not job.events.empty():
                        break
                    self._tick()
            return None if job.events.empty() else job.events.get_nowait()
        try:
            return job.events.get(timeout=wait_s)
        except queue.Empty:
            return None

    def _finish(self, job):
        with self._lock:
            self._jobs.pop(job.seq, None)

    def _now(self):
        return self.firmware.sim_time

    def _tick(self) -> None:
        for event in self.firmware.tick(self.dt):
            if event.kind in ("done", "error"):
                job = self._jobs.get(event.req_id)
                if job is not None and job.name == event.name:
                    job.events.put(event)
                continue
            for job in self._jobs.values():
                job.events.put(event)
            for callback in self._subscribers:
                try:
                    callback(event)
                except Exception:  # as the serial link does: the controller's clock must go on
                    log.exception("%s: telemetry subscriber failed", self.label)

    def _tick_loop(self) -> None:
        start, ticks = time.monotonic(), 0
        while not self._stop.is_set():
            with self._lock:
                self._tick()
            ticks += 1
            delay = start + ticks * self.dt / self.rate - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)


def _check_protocol(identity: dict, label: str) -> None:
    theirs = identity.get("proto", "")
    if theirs.split(".")[0] != protocol.PROTOCOL_VERSION.split(".")[0]:
        raise DeviceError(errors.BAD_FRAME, f"controller speaks protocol {theirs!r}, "
                          f"this host {protocol.PROTOCOL_VERSION!r}", label, "ID")


def load_firmware(spec: str, **kwargs):
    """Construct a firmware model from 'package.module:Class'."""
    module_name, _, class_name = spec.partition(":")
    return getattr(importlib.import_module(module_name), class_name)(**kwargs)


def make_backend(kind: str, **params) -> Backend:
    """kind "serial": SerialBackend(port=..., baud=..., ...). kind "sim": SimBackend(firmware=...,
    rate=...), where firmware is a model object or a 'module:Class' spec built with the dict in
    params["firmware_args"]."""
    if kind == "serial":
        return SerialBackend(**params)
    if kind == "sim":
        firmware = params.pop("firmware")
        firmware_args = params.pop("firmware_args", None) or {}
        if isinstance(firmware, str):
            firmware = load_firmware(firmware, **firmware_args)
        return SimBackend(firmware, **params)
    raise ValueError(f"backend kind must be 'serial' or 'sim', not {kind!r}")


# ----- typed replies

def _convert(kind, raw: str, key: str):
    if kind is bool:
        if raw in ("1", "true", "yes"):
            return True
        if raw in ("0", "false", "no"):
            return False
        raise ValueError(f"{key}={raw!r} is not a boolean")
    return kind(raw)


def parse_reply(cls, fields: dict, label: str = "", command: str = ""):
    """Build dataclass `cls` from wire fields, converting each declared field to its type
    (int, float, bool, str). Fields the dataclass does not declare are kept, as strings, in its
    `extra` dict. A missing or malformed declared field raises DeviceError(BAD_FRAME)."""
    values, extra = {}, dict(fields)
    for spec in dataclasses.fields(cls):
        if spec.name == "extra":
            continue
        if spec.name not in extra:
            if spec.default is dataclasses.MISSING and spec.default_factory is dataclasses.MISSING:
                raise DeviceError(errors.BAD_FRAME, f"reply lacks field {spec.name!r}: {fields}", label, command)
            continue
        raw = extra.pop(spec.name)
        try:
            values[spec.name] = _convert(spec.type, raw, spec.name)
        except ValueError as exc:
            raise DeviceError(errors.BAD_FRAME, f"bad field: {exc}", label, command) from None
    return cls(**values, extra=extra)


@dataclasses.dataclass(frozen=True)
class Identity:
    device: str
    fw: str = ""
    proto: str = ""
    extra: dict = dataclasses.field(default_factory=dict)


class Device:
    """Front end shared by the typed drivers: opening, identity, stop and reset, telemetry."""

    kind = ""  # the device= value this driver expects from ID

    def __init__(self, backend: Backend):
        self.backend = backend
        self.identity: Identity | None = None

    def open(self) -> Identity:
        """Connect and identify. ID starts a new session on the controller, so it is sent only
        here, never while a long command is in flight."""
        identity = parse_reply(Identity, self.backend.open(), self.backend.label, "ID")
        if self.kind and identity.device != self.kind:
            self.backend.close()
            raise DeviceError(errors.BAD_ARGUMENT, f"expected a {self.kind} controller, found "
                              f"{identity.device!r}", self.backend.label, "ID")
        self.identity = identity
        return identity

    def close(self) -> None:
        self.backend.close()

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    def identify(self) -> Identity:
        if self.identity is None:
            raise DeviceError(errors.DISCONNECTED, "not opened", self.backend.label, "ID")
        return self.identity

    @property
    def sim_time(self) -> float | None:
        return self.backend.sim_time

    def estop(self) -> None:
        self.backend.estop()

    def reset(self) -> None:
        self.backend.request("RESET")

    def set_telemetry(self, hz: float, idle_hz: float | None = None) -> None:
        """Telemetry at `hz` while the controller works and `idle_hz` (default `hz`) at rest."""
        if idle_hz is None:
            self.backend.request("TELEM", hz=hz)
        else:
            self.backend.request("TELEM", hz=hz, idle_hz=idle_hz)

    def subscribe(self, callback):
        return self.backend.subscribe(callback)

    def _run(self, name: str, cls, on_event=None, cancel=None, timeout_s=None, **args):
        fields = self.backend.run(name, on_event=on_event, cancel=cancel, timeout_s=timeout_s, **args)
        return parse_reply(cls, fields, self.backend.label, name)

    def _request(self, name: str, cls, **args):
        return parse_reply(cls, self.backend.request(name, **args), self.backend.label, name)
