"""Serial protocol of the cell's controllers (see docs/serial_protocol.md).

One frame per line, readable on a terminal:

    $<seq> <TYPE> <NAME> key=value key="value with spaces"*<CRC16>\\n

The CRC is CRC-16/CCITT-FALSE over the bytes between `$` and `*`, written as four upper-case
hex digits. `$`, `*`, `"`, `\\` and control characters never appear raw inside a value (they are
quoted and escaped), so a receiver can resynchronise on the last `$` of a line and the last `*`.
Pure functions only: no I/O, no threads.
"""
import binascii
import re
from dataclasses import dataclass, field

from dispense_common import errors

PROTOCOL_VERSION = "1"

SEQ_MOD = 65536  # sequence numbers are 16-bit and wrap to 0

# Frame types. Host -> device: CMD. Device -> host replies carrying the command's seq: ACK, NAK.
# Device-originated frames carrying the device's own seq counter: DONE, ERR, TEL, EVT.
CMD = "CMD"
ACK = "ACK"
NAK = "NAK"
DONE = "DONE"
ERR = "ERR"
TEL = "TEL"
EVT = "EVT"
FRAME_TYPES = (CMD, ACK, NAK, DONE, ERR, TEL, EVT)
DEVICE_SEQ_TYPES = (DONE, ERR, TEL, EVT)

_KIND_OF_TYPE = {DONE: "done", ERR: "error", TEL: "telemetry", EVT: "event"}
_TYPE_OF_KIND = {kind: ftype for ftype, kind in _KIND_OF_TYPE.items()}

# A line longer than this is noise, not a frame: the longest real frame is a few hundred bytes.
MAX_LINE = 2048

_NAME_RE = re.compile(r"[A-Z][A-Z0-9_]*\Z")
_KEY_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_.]*\Z")
_HEADER_RE = re.compile(rb"(\d{1,5}) ([A-Z]+) ([A-Z][A-Z0-9_]*)")
# ASCII digits only: str.isdigit() also accepts characters such as "²" that int() refuses.
_SEQ_VALUE_RE = re.compile(r"[0-9]+\Z")
# Characters a value may carry unquoted; anything else forces quoting.
_PLAIN_VALUE_RE = re.compile(r"[!#%&'()+,\-./0-9:;<=>?@A-Z\[\]^_`a-z{|}~]+\Z")
# A `\xHH` escape's digits: int(..., 16) alone also takes "4", " 4" and "+4".
_HEX_BYTE_RE = re.compile(r"[0-9A-Fa-f]{2}\Z")
_ESCAPES = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\r": "\\r", "\t": "\\t"}
_UNESCAPES = {'"': '"', "\\": "\\", "n": "\n", "r": "\r", "t": "\t"}


@dataclass
class Event:
    """Something a controller reports: a finished command, telemetry, or an unsolicited event."""

    kind: str  # "done" | "error" | "telemetry" | "event"
    name: str
    fields: dict = field(default_factory=dict)
    req_id: int | None = None


@dataclass(frozen=True)
class Frame:
    seq: int
    type: str
    name: str
    fields: dict = field(default_factory=dict)


