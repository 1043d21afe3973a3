"""rosbag2-compatible MCAP bags: writer, reader, crash recovery and the message definitions inside.

A bag is a directory `<name>/` holding `metadata.yaml` and `<name>_0.mcap`, laid out the way
ROS 2 Jazzy's rosbag2 (storage plugin rosbag2_storage_mcap) writes them, so that `ros2 bag info`,
`ros2 bag play`, Foxglove and the `rosbags` library open our bags unchanged:
  - MCAP profile `ros2`; one schema per type, named `pkg/msg/Type`, encoding `ros2msg`, holding
    the .msg text followed by every dependency's text (rosbag2's local_message_definition_source);
    action feedback (`pkg/action/A_FeedbackMessage`), for which no .msg file exists, gets its
    text from the .action file, with the real type names so its RIHS01 hash checks out (stock
    rosbag2 stores no text for it at all; Foxglove's Python ros2msg parser, mcap_ros2, refuses
    those names, since .msg names have no underscore, and so decodes every channel but these);
  - one channel per topic, message encoding `cdr`, metadata `offered_qos_profiles` (the QoS YAML
    of metadata version 9) and `topic_type_hash` (RIHS01_...);
  - chunks compressed with zstd or lz4, each followed by its message indexes;
  - at close a `rosbag2` metadata record (`serialized_metadata`), the summary and the footer.

Crash safety: a dose record must be on disk once it is published. The file always ends in a
valid empty tail (Data End + a footer without summary + magic) that every append overwrites and
re-writes in the same write, so a process killed between two writes leaves a complete MCAP file
that stock readers scan linearly. Topics named in `sync_topics` close the chunk and fsync at
once. If a kill lands inside a write, BagReader still reads every record up to the truncated one.
metadata.yaml is written when the bag opens and whenever a topic is added (so it always lists the
topics), at the first chunk (so that a bag cut short plays: `ros2 bag play` starts at its
starting_time), and with the final counts at close; after a crash `reindex()` (or `ros2 bag
reindex`) makes its counts exact.

Everything here is ROS-free except `message_class()`/deserialisation, which import the generated
Python message modules lazily.
"""
from __future__ import annotations

import functools
import importlib
import json
import os
import re
import struct
import sys
import zlib
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import yaml
import zstandard

ROS_DISTRO = "jazzy"
METADATA_VERSION = 9  # rosbag2 Jazzy writes metadata.yaml version 9 (QoS policies as strings)
STORAGE_ID = "mcap"
PROFILE = "ros2"  # MCAP spec, ros2 profile
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
LIBRARY = "dispense_tools.bag"
# mcap C++ library default McapWriterOptions::chunkSize (1024 * 768), which rosbag2 keeps.
CHUNK_SIZE = 768 * 1024
# assumption: zstd's own default level; fast enough that chunk compression never limits the recorder.
ZSTD_LEVEL = 3
# rmw/time.h RMW_DURATION_INFINITE = {9223372036 s, 854775807 ns}; the graph reports it so.
DURATION_INFINITE_NS = 9223372036854775807
INT64_MAX = 2**63 - 1
DEFINITION_SEPARATOR = "=" * 80  # rosbag2 local_message_definition_source delimiter

# MCAP record opcodes (MCAP specification, "Records").
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F
MAGIC = b"\x89MCAP0\r\n"

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time
_MESSAGE_FIELDS = struct.Struct("<HIQQ")
_CHUNK_FIELDS = struct.Struct("<QQQI")  # start time, end time, uncompressed size, uncompressed crc


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD_HEAD.pack(opcode, len(body)) + body


def _string(text: str) -> bytes:
    data = text.encode()
    return _U32.pack(len(data)) + data


def _string_map(items: dict[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in items.items())
    return _U32.pack(len(body)) + body


# Written after the last record whenever the file is extended, and overwritten by the next append:
# Data End (no data CRC) and a footer with no summary, so the file is complete at every moment.
_OPEN_TAIL = _record(OP_DATA_END, _U32.pack(0)) + _record(OP_FOOTER, struct.pack("<QQI", 0, 0, 0)) + MAGIC


# ---------------------------------------------------------------------------------------------
# QoS as rosbag2 records it

_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")  # rmw/types.h enum order
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
               "best_available")


