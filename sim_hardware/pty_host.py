"""Serve firmware models on pseudo-terminals, as if each were a controller on a USB serial port.

`DeviceLink` is the controller's link layer (framing, NAKs, duplicate suppression, stored
outcomes for RESULT); it is generic so the firmware models only implement commands. `PtyHost`
gives every firmware its own pty behind a stable symlink, ticks all of them on one simulated
clock paced to wall time by a rate factor, and can inject transport faults for tests.
"""
import argparse
import collections
import concurrent.futures
import json
import logging
import os
import pathlib
import queue
import select
import signal
import shutil
import tempfile
import threading
import time
import tty
from dataclasses import dataclass, field

from dispense_common import errors, protocol
from dispense_common.device import load_firmware
from dispense_common.errors import FirmwareError
from dispense_common.protocol import ACK, CMD, NAK, Frame

log = logging.getLogger(__name__)


@dataclass
class _Record:
    """What the link remembers about one accepted or rejected command."""

    name: str
    args: dict
    reply: bytes  # the ACK or NAK exactly as sent, replayed for a retransmitted seq
    state: str  # accepted | rejected | done | error
    outcome: protocol.Event | None = None


class DeviceLink:
    """Link layer of one controller: bytes in, frames out through `send`.

    A retransmitted command (same seq, same name and arguments) is answered from the record and
    never executed twice. `ID` opens a new host session and forgets the previous session's
    records, so a restarted host that counts seqs from 1 again is not mistaken for a
    retransmission (the byte stream is ordered, so a retransmitted ID always arrives before the
    session's next command and clearing again loses nothing). `RESULT req=<seq>` reports a command's state and, if it has finished,
    sends its DONE/ERR frame again under a fresh device seq.
    """

    # Enough to cover a long command while the host polls STATUS at 50 Hz for over a minute.
    RECORDS = 4096

    def __init__(self, firmware, send):
        self.firmware = firmware
        self._send = send
        self._reader = protocol.LineReader()
        self._device_seq = 0
        self._records: collections.OrderedDict[int, _Record] = collections.OrderedDict()
        self.stats = collections.Counter()

    def reset_input(self) -> None:
        """Forget a partial line (the port was replaced)."""
        self._reader.clear()

    def receive(self, data: bytes) -> None:
        for item in self._reader.feed(data):
            if isinstance(item, protocol.FrameError):
                self.stats["bad_frames"] += 1
                if item.type == CMD and item.seq is not None:
                    self._send(protocol.encode(Frame(item.seq, NAK, item.name,
                                                     protocol.nak_fields(item.code, item.text))))
            elif item.type == CMD:
                self._command(item)
            else:
                self.stats["ignored_frames"] += 1

    def emit(self, events) -> None:
        """Frame the firmware's events; completions are also kept for RESULT."""
        for event in events:
            if event.kind in ("done", "error"):
                record = self._records.get(event.req_id)
                if record is not None and record.name == event.name:
                    record.state, record.outcome = event.kind, event
            self._send_event(event)

    def _send_event(self, event) -> None:
        self._send(protocol.encode(protocol.event_frame(self._device_seq, event)))
        self._device_seq = protocol.next_seq(self._device_seq)

    def _command(self, frame: Frame) -> None:
        if frame.name == "ID":
            # Never answered from the record: a restarted host's first ID looks exactly like a
            # retransmission. Answering it twice is harmless, it only reads.
            self._records.clear()
        else:
            record = self._records.get(frame.seq)
            if record is not None and record.name == frame.name and record.args == frame.fields:
                self.stats["duplicates"] += 1
                self._send(record.reply)
                return
        if frame.name == "RESULT":
            self._result(frame)
            return
        try:
            fields = self.firmware.handle(frame.seq, frame.name, dict(frame.fields))
            if frame.name == "ID":
                fields.setdefault("proto", protocol.PROTOCOL_VERSION)
                fields["dseq"] = str(self._device_seq)  # lets the host check gaps from the start
            reply, state = Frame(frame.seq, ACK, frame.name, fields), "accepted"
        except FirmwareError as exc:
            reply, state = Frame(frame.seq, NAK, frame.name, protocol.nak_fields(exc.code, exc.text)), "rejected"
        except Exception as exc:  # a firmware bug must not take the whole host down
            log.exception("firmware failed on %s", frame.name)
            reply = Frame(frame.seq, NAK, frame.name, protocol.nak_fields(errors.INTERNAL, repr(exc)))
            state = "rejected"
        data = protocol.encode(reply)
        if frame.name != "ID":
            self._records[frame.seq] = _Record(frame.name, dict(frame.fields), data, state)
            self._records.move_to_end(frame.seq)
            while len(self._records) > self.RECORDS:
                self._records.popitem(last=False)
        self._send(data)

    def _result(self, frame: Frame) -> None:
        try:
            req = int(frame.fields["req"])
        except (KeyError, ValueError):
            self._send(protocol.encode(Frame(frame.seq, NAK, frame.name,
                                             protocol.nak_fields(errors.BAD_ARGUMENT, "RESULT needs req=<seq>"))))
            return
        record = self._records.get(req)
        fields = {"req": str(req), "state": record.state if record else "unknown"}
        if record is not None:
            fields["cmd"] = record.name
            if record.state == "rejected":
                fields.update(protocol.decode(record.reply).fields)
        self._send(protocol.encode(Frame(frame.seq, ACK, frame.name, fields)))
        if record is not None and record.outcome is not None:
            self._send_event(record.outcome)