class FrameError(ValueError):
    """A line that is not a valid frame. `seq`/`type`/`name` are set when the header was legible,
    so that a device can NAK a corrupted command under the seq the host will recognise."""

    def __init__(self, code: int, text: str, seq: int | None = None, type: str | None = None,
                 name: str | None = None):
        super().__init__(text)
        self.code = code
        self.text = text
        self.seq = seq
        self.type = type
        self.name = name


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); binascii does it in C."""
    return binascii.crc_hqx(data, 0xFFFF)


def next_seq(seq: int) -> int:
    return (seq + 1) % SEQ_MOD


def seq_gap(expected: int, received: int) -> int:
    """How many frames were lost between the expected seq and the one received (0 = none)."""
    return (received - expected) % SEQ_MOD


def format_value(value) -> str:
    """Wire text of a Python value: bools as 1/0, everything else by str()."""
    if isinstance(value, bool):
        return "1" if value else "0"
    return str(value)


def quote(value: str) -> str:
    if value and _PLAIN_VALUE_RE.match(value):
        return value
    out = []
    for ch in value:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif 0x20 <= ord(ch) < 0x7F and ch not in "$*":
            out.append(ch)
        else:
            # Non-ASCII text (a herb's name on a tag) travels as escaped UTF-8 bytes.
            out.extend(f"\\x{b:02X}" for b in ch.encode("utf-8"))
    return '"' + "".join(out) + '"'


def encode(frame: Frame) -> bytes:
    if frame.type not in FRAME_TYPES:
        raise ValueError(f"unknown frame type {frame.type!r}")
    if not _NAME_RE.match(frame.name):
        raise ValueError(f"bad frame name {frame.name!r}")
    parts = [str(frame.seq % SEQ_MOD), frame.type, frame.name]
    for key, value in frame.fields.items():
        if not _KEY_RE.match(key):
            raise ValueError(f"bad field name {key!r}")
        parts.append(f"{key}={quote(format_value(value))}")
    body = " ".join(parts).encode("ascii")
    return b"$" + body + b"*%04X\n" % crc16(body)


def _header(body: bytes) -> dict:
    match = _HEADER_RE.match(body)
    if not match:
        return {}
    return {"seq": int(match.group(1)) % SEQ_MOD, "type": match.group(2).decode(),
            "name": match.group(3).decode()}


def decode(line: bytes) -> Frame:
    """Parse one line (with or without its newline). Bytes before the last `$` are ignored."""
    line = line.rstrip(b"\r\n")
    start = line.rfind(b"$")
    if start < 0:
        raise FrameError(errors.BAD_FRAME, "no frame start '$'")
    star = line.rfind(b"*")
    if star < start:
        raise FrameError(errors.BAD_FRAME, "no checksum: truncated frame", **_header(line[start + 1:]))
    body, check = line[start + 1:star], line[star + 1:]
    if len(check) != 4 or not re.fullmatch(rb"[0-9A-Fa-f]{4}", check):
        raise FrameError(errors.BAD_FRAME, "malformed checksum", **_header(body))
    if int(check, 16) != crc16(body):
        raise FrameError(errors.BAD_CHECKSUM, "checksum mismatch", **_header(body))
    try:
        tokens = _tokenize(body.decode("ascii"))
        if len(tokens) < 3 or not tokens[0].isdigit() or int(tokens[0]) >= SEQ_MOD \
                or tokens[1] not in FRAME_TYPES or not _NAME_RE.match(tokens[2]):
            raise ValueError("bad header")
        fields = {}
        for token in tokens[3:]:
            key, eq, raw = token.partition("=")
            if not eq or not _KEY_RE.match(key):
                raise ValueError(f"bad field {token!r}")
            fields[key] = _unquote(raw) if raw.startswith('"') else raw
    except ValueError as exc:  # includes UnicodeDecodeError
        raise FrameError(errors.BAD_FRAME, f"unparsable frame: {exc}", **_header(body)) from None
    return Frame(int(tokens[0]), tokens[1], tokens[2], fields)


def _tokenize(text: str) -> list[str]:
    """Split on spaces outside double quotes; quoted parts keep their quotes and escapes."""
    tokens, current, in_quotes, i = [], [], False, 0
    while i < len(text):
        ch = text[i]
        if in_quotes and ch == "\\":
            current.append(text[i:i + 2])
            i += 2
            continue
        if ch == '"':
            in_quotes = not in_quotes
        elif ch == " " and not in_quotes:
            if current:
                tokens.append("".join(current))
                current = []
            i += 1
            continue
        current.append(ch)
        i += 1
    if in_quotes:
        raise ValueError("unterminated quote")
    if current:
        tokens.append("".join(current))
    return tokens


def _unquote(raw: str) -> str:
    if len(raw) < 2 or not raw.endswith('"'):
        raise ValueError(f"bad quoted value {raw!r}")
    inner, out, i = raw[1:-1], bytearray(), 0
    while i < len(inner):
        ch = inner[i]
        if ch != "\\":
            out += ch.encode("ascii")
            i += 1
        elif inner[i + 1:i + 2] == "x":
            if not _HEX_BYTE_RE.match(inner[i + 2:i + 4]):
                raise ValueError(f"bad escape {inner[i:i + 4]!r} in {raw!r}")
            out.append(int(inner[i + 2:i + 4], 16))
            i += 4
        elif inner[i + 1:i + 2] in _UNESCAPES:
            out += _UNESCAPES[inner[i + 1]].encode("ascii")
            i += 2
        else:
            raise ValueError(f"bad escape in {raw!r}")
    return out.decode("utf-8")


class LineReader:
    """Reassembles frames from a byte stream: partial lines wait for more bytes, over-long
    lines are discarded up to the next newline, blank lines are skipped."""

    def __init__(self):
        self._buffer = bytearray()
        self._discarding = False

    def feed(self, data: bytes) -> list:
        """Return the complete lines' outcomes in order: Frame or FrameError per line."""
        self._buffer += data
        results = []
        while True:
            newline = self._buffer.find(b"\n")
            if newline < 0:
                if len(self._buffer) > MAX_LINE:
                    self._buffer.clear()
                    if not self._discarding:
                        results.append(FrameError(errors.BAD_FRAME, "line too long"))
                    self._discarding = True
                return results
            line = bytes(self._buffer[:newline])
            del self._buffer[:newline + 1]
            if self._discarding:
                self._discarding = False
                continue
            if len(line) > MAX_LINE:  # a line read whole never meets the check for partial ones
                results.append(FrameError(errors.BAD_FRAME, "line too long"))
                continue
            if not line.strip():
                continue
            try:
                results.append(decode(line))
            except FrameError as exc:
                results.append(exc)

    def clear(self) -> None:
        self._buffer.clear()
        self._discarding = False