def _duration(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy(value, names: tuple[str, ...]) -> str:
    # metadata version <= 8 stored policies as rmw enum integers, version 9 as rmw strings.
    return names[value] if isinstance(value, int) else str(value)


@dataclass(frozen=True)
class Qos:
    """One QoS profile, with the rmw policy names rosbag2 writes (`keep_last`, `transient_local`...)."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline_ns: int = DURATION_INFINITE_NS
    lifespan_ns: int = DURATION_INFINITE_NS
    liveliness: str = "automatic"
    liveliness_lease_duration_ns: int = DURATION_INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict:
        """The mapping rosbag2 Jazzy writes for one profile (key order as rosbag2_storage/qos.cpp)."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": _duration(self.deadline_ns),
            "lifespan": _duration(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": _duration(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, item: dict) -> Qos:
        def ns(key: str) -> int:
            return int(item[key]["sec"]) * 1_000_000_000 + int(item[key]["nsec"])

        return cls(
            history=_policy(item["history"], _HISTORY),
            depth=int(item["depth"]),
            reliability=_policy(item["reliability"], _RELIABILITY),
            durability=_policy(item["durability"], _DURABILITY),
            deadline_ns=ns("deadline"),
            lifespan_ns=ns("lifespan"),
            liveliness=_policy(item["liveliness"], _LIVELINESS),
            liveliness_lease_duration_ns=ns("liveliness_lease_duration"),
            avoid_ros_namespace_conventions=bool(item["avoid_ros_namespace_conventions"]),
        )


def qos_yaml(profiles: Iterable[Qos]) -> str:
    """The `offered_qos_profiles` channel metadata string, as rosbag2 serialises the QoS list."""
    return _dump_yaml([q.to_dict() for q in profiles]).rstrip("\n")


def parse_qos_yaml(text: str) -> tuple[Qos, ...]:
    return tuple(Qos.from_dict(item) for item in (yaml.safe_load(text) or []))


def subscription_qos(offers: Iterable[Qos], depth: int) -> Qos:
    """The QoS a recorder asks for so it matches every publisher (rosbag2 adapt_request_to_offers).

    Reliable only if every publisher is reliable; transient-local only if every publisher is, so
    latched messages are received; deadline and liveliness left unspecified (compatible with all).
    """
    offers = list(offers)
    if not offers:
        return Qos(depth=depth)
    return Qos(
        depth=depth,
        reliability="reliable" if all(q.reliability == "reliable" for q in offers) else "best_effort",
        durability="transient_local" if all(q.durability == "transient_local" for q in offers)
        else "volatile",
    )


def replay_qos(offers: Iterable[Qos]) -> Qos:
    """The QoS to publish a recorded topic with (rosbag2 adapt_offer_to_recorded_offers).

    The recorded offer if all publishers agreed on the policies that decide compatibility, with
    history reset to keep-last 10 (the graph does not report the publishers' history); otherwise
    the default profile.
    """
    offers = list(offers)

    def compat(q: Qos) -> tuple:
        return q.reliability, q.durability, q.deadline_ns, q.liveliness, q.liveliness_lease_duration_ns

    if offers and all(compat(q) == compat(offers[0]) for q in offers):
        return replace(offers[0], history="keep_last", depth=10)
    return Qos()


# ---------------------------------------------------------------------------------------------
# YAML in the layout yaml-cpp (rosbag2) emits: block style, indented sequences, "" and ~

class _RosbagYamlDumper(yaml.SafeDumper):
    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)

    def ignore_aliases(self, data):
        return True  # yaml-cpp writes repeated values out, never as &anchors


_RosbagYamlDumper.add_representer(
    type(None), lambda dumper, _: dumper.represent_scalar("tag:yaml.org,2002:null", "~"))
_RosbagYamlDumper.add_representer(
    str, lambda dumper, s: dumper.represent_scalar("tag:yaml.org,2002:str", s, style='"' if not s else None))


def _dump_yaml(data) -> str:
    return yaml.dump(data, Dumper=_RosbagYamlDumper, default_flow_style=False, sort_keys=False,
                     width=1 << 20, allow_unicode=True)


# ---------------------------------------------------------------------------------------------
# Message definitions from the installed interface files

class DefinitionNotFound(LookupError):
    """No installed interface file defines this type (package not on AMENT_PREFIX_PATH?)."""


# rosbag2 local_message_definition_source: the first token of a line is a field or constant type.
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_UNQUALIFIED_FIELD = re.compile(r"^(\s*)([A-Za-z][A-Za-z0-9_]*)(?=(?:\[[^\]]*\])?\s)", re.MULTILINE)
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring"})
_ACTION_PARTS = ("Goal", "Result", "Feedback")  # the three sections of a .action file, in order


def split_type(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, 'msg', 'Type'); 'pkg/action/A_Goal' -> (pkg, 'action', 'A_Goal')."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3 and parts[1] in ("msg", "action"):
        return parts[0], parts[1], parts[2]
    raise DefinitionNotFound(f"not a message type name: {type_name!r}")


def _share_dir(package: str) -> Path:
    # The PyPI ROS wheels install share/ into the venv without setting AMENT_PREFIX_PATH.
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] or [sys.prefix]
    for prefix in prefixes:
        if (Path(prefix) / "share" / package).is_dir():
            return Path(prefix) / "share" / package
    raise DefinitionNotFound(f"package {package!r} is not under {os.pathsep.join(prefixes)}")