@dataclass
class _Faults:
    """Transport faults armed on one port; `match` selects frames by a byte substring."""

    corrupt_out: int = 0
    corrupt_out_match: bytes = b""
    drop_out: int = 0
    drop_out_match: bytes = b""
    corrupt_in: int = 0
    latency_s: float = 0.0


def _flip_before_checksum(frame: bytes) -> bytes:
    """Damage one character in the body (the one before `*`): the frame stays legible but its
    checksum no longer matches, like a single bit error on the wire."""
    star = frame.rfind(b"*")
    if star <= 1:
        return frame
    damaged = bytearray(frame)
    damaged[star - 1] ^= 0x01
    return bytes(damaged)


@dataclass
class _Port:
    name: str
    link_path: pathlib.Path
    link: DeviceLink | None = None
    master: int | None = None
    slave: int | None = None
    pts: str = ""
    back_at: float | None = None  # wall time the port reappears after a disconnect
    outbox: collections.deque = field(default_factory=collections.deque)  # (release time, bytes)
    pending: bytearray = field(default_factory=bytearray)
    faults: _Faults = field(default_factory=_Faults)

    @property
    def up(self) -> bool:
        return self.master is not None


class PtyHost:
    """Serve firmware objects on pseudo-terminals, one port each, on one simulated clock.

    `ports` maps each firmware's name to a stable symlink (like /dev/serial/by-id/...) that is
    re-pointed to a fresh pty after an injected disconnect. `rate` paces simulated time against
    wall time (1.0 real time, 30 thirty times faster, 0 as fast as possible). `on_tick(sim_time)`
    runs in the host thread after every tick; so do functions passed to `call`, which is the
    safe way to touch a firmware (inject, truth) while the host runs, and to `call_held`, for the
    simulation's own slow work (rendering a camera frame), during which the clock stands still.
    """

    # Unread output beyond this is dropped, as a controller's UART does when nobody reads.
    MAX_PENDING = 65536

    def __init__(self, firmwares: dict, dt: float = 1 / 80, rate: float = 1.0,
                 link_dir: str | os.PathLike | None = None, ports_file: str | os.PathLike | None = None,
                 on_tick=None):
        if dt <= 0 or rate < 0:
            raise ValueError("dt must be > 0 and rate >= 0")
        self.firmwares = dict(firmwares)
        self.dt = dt  # assumption: 1/80 s default matches the HX711's 80 SPS mode (datasheet)
        self.rate = rate
        self.on_tick = on_tick
        self._own_link_dir = link_dir is None
        self.link_dir = pathlib.Path(link_dir or tempfile.mkdtemp(prefix="dispense-ports-"))
        self.link_dir.mkdir(parents=True, exist_ok=True)
        self.ports_file = pathlib.Path(ports_file) if ports_file else None
        self._ports = {name: _Port(name, self.link_dir / name) for name in self.firmwares}
        self._ticks = 0
        self._calls: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.lag_s = 0.0  # how far the clock fell behind its pace at worst
        self.held_s = 0.0  # wall seconds the clock stood still for `call_held`, in all
        for port in self._ports.values():
            port.link_path.parent.mkdir(parents=True, exist_ok=True)  # "powder_2/shelf_1": a cell's folder
            port.link = DeviceLink(self.firmwares[port.name], lambda data, p=port: self._queue_out(p, data))
            self._open_pty(port)
        if self.ports_file:
            self.ports_file.write_text(json.dumps(self.ports, indent=2) + "\n")

    # ----- public API

    @property
    def ports(self) -> dict[str, str]:
        return {name: str(port.link_path) for name, port in self._ports.items()}

    @property
    def sim_time(self) -> float:
        return self._ticks * self.dt

    def link(self, name: str) -> DeviceLink:
        return self._ports[name].link

    def start(self) -> "PtyHost":
        self._thread = threading.Thread(target=self.serve_forever, name="pty-host", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        for port in self._ports.values():
            self._close_pty(port)
        os.close(self._wake_r)
        os.close(self._wake_w)
        if self.ports_file:
            self.ports_file.unlink(missing_ok=True)
        if self._own_link_dir:
            shutil.rmtree(self.link_dir, ignore_errors=True)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def call(self, fn, *args, **kwargs):
        """Run fn in the host thread between ticks and return its result."""
        return self._call(fn, args, kwargs, held=False)

    def call_held(self, fn, *args, **kwargs):
        """As `call`, with the simulated clock held while fn runs: the wall time it takes is
        the simulation's, not the devices'. Without the hold, an 80 ms render at 60 x would cost
        the cell about 5 simulated seconds that no real camera takes, and a different number of
        them at every rate."""
        return self._call(fn, args, kwargs, held=True)

    def _call(self, fn, args, kwargs, held: bool):
        if self._thread is None or threading.current_thread() is self._thread:
            return fn(*args, **kwargs)
        future = concurrent.futures.Future()
        self._calls.put((fn, args, kwargs, future, held))
        self._wake()
        return future.result(timeout=10)

    def disconnect(self, name: str, down_s: float = 0.3) -> None:
        """Make the port vanish (the client sees the device unplugged) and come back, as a new
        pty behind the same symlink, after down_s wall seconds. The firmware keeps running."""
        def unplug():
            port = self._ports[name]
            self._close_pty(port)
            port.back_at = time.monotonic() + down_s
        self.call(unplug)

    def corrupt(self, name: str, frames: int = 1, direction: str = "out", match: bytes = b"") -> None:
        """Damage the next `frames` frames sent by the device ("out", optionally only frames
        containing `match`, e.g. b" ACK ") or received by it ("in")."""
        def arm():
            faults = self._ports[name].faults
            if direction == "out":
                faults.corrupt_out, faults.corrupt_out_match = frames, match
            elif direction == "in":
                faults.corrupt_in = frames
            else:
                raise ValueError(f"direction must be 'in' or 'out', not {direction!r}")
        self.call(arm)

    def drop(self, name: str, frames: int = 1, match: bytes = b"") -> None:
        """Lose the next `frames` frames the device sends (only those containing `match`)."""
        def arm():
            faults = self._ports[name].faults
            faults.drop_out, faults.drop_out_match = frames, match
        self.call(arm)

    def set_latency(self, name: str, seconds: float) -> None:
        """Delay every frame the device sends by `seconds` of wall time."""
        def arm():
            self._ports[name].faults.latency_s = seconds
        self.call(arm)

    def send_raw(self, name: str, data: bytes) -> None:
        """Write bytes to the host side as they are (line noise, garbage between frames)."""
        self.call(lambda: self._ports[name].outbox.append((time.monotonic(), data)))

    def serve_forever(self) -> None:
        pace_start, paced_ticks = time.monotonic(), 0
        while not self._stop.is_set():
            pace_start += self._run_calls()  # after a held call the clock resumes where it stood
            now = time.monotonic()
            if self.rate > 0:
                due = pace_start + paced_ticks * self.dt / self.rate
                if now - due > 0.25:  # fell far behind: stop trying to catch up
                    self.lag_s = max(self.lag_s, now - due)
                    pace_start, paced_ticks, due = now, 0, now
                timeout = max(0.0, min(due, self._next_io_time(due)) - now)
            else:
                due, timeout = now, 0.0
            self._poll(timeout)
            now = time.monotonic()
            if now >= due:
                self._tick()
                paced_ticks += 1
            self._flush(now)
            self._replug(now)

    # ----- internals

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except (BlockingIOError, OSError):
            pass  # a wake-up is already pending, or the host is shut down

    def _run_calls(self) -> float:
        """Run the queued calls; returns the wall seconds the held ones took."""
        held_s = 0.0
        while True:
            try:
                fn, args, kwargs, future, held = self._calls.get_nowait()
            except queue.Empty:
                self.held_s += held_s
                return held_s
            start = time.monotonic()
            try:
                future.set_result(fn(*args, **kwargs))
            except Exception as exc:
                future.set_exception(exc)
            if held:
                held_s += time.monotonic() - start

    def _next_io_time(self, default: float) -> float:
        times = [default]
        for port in self._ports.values():
            if port.outbox:
                times.append(port.outbox[0][0])
            if port.back_at is not None:
                times.append(port.back_at)
        return min(times)

    def _poll(self, timeout: float) -> None:
        fds = {port.master: port for port in self._ports.values() if port.up}
        wfds = [port.master for port in self._ports.values() if port.up and port.pending]
        readable, writable, _ = select.select([*fds, self._wake_r], wfds, [], timeout)
        if self._wake_r in readable:
            os.read(self._wake_r, 4096)
        for fd in readable:
            port = fds.get(fd)
            if port is None:
                continue
            data = os.read(fd, 4096)
            if port.faults.corrupt_in and b"*" in data:
                port.faults.corrupt_in -= 1
                data = _flip_before_checksum(data)
            port.link.receive(data)
        for fd in writable:
            self._write_pending(fds[fd])

    def _tick(self) -> None:
        for name, firmware in self.firmwares.items():
            events = firmware.tick(self.dt)
            if events:
                self._ports[name].link.emit(events)
        self._ticks += 1
        if self.on_tick is not None:
            self.on_tick(self.sim_time)

    def _queue_out(self, port: _Port, data: bytes) -> None:
        faults = port.faults
        if faults.drop_out and faults.drop_out_match in data:
            faults.drop_out -= 1
            return
        if faults.corrupt_out and faults.corrupt_out_match in data:
            faults.corrupt_out -= 1
            data = _flip_before_checksum(data)
        port.outbox.append((time.monotonic() + faults.latency_s, data))

    def _flush(self, now: float) -> None:
        for port in self._ports.values():
            while port.outbox and port.outbox[0][0] <= now:
                data = port.outbox.popleft()[1]
                if port.up:
                    port.pending += data
            if port.pending:
                if len(port.pending) > self.MAX_PENDING:
                    del port.pending[:len(port.pending) - self.MAX_PENDING]
                self._write_pending(port)

    def _write_pending(self, port: _Port) -> None:
        try:
            written = os.write(port.master, port.pending)
        except BlockingIOError:
            return
        del port.pending[:written]

    def _open_pty(self, port: _Port) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        port.master, port.slave, port.pts = master, slave, os.ttyname(slave)
        # The host keeps the slave open so the master never sees EIO between clients.
        tmp = port.link_path.with_name(port.link_path.name + ".new")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(port.pts)
        os.replace(tmp, port.link_path)
        port.link.reset_input()

    def _close_pty(self, port: _Port) -> None:
        if port.master is None:
            return
        port.link_path.unlink(missing_ok=True)
        os.close(port.master)
        os.close(port.slave)
        port.master = port.slave = None
        port.pending.clear()

    def _replug(self, now: float) -> None:
        for port in self._ports.values():
            if port.back_at is not None and now >= port.back_at:
                port.back_at = None
                self._open_pty(port)


def _load(spec: str):
    """'name=package.module:Class[:{json constructor arguments}]' -> (name, firmware)."""
    name, _, target = spec.partition("=")
    module_name, _, rest = target.partition(":")
    class_name, _, kwargs = rest.partition(":")
    return name, load_firmware(f"{module_name}:{class_name}", **(json.loads(kwargs) if kwargs else {}))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("device", nargs="+",
                        help="name=module:Class[:{json arguments}], e.g. "
                             "claw=sim_hardware.claw_firmware:ClawFirmware:'{\"seed\": 1}'")
    parser.add_argument("--rate", type=float, default=1.0, help="sim seconds per wall second (0 = max)")
    parser.add_argument("--dt", type=float, default=1 / 80, help="simulated tick in seconds")
    parser.add_argument("--link-dir", help="directory for the stable port symlinks")
    parser.add_argument("--ports-file", help="write {name: port path} JSON here")
    options = parser.parse_args(argv)
    firmwares = dict(_load(spec) for spec in options.device)
    host = PtyHost(firmwares, dt=options.dt, rate=options.rate, link_dir=options.link_dir,
                   ports_file=options.ports_file)
    for name, path in host.ports.items():
        print(f"{name}: {path}", flush=True)
    # SIGTERM is the supervisor's stop; SIGINT may arrive ignored from a background parent.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        host.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        host.stop()


if __name__ == "__main__":
    main()