def event_frame(seq: int, event: Event) -> Frame:
    """Frame for a firmware Event. A completion names its command by `req` (first field); an
    error carries `code` and `text` (defaulting from errors.ERROR_TEXT)."""
    ftype = _TYPE_OF_KIND[event.kind]
    fields = {}
    if ftype in (DONE, ERR):
        fields["req"] = str(event.req_id)
    if ftype == ERR:
        code = int(event.fields.get("code", errors.INTERNAL))
        fields["code"] = str(code)
        fields["text"] = event.fields.get("text") or errors.ERROR_TEXT.get(code, "error")
    for key, value in event.fields.items():
        fields.setdefault(key, format_value(value))
    return Frame(seq, ftype, event.name, fields)


def seq_field(frame: Frame, key: str) -> int:
    """The seq number in field `key` of a frame; FrameError(BAD_FRAME) if the value is not one.
    A CRC only proves the bytes arrived as sent, not that the sender wrote a number."""
    value = frame.fields[key]
    if not _SEQ_VALUE_RE.match(value):
        raise FrameError(errors.BAD_FRAME, f"{key}={value!r} is not a seq number", frame.seq,
                         frame.type, frame.name)
    return int(value)


def frame_event(frame: Frame) -> Event:
    """Inverse of event_frame for device-originated frames. A completion whose req is not a
    number raises FrameError(BAD_FRAME)."""
    fields, req_id = dict(frame.fields), None
    if frame.type in (DONE, ERR) and "req" in fields:
        req_id = seq_field(frame, "req")
        del fields["req"]
    return Event(_KIND_OF_TYPE[frame.type], frame.name, fields, req_id)


def error_of(fields: dict) -> tuple[int, str]:
    """The code and text of a NAK, an ERR or a rejected RESULT. A code that is not a number is
    INTERNAL, with the text naming what came, so that the caller still gets a DeviceError (a CRC
    only proves the bytes arrived as sent, not that the sender wrote a number)."""
    raw, text = str(fields.get("code", errors.INTERNAL)), fields.get("text", "")
    if _SEQ_VALUE_RE.match(raw):
        return int(raw), text
    return errors.INTERNAL, f"error code {raw!r} is not a number ({text or 'no text'})"


def nak_fields(code: int, text: str = "") -> dict:
    return {"code": str(code), "text": text or errors.ERROR_TEXT.get(code, "error")}