def _read_interface(path: Path) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        raise DefinitionNotFound(str(path)) from None


def _qualify(text: str, package: str) -> str:
    # Types inside a .action file name the package's msg namespace; written out in full so that
    # readers resolve them there and not in the action namespace of the generated type.
    def qualify(m: re.Match) -> str:
        return m.group(0) if m.group(2) in _PRIMITIVES else f"{m.group(1)}{package}/{m.group(2)}"

    return _UNQUALIFIED_FIELD.sub(qualify, text)


def _definition_text(type_name: str) -> tuple[str, str]:
    """(own text, package) of one type: share/<pkg>/msg/<T>.msg, or the .action it comes from."""
    package, namespace, name = split_type(type_name)
    share = _share_dir(package)
    if namespace == "msg":
        return _read_interface(share / "msg" / f"{name}.msg"), package
    action, _, part = name.rpartition("_")
    if part == "FeedbackMessage":
        # rosidl_parser's generated wrapper of the feedback, published on <action>/_action/feedback.
        # Its feedback field keeps the full name pkg/action/A_Feedback: readers that check the
        # RIHS01 hash of the text (rosbags) need the real type names.
        return f"unique_identifier_msgs/UUID goal_id\n{package}/action/{action}_Feedback feedback\n", package
    if part not in _ACTION_PARTS:
        raise DefinitionNotFound(f"no definition for {type_name!r}")
    text = _read_interface(share / "action" / f"{action}.action")
    sections = re.split(r"^---[ \t]*$\n?", text, flags=re.MULTILINE)
    return _qualify(sections[_ACTION_PARTS.index(part)], package), package


def _dependencies(text: str, package: str) -> list[str]:
    found = set()
    for token in _FIELD_TYPE.findall(text):
        if token not in _PRIMITIVES:
            found.add(token if "/" in token else f"{package}/{token}")
    return sorted(found)  # rosbag2 keeps them in a std::set


def message_definition(type_name: str) -> str:
    """The full ros2msg schema text rosbag2 stores for a type.

    The type's own text, then each dependency not yet written, depth first in name order, each
    after a line of 80 '=' and a line `MSG: pkg/Type`.
    """
    seen: set[str] = set()

    def expand(name: str) -> str:
        text, package = _definition_text(name)
        for dep in _dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                text += f"\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n" + expand(dep)
        return text

    return expand(type_name)


def type_description_hash(type_name: str) -> str:
    """RIHS01 type hash from the installed .json type description, '' if there is none."""
    package, namespace, name = split_type(type_name)
    stem = name if namespace == "msg" else name.rpartition("_")[0]
    full = f"{package}/{namespace}/{name}"
    try:
        description = json.loads(_read_interface(_share_dir(package) / namespace / f"{stem}.json"))
    except DefinitionNotFound:
        return ""
    return next((h["hash_string"] for h in description["type_hashes"] if h["type_name"] == full), "")


@functools.lru_cache(maxsize=None)
def message_class(type_name: str):
    """The generated Python class of a message type (imports its package; needs it installed)."""
    package, namespace, name = split_type(type_name)
    module = importlib.import_module(f"{package}.{namespace}")
    if namespace == "msg":
        return getattr(module, name)
    action, _, part = name.rpartition("_")
    holder = getattr(module, action)
    return getattr(holder.Impl if part == "FeedbackMessage" else holder, part)


@functools.lru_cache(maxsize=None)
def _importable_class(type_name: str):
    try:
        return message_class(type_name)
    except (ImportError, AttributeError, DefinitionNotFound):
        return None


def _decoder(info) -> Callable[[bytes], object] | None:
    """How to decode a topic's messages (see BagReader.messages), or None."""
    cls = _importable_class(info.type)
    if cls is not None:
        try:
            current = message_definition(info.type)
        except DefinitionNotFound:
            current = None
        if not info.definition or current == info.definition:
            from rclpy.serialization import deserialize_message
            return lambda data: deserialize_message(data, cls)
    if not info.definition:
        return None
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(info.definition, info.type))
    return lambda data: store.deserialize_cdr(data, info.type)


# ---------------------------------------------------------------------------------------------
# Topics, messages and metadata.yaml

@dataclass(frozen=True)
class TopicInfo:
    name: str
    type: str
    qos: tuple[Qos, ...] = ()
    type_hash: str = ""
    definition: str = ""  # ros2msg schema text as stored in the bag
    serialization_format: str = MESSAGE_ENCODING


@dataclass(slots=True)
class BagMessage:
    topic: str
    type: str
    log_time_ns: int
    data: bytes  # CDR
    publish_time_ns: int = 0
    sequence: int = 0
    message: object = None  # the rclpy message, when read with deserialize=True


def _bag_metadata(file_name: str, topics: Iterable[TopicInfo], counts: dict[str, int],
                  start_ns: int, end_ns: int) -> dict:
    """rosbag2_bagfile_information as rosbag2_storage/yaml.hpp encodes BagMetadata (key order)."""
    total = sum(counts.values())
    # rosbag2 starts starting_time at time_point::max() and only lowers it when a message comes.
    start = start_ns if total else INT64_MAX
    duration = {"nanoseconds": end_ns - start_ns if total else 0}
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": duration,
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": [q.to_dict() for q in t.qos],
                    "type_description_hash": t.type_hash,
                },
                "message_count": counts.get(t.name, 0),
            }
            for t in topics
        ],
        "compression_format": "",  # chunk compression belongs to the storage, not rosbag2_compression
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": duration, "message_count": total}],
        "custom_data": None,
        "ros_distro": ROS_DISTRO,
    }


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_metadata_file(bag_dir: Path, info: dict) -> None:
    # Written beside and renamed over, so a kill never leaves half a metadata.yaml.
    tmp = bag_dir / "metadata.yaml.tmp"
    with open(tmp, "w") as f:
        f.write(_dump_yaml({"rosbag2_bagfile_information": info}))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, bag_dir / "metadata.yaml")
    _fsync_dir(bag_dir)


def _compressor(compression: str):
    if compression == "zstd":
        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.compress
    if compression == "":
        return bytes
    raise ValueError(f"unknown chunk compression {compression!r}: use 'zstd', 'lz4' or ''")


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    if compression == "":
        return data
    raise ValueError(f"unknown chunk compression {compression!r}")


# ---------------------------------------------------------------------------------------------
# Writer

class BagWriter:
    """Writes one rosbag2 bag directory. Not thread-safe: call it from one thread.

    `sync_topics`: a message on one of these topics closes the current chunk and fsyncs the file
    before write() returns, so it survives a SIGKILL or a power cut from that moment on.
    """

    def __init__(self, path, *, compression: str = "zstd", chunk_size: int = CHUNK_SIZE,
                 sync_topics: Iterable[str] = ()):
        self.path = Path(path)
        self.path.mkdir(parents=True)  # like rosbag2, never write into an existing bag
        self.file_name = f"{self.path.name}_0.mcap"
        self._compression = compression
        self._compress = _compressor(compression)
        self._chunk_size = chunk_size
        self._sync_topics = set(sync_topics)
        self._fd = os.open(self.path / self.file_name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._end = 0  # where the next record goes; the open tail lies there
        self._topics: dict[str, TopicInfo] = {}
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._sync_channels: set[int] = set()
        self._schema_records: list[bytes] = []
        self._channel_records: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._counts: dict[int, int] = defaultdict(int)  # messages in chunks already written
        self._start_ns = INT64_MAX
        self._end_ns = 0
        self._new_chunk()
        self._append(MAGIC + _record(OP_HEADER, _string(PROFILE) + _string(LIBRARY)))
        self._write_metadata()
        self._closed = False

    # -- public API --------------------------------------------------------------------------

    def add_topic(self, name: str, type_name: str, qos: Iterable[Qos] = (), *,
                  type_hash: str | None = None) -> None:
        """Register a topic before writing to it. `qos`: the profiles its publishers offered."""
        if name in self._channel_ids:
            raise ValueError(f"topic {name} already added")
        schema_id = self._schema_ids.get(type_name)
        if schema_id is None:
            try:
                encoding, text = SCHEMA_ENCODING, message_definition(type_name)
            except DefinitionNotFound:
                encoding, text = "", ""  # rosbag2 too records a type it cannot find, without schema
            schema_id = self._schema_ids[type_name] = len(self._schema_ids) + 1
            data = text.encode()
            record = _record(OP_SCHEMA, _U16.pack(schema_id) + _string(type_name) + _string(encoding)
                             + _U32.pack(len(data)) + data)
            self._schema_records.append(record)
            self._append(record)
        info = TopicInfo(name, type_name, tuple(qos),
                         type_description_hash(type_name) if type_hash is None else type_hash)
        channel_id = self._channel_ids[name] = len(self._channel_ids) + 1
        record = _record(OP_CHANNEL, _U16.pack(channel_id) + _U16.pack(schema_id) + _string(name)
                         + _string(MESSAGE_ENCODING)
                         + _string_map({"offered_qos_profiles": qos_yaml(info.qos),
                                        "topic_type_hash": info.type_hash}))
        self._channel_records.append(record)
        self._append(record)
        self._topics[name] = info
        if name in self._sync_topics:
            self._sync_channels.add(channel_id)
        self._write_metadata()

    def write(self, topic: str, data, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        """Append one message: CDR bytes, or an rclpy message object (serialised here)."""
        try:
            channel_id = self._channel_ids[topic]
        except KeyError:
            raise ValueError(f"topic {topic} was not added") from None
        if not isinstance(data, (bytes, bytearray, memoryview)):
            from rclpy.serialization import serialize_message
            data = serialize_message(data)
        chunk = self._chunk
        self._chunk_index[channel_id] += (log_time_ns, len(chunk))
        chunk += _MESSAGE_HEAD.pack(OP_MESSAGE, 22 + len(data), channel_id, sequence & 0xFFFFFFFF,
                                    log_time_ns, log_time_ns if publish_time_ns is None else publish_time_ns)
        chunk += data
        if log_time_ns < self._chunk_start_ns:
            self._chunk_start_ns = log_time_ns
        if log_time_ns > self._chunk_end_ns:
            self._chunk_end_ns = log_time_ns
        if channel_id in self._sync_channels:
            self.flush(sync=True)
        elif len(chunk) >= self._chunk_size:
            self.flush(sync=False)

    def flush(self, sync: bool = True) -> None:
        """Write the open chunk to the file; with `sync`, fsync it too (durable against power loss).

        Without sync the data is in the kernel's page cache: it survives a killed process.
        The first chunk also rewrites metadata.yaml: `ros2 bag play` seeks to its starting_time,
        which says the end of time until a message is counted, so a bag cut short before its
        close would play nothing. (Not at every chunk: the YAML takes tens of milliseconds.)
        """
        first = not self._counts
        self._write_chunk()
        if sync:
            os.fsync(self._fd)
        if first and self._counts:
            self._write_metadata()

    def close(self) -> None:
        """Write the last chunk, the rosbag2 metadata record, the summary and metadata.yaml."""
        if self._closed:
            return
        self._write_chunk()
        info = self._metadata()
        metadata_start = self._end
        metadata = _record(OP_METADATA, _string("rosbag2")
                           + _string_map({"serialized_metadata": _dump_yaml(info)}))
        data_end = _record(OP_DATA_END, _U32.pack(0))
        summary_start = metadata_start + len(metadata) + len(data_end)
        statistics = _record(OP_STATISTICS, struct.pack(
            "<QHIIIIQQ", sum(self._counts.values()), len(self._schema_records),
            len(self._channel_records), 0, 1, len(self._chunk_indexes),
            self._start_ns if self._counts else 0, self._end_ns)
            + _U32.pack(10 * len(self._counts))
            + b"".join(struct.pack("<HQ", cid, n) for cid, n in sorted(self._counts.items())))
        metadata_index = _record(OP_METADATA_INDEX, _U64.pack(metadata_start) + _U64.pack(len(metadata))
                                 + _string("rosbag2"))
        summary, offsets = b"", b""
        for opcode, group in ((OP_SCHEMA, b"".join(self._schema_records)),
                              (OP_CHANNEL, b"".join(self._channel_records)),
                              (OP_STATISTICS, statistics),
                              (OP_CHUNK_INDEX, b"".join(self._chunk_indexes)),
                              (OP_METADATA_INDEX, metadata_index)):
            if group:
                offsets += _record(OP_SUMMARY_OFFSET, struct.pack(
                    "<BQQ", opcode, summary_start + len(summary), len(group)))
                summary += group
        summary += offsets
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_start + len(summary) - len(offsets))
        footer = footer_head + _U32.pack(zlib.crc32(footer_head, zlib.crc32(summary)))
        final = metadata + data_end + summary + footer + MAGIC
        self._pwrite(final, self._end)
        os.ftruncate(self._fd, self._end + len(final))
        os.fsync(self._fd)
        os.close(self._fd)
        self._closed = True
        _write_metadata_file(self.path, info)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def topics(self) -> dict[str, TopicInfo]:
        return dict(self._topics)

    # -- internals ---------------------------------------------------------------------------

    def _new_chunk(self) -> None:
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[int]] = defaultdict(list)  # channel -> [t, offset, ...]
        self._chunk_start_ns = INT64_MAX
        self._chunk_end_ns = 0

    def _write_chunk(self) -> None:
        if not self._chunk:
            return
        raw = bytes(self._chunk)
        compressed = self._compress(raw)
        chunk = _record(OP_CHUNK, _CHUNK_FIELDS.pack(self._chunk_start_ns, self._chunk_end_ns, len(raw),
                                                     zlib.crc32(raw))
                        + _string(self._compression) + _U64.pack(len(compressed)) + compressed)
        chunk_start = self._end
        indexes, index_offsets = [], {}
        position = chunk_start + len(chunk)
        for channel_id, entries in self._chunk_index.items():
            index = _record(OP_MESSAGE_INDEX, _U16.pack(channel_id) + _U32.pack(8 * len(entries))
                            + struct.pack(f"<{len(entries)}Q", *entries))
            index_offsets[channel_id] = position
            position += len(index)
            indexes.append(index)
            self._counts[channel_id] += len(entries) // 2
        index_bytes = b"".join(indexes)
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, struct.pack(
            "<QQQQ", self._chunk_start_ns, self._chunk_end_ns, chunk_start, len(chunk))
            + _U32.pack(10 * len(index_offsets))
            + b"".join(struct.pack("<HQ", cid, off) for cid, off in index_offsets.items())
            + _U64.pack(len(index_bytes)) + _string(self._compression)
            + _U64.pack(len(compressed)) + _U64.pack(len(raw))))
        self._start_ns = min(self._start_ns, self._chunk_start_ns)
        self._end_ns = max(self._end_ns, self._chunk_end_ns)
        self._new_chunk()
        self._append(chunk + index_bytes)

    def _append(self, data: bytes) -> None:
        # One write puts the records and a fresh open tail over the old tail.
        self._pwrite(data + _OPEN_TAIL, self._end)
        self._end += len(data)

    def _pwrite(self, data: bytes, offset: int) -> None:
        view = memoryview(data)
        while view:
            written = os.pwrite(self._fd, view, offset)
            view, offset = view[written:], offset + written

    def _metadata(self) -> dict:
        counts = {name: self._counts.get(cid, 0) for name, cid in self._channel_ids.items()}
        return _bag_metadata(self.file_name, self._topics.values(), counts, self._start_ns, self._end_ns)

    def _write_metadata(self) -> None:
        _write_metadata_file(self.path, self._metadata())


# ---------------------------------------------------------------------------------------------
# Reader

def readable_bag(path) -> BagReader:
    """A reader of the bag at `path`, its index read; ValueError naming what is wrong otherwise."""
    if not Path(path).exists():
        raise ValueError(f"{path}: no such bag")
    try:
        reader = BagReader(path)
        reader.topics
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{path}: not a readable bag ({exc})") from None
    if not reader.files:
        raise ValueError(f"{path}: not a bag (no metadata.yaml and no .mcap file)")
    return reader


class BagReader:
    """Reads a bag directory (or one .mcap file): ours, stock rosbag2's, or one cut short by a crash.

    Records are read in file order; reading stops cleanly at the Data End record, or at the first
    record that is cut short or whose chunk does not decompress or check out (a crash mid-write).
    `recovered` tells, after a read, that a file was cut short or never finalised (no summary).
    """

    def __init__(self, path):
        path = Path(path)
        self.metadata: dict | None = None
        if path.is_dir():
            meta = path / "metadata.yaml"
            if meta.exists():
                try:
                    self.metadata = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
                    names = [str(name) for name in self.metadata["relative_file_paths"]]
                except (yaml.YAMLError, TypeError, KeyError) as exc:  # damaged, empty, or not a bag's
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else "no content"
                    raise ValueError(f"metadata.yaml is not a bag's metadata ({type(exc).__name__}: {first})") from None
            else:
                names = sorted(p.name for p in path.glob("*.mcap"))
            self.files = [path / Path(name).name for name in names]
        else:
            self.files = [path]
        self.recovered = False
        self._topics: dict[str, TopicInfo] = {}
        self._index: tuple[dict[str, int], int, int] | None = None

    @property
    def topics(self) -> dict[str, TopicInfo]:
        self._build_index()
        return dict(self._topics)

    @property
    def message_counts(self) -> dict[str, int]:
        return dict(self._build_index()[0])

    @property
    def time_range_ns(self) -> tuple[int, int]:
        """(first, last) log time; (0, 0) for a bag without messages."""
        _, first, last = self._build_index()
        return (first, last) if first <= last else (0, 0)

    def messages(self, topics: Iterable[str] | None = None, *, deserialize: bool = False) -> Iterator[BagMessage]:
        """Yield the messages in file order; with `deserialize`, also decode each one: with
        rclpy when the installed type is the one recorded, else (a bag recorded before a message
        changed) by the `rosbags` library from the schema text stored in the bag, into objects
        with the recorded fields. `message` stays None for a type that can be decoded neither way."""
        wanted = None if topics is None else set(topics)
        decoders: dict[str, Callable | None] = {}
        for info, body in self._scan():
            if wanted is not None and info.name not in wanted:
                continue
            _, sequence, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(body)
            message = BagMessage(info.name, info.type, log_time, bytes(body[22:]), publish_time, sequence)
            if deserialize:
                if info.name not in decoders:
                    decoders[info.name] = _decoder(info)
                if decoders[info.name] is not None:
                    message.message = decoders[info.name](message.data)
            yield message

    def _build_index(self) -> tuple[dict[str, int], int, int]:
        if self._index is None:
            counts: dict[str, int] = {}
            first, last = INT64_MAX, 0
            for info, body in self._scan():
                counts[info.name] = counts.get(info.name, 0) + 1
                log_time = _U64.unpack_from(body, 6)[0]
                first, last = min(first, log_time), max(last, log_time)
            self._index = ({name: counts.get(name, 0) for name in self._topics}, first, last)
        return self._index

    def _scan(self) -> Iterator[tuple[TopicInfo, memoryview]]:
        for file in self.files:
            schemas: dict[int, tuple[str, str, str]] = {}
            channels: dict[int, TopicInfo] = {}
            for opcode, body in self._records(file):
                if opcode == OP_MESSAGE:
                    yield channels[_U16.unpack_from(body)[0]], body
                elif opcode == OP_SCHEMA:
                    schema_id = _U16.unpack_from(body)[0]
                    name, pos = _read_string(body, 2)
                    encoding, pos = _read_string(body, pos)
                    text, _ = _read_string(body, pos)
                    schemas[schema_id] = (name, encoding, text)
                elif opcode == OP_CHANNEL:
                    channel_id, schema_id = struct.unpack_from("<HH", body)
                    topic, pos = _read_string(body, 4)
                    encoding, pos = _read_string(body, pos)
                    meta = _read_string_map(body, pos)
                    type_name, _, definition = schemas.get(schema_id, ("", "", ""))
                    info = TopicInfo(topic, type_name, parse_qos_yaml(meta.get("offered_qos_profiles", "")),
                                     meta.get("topic_type_hash", ""), definition, encoding)
                    channels[channel_id] = info
                    self._topics.setdefault(topic, info)

    def _records(self, file: Path) -> Iterator[tuple[int, memoryview]]:
        """Top-level records with chunks opened up, until Data End or a damaged tail."""
        with open(file, "rb") as f:
            if f.read(8) != MAGIC:
                raise ValueError(f"{file}: not an MCAP file")
            size = os.fstat(f.fileno()).st_size
            while True:
                head = f.read(9)
                if len(head) < 9:
                    self.recovered = True
                    return
                opcode, length = _RECORD_HEAD.unpack(head)
                if f.tell() + length > size:  # cut short (also guards against a garbage length)
                    self.recovered = True
                    return
                body = memoryview(f.read(length))
                if opcode == OP_DATA_END:
                    self.recovered |= not _has_summary(f, size)
                    return
                if opcode != OP_CHUNK:
                    yield opcode, body
                    continue
                records = _open_chunk(body)
                if records is None:
                    self.recovered = True
                    return
                pos = 0
                while pos + 9 <= len(records):
                    opcode, length = _RECORD_HEAD.unpack_from(records, pos)
                    yield opcode, records[pos + 9:pos + 9 + length]
                    pos += 9 + length


def _has_summary(f, size: int) -> bool:
    """Whether the file ends in a footer that points at a summary (the writer closed it)."""
    f.seek(size - 37)
    tail = f.read(37)
    return tail[-8:] == MAGIC and tail[0] == OP_FOOTER and _U64.unpack_from(tail, 9)[0] != 0


def _read_string(buf: memoryview, pos: int) -> tuple[str, int]:
    n = _U32.unpack_from(buf, pos)[0]
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _read_string_map(buf: memoryview, pos: int) -> dict[str, str]:
    end = pos + 4 + _U32.unpack_from(buf, pos)[0]
    pos += 4
    items = {}
    while pos < end:
        key, pos = _read_string(buf, pos)
        items[key], pos = _read_string(buf, pos)
    return items


def _open_chunk(body: memoryview) -> memoryview | None:
    """The records inside a chunk, or None if it is damaged."""
    try:
        _, _, size, crc = _CHUNK_FIELDS.unpack_from(body)
        compression, pos = _read_string(body, 28)
        n = _U64.unpack_from(body, pos)[0]
        raw = _decompress(compression, bytes(body[pos + 8:pos + 8 + n]), size)
    except (struct.error, UnicodeDecodeError, zstandard.ZstdError, RuntimeError):
        return None
    if len(raw) != size or (crc and zlib.crc32(raw) != crc):
        return None
    return memoryview(raw)


def reindex(path) -> None:
    """Rewrite a bag's metadata.yaml from what its MCAP file holds (after a crash, the provisional
    one lists the topics but not the counts), as `ros2 bag reindex` does."""
    path = Path(path)
    reader = BagReader(path)
    first, last = reader.time_range_ns
    info = _bag_metadata(reader.files[0].name, reader.topics.values(), reader.message_counts,
                         first, last)
    _write_metadata_file(path, info)
