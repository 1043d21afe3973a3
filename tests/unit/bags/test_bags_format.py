"""The bag format: what we write reads back, matches rosbag2 Jazzy's layout, and opens in other readers."""
import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import NonSeekingReader, SeekingReader
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import Image
from std_msgs.msg import String

from dispense_tools.bag import (
    DEFINITION_SEPARATOR, BagReader, BagWriter, Qos, message_definition, qos_yaml, replay_qos,
    subscription_qos, type_description_hash)

SHARE = Path(sys.prefix) / "share"
REPO = Path(__file__).resolve().parents[3]
T0 = 1_700_000_000_000_000_000


def diagnostics(rng: np.random.Generator, i: int) -> DiagnosticArray:
    array = DiagnosticArray()
    array.header.frame_id = f"shelf_{i % 10}"
    array.header.stamp.sec = i
    array.status = [
        DiagnosticStatus(level=bytes([int(rng.integers(0, 3))]), name=f"axis_{k}", message="ok",
                         values=[KeyValue(key=f"k{j}", value=str(rng.integers(0, 1000))) for j in range(3)])
        for k in range(int(rng.integers(1, 4)))
    ]
    return array


def image(rng: np.random.Generator, i: int) -> Image:
    height, width = 12, 16
    return Image(height=height, width=width, encoding="rgb8", step=3 * width,
                 data=rng.integers(0, 256, size=height * width * 3, dtype=np.uint8).tobytes())


def write_sample_bag(path: Path, compression: str = "zstd", n: int = 40) -> tuple[dict[str, list], list[bytes]]:
    """A bag with nested and large messages; returns the messages per topic and the diagnostics' CDR.

    Diagnostics go in as CDR bytes, images as message objects (the writer serialises them).
    """
    rng = np.random.default_rng(7)
    written = {"/diagnostics": [], "/camera/image": []}
    cdr = []
    with BagWriter(path, compression=compression, chunk_size=4096) as writer:
        writer.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray",
                         [Qos(durability="transient_local")])
        writer.add_topic("/camera/image", "sensor_msgs/msg/Image", [Qos(reliability="best_effort")])
        for i in range(n):
            d, im = diagnostics(rng, i), image(rng, i)
            cdr.append(serialize_message(d))
            writer.write("/diagnostics", cdr[-1], T0 + i * 10_000_000)
            writer.write("/camera/image", im, T0 + i * 10_000_000 + 5)
            written["/diagnostics"].append(d)
            written["/camera/image"].append(im)
    return written, cdr


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_round_trip_of_nested_and_large_messages(tmp_path, compression):
    written, cdr = write_sample_bag(tmp_path / "run", compression)
    reader = BagReader(tmp_path / "run")
    read = list(reader.messages(deserialize=True))
    assert not reader.recovered
    for topic, originals in written.items():
        assert [m.message for m in read if m.topic == topic] == originals
    assert [m.data for m in read if m.topic == "/diagnostics"] == cdr
    assert [m.log_time_ns for m in read] == sorted(m.log_time_ns for m in read)
    assert reader.message_counts == {"/diagnostics": 40, "/camera/image": 40}


def test_schema_text_carries_every_dependency_once_in_rosbag2_layout():
    def own(pkg, name):
        return (SHARE / pkg / "msg" / f"{name}.msg").read_text()

    deps = [("diagnostic_msgs", "DiagnosticStatus"), ("diagnostic_msgs", "KeyValue"),
            ("std_msgs", "Header"), ("builtin_interfaces", "Time")]
    expected = own("diagnostic_msgs", "DiagnosticArray") + "".join(
        f"\n{'=' * 80}\nMSG: {pkg}/{name}\n{own(pkg, name)}" for pkg, name in deps)
    assert message_definition("diagnostic_msgs/msg/DiagnosticArray") == expected

    text = message_definition("sensor_msgs/msg/Image")
    assert [line for line in text.splitlines() if line.startswith("MSG: ")] == [
        "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    assert text.count(DEFINITION_SEPARATOR) == 2


def test_rosbags_decodes_our_bag_with_a_typestore_built_from_the_bag_schemas_only(tmp_path):
    written, _ = write_sample_bag(tmp_path / "run")
    typestore = get_typestore(Stores.EMPTY)
    with AnyReader([tmp_path / "run"], default_typestore=typestore) as reader:
        for connection in reader.connections:
            typestore.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
        decoded = {"/diagnostics": [], "/camera/image": []}
        for connection, _, raw in reader.messages():
            decoded[connection.topic].append(typestore.deserialize_cdr(raw, connection.msgtype))

    def described(array):  # the same attributes on rosbags' and rclpy's message objects
        return array.header.frame_id, [(s.name, [(kv.key, kv.value) for kv in s.values]) for s in array.status]

    assert [described(d) for d in decoded["/diagnostics"]] == [described(d) for d in written["/diagnostics"]]
    assert [bytes(i.data) for i in decoded["/camera/image"]] == [bytes(i.data) for i in written["/camera/image"]]


def test_metadata_yaml_is_jazzy_version_9_and_matches_the_contents(tmp_path):
    write_sample_bag(tmp_path / "run", n=25)
    info = yaml.safe_load((tmp_path / "run" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["run_0.mcap"]
    assert (tmp_path / "run" / "run_0.mcap").is_file()
    assert info["message_count"] == 50
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == 24 * 10_000_000 + 5
    assert info["files"] == [{"path": "run_0.mcap", "starting_time": {"nanoseconds_since_epoch": T0},
                              "duration": {"nanoseconds": 24 * 10_000_000 + 5}, "message_count": 50}]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {name: t["message_count"] for name, t in topics.items()} == {"/diagnostics": 25, "/camera/image": 25}
    diag = topics["/diagnostics"]["topic_metadata"]
    assert diag["type"] == "diagnostic_msgs/msg/DiagnosticArray"
    assert diag["serialization_format"] == "cdr"
    assert diag["type_description_hash"] == type_description_hash("diagnostic_msgs/msg/DiagnosticArray")
    assert diag["type_description_hash"].startswith("RIHS01_")
    assert diag["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert diag["offered_qos_profiles"][0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}


def test_metadata_yaml_text_has_the_layout_rosbag2_writes(tmp_path):
    with BagWriter(tmp_path / "one") as writer:
        writer.add_topic("/prescriptions", "std_msgs/msg/String", [Qos(history="unknown", depth=0)])
        writer.write("/prescriptions", String(data="rx"), T0)
    assert (tmp_path / "one" / "metadata.yaml").read_text() == f"""\
rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 0
  starting_time:
    nanoseconds_since_epoch: {T0}
  message_count: 1
  topics_with_message_count:
    - topic_metadata:
        name: /prescriptions
        type: std_msgs/msg/String
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
      message_count: 1
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - one_0.mcap
  files:
    - path: one_0.mcap
      starting_time:
        nanoseconds_since_epoch: {T0}
      duration:
        nanoseconds: 0
      message_count: 1
  custom_data: ~
  ros_distro: jazzy
"""


def test_type_hash_is_the_installed_one():
    # The hash the ROS graph reports for std_msgs/msg/String publishers on Jazzy.
    assert type_description_hash("std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")


def test_qos_metadata_round_trips_with_transient_local(tmp_path):
    latched = Qos(history="keep_last", depth=1, reliability="best_effort", durability="transient_local",
                  deadline_ns=1_500_000_000)
    assert qos_yaml([latched]) == """\
- history: keep_last
  depth: 1
  reliability: best_effort
  durability: transient_local
  deadline:
    sec: 1
    nsec: 500000000
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: automatic
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false"""
    assert qos_yaml([]) == "[]"
    with BagWriter(tmp_path / "run") as writer:
        writer.add_topic("/prescription_status", "std_msgs/msg/String", [latched, latched])
        writer.write("/prescription_status", String(data="DONE"), T0)
    assert BagReader(tmp_path / "run").topics["/prescription_status"].qos == (latched, latched)
    with AnyReader([tmp_path / "run"]) as reader:
        (offer, _) = reader.connections[0].ext.offered_qos_profiles
    assert offer.durability == QosDurability.TRANSIENT_LOCAL
    assert offer.reliability == QosReliability.BEST_EFFORT
    assert (offer.depth, offer.deadline.sec, offer.deadline.nsec) == (1, 1, 500_000_000)


def test_mcap_library_validates_our_summary_and_crcs(tmp_path):
    write_sample_bag(tmp_path / "run", n=30)
    with open(tmp_path / "run" / "run_0.mcap", "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 60
        assert sorted(summary.statistics.channel_message_counts.values()) == [30, 30]
        assert len(summary.chunk_indexes) == summary.statistics.chunk_count > 1
        assert sum(1 for _ in reader.iter_messages(log_time_order=True)) == 60
        assert [m.name for m in reader.iter_metadata()] == ["rosbag2"]
        f.seek(0)
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) == 60
    # Footer CRC as the MCAP spec defines it: from the summary start through summary_offset_start.
    data = (tmp_path / "run" / "run_0.mcap").read_bytes()
    footer = len(data) - 8 - 29
    summary_start, summary_offset_start, crc = struct.unpack_from("<QQI", data, footer + 9)
    assert data[footer] == 0x02 and summary_start < summary_offset_start < footer
    assert zlib.crc32(data[summary_start:footer + 25]) == crc


def test_reads_a_rosbag2_bag_written_by_the_rosbags_library(tmp_path):
    from rosbags.interfaces import Qos as RosbagsQos, QosHistory, QosLiveliness, QosTime
    from rosbags.rosbag2 import StoragePlugin, Writer

    typestore = get_typestore(Stores.ROS2_JAZZY)
    forever = QosTime(9223372036, 854775807)
    offer = RosbagsQos(QosHistory.KEEP_LAST, 5, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                       forever, forever, QosLiveliness.AUTOMATIC, forever, False)
    text = typestore.types["std_msgs/msg/String"]
    with Writer(tmp_path / "other", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/prescriptions", "std_msgs/msg/String", typestore=typestore,
                                           offered_qos_profiles=[offer])
        for i in range(5):
            writer.write(connection, T0 + i, typestore.serialize_cdr(text(data=f"rx-{i}"), "std_msgs/msg/String"))
    reader = BagReader(tmp_path / "other")
    assert [m.message.data for m in reader.messages(deserialize=True)] == [f"rx-{i}" for i in range(5)]
    assert reader.topics["/prescriptions"].qos == (Qos(depth=5, durability="transient_local"),)
    assert not reader.recovered


def test_writer_refuses_an_existing_bag_and_unknown_topics(tmp_path):
    with BagWriter(tmp_path / "run") as writer:
        with pytest.raises(ValueError):
            writer.write("/nowhere", b"", T0)
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / "run")


def test_qos_adaptation_follows_rosbag2():
    reliable_latched = Qos(durability="transient_local")
    best_effort = Qos(reliability="best_effort")
    assert subscription_qos([reliable_latched, reliable_latched], 100) == Qos(depth=100, durability="transient_local")
    assert subscription_qos([reliable_latched, best_effort], 100) == Qos(depth=100, reliability="best_effort")
    assert subscription_qos([], 7) == Qos(depth=7)
    graph_offer = Qos(history="unknown", depth=0, durability="transient_local")
    assert replay_qos([graph_offer, graph_offer]) == Qos(durability="transient_local")
    assert replay_qos([reliable_latched, best_effort]) == Qos()


def test_action_types_take_their_definition_from_the_action_file(tmp_path, monkeypatch):
    package = tmp_path / "share" / "demo_msgs"
    (package / "msg").mkdir(parents=True)
    (package / "action").mkdir()
    (package / "msg" / "Angle.msg").write_text("float64 radians\n")
    (package / "action" / "Spin.action").write_text(
        "# Turn.\nAngle target\n---\nuint16 NONE=0\nuint16 error_code\n---\nAngle[] reached\nstd_msgs/Header header\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path}:{sys.prefix}")

    def own(pkg, name):
        return (SHARE / pkg / "msg" / f"{name}.msg").read_text()

    sep = "=" * 80
    assert message_definition("demo_msgs/action/Spin_Goal") == "# Turn.\ndemo_msgs/Angle target\n" + (
        f"\n{sep}\nMSG: demo_msgs/Angle\nfloat64 radians\n")
    assert message_definition("demo_msgs/action/Spin_Result") == "uint16 NONE=0\nuint16 error_code\n"
    feedback = message_definition("demo_msgs/action/Spin_FeedbackMessage")
    assert feedback == (
        "unique_identifier_msgs/UUID goal_id\ndemo_msgs/action/Spin_Feedback feedback\n"
        f"\n{sep}\nMSG: demo_msgs/action/Spin_Feedback\ndemo_msgs/Angle[] reached\nstd_msgs/Header header\n"
        f"\n{sep}\nMSG: demo_msgs/Angle\nfloat64 radians\n"
        f"\n{sep}\nMSG: std_msgs/Header\n{own('std_msgs', 'Header')}"
        f"\n{sep}\nMSG: builtin_interfaces/Time\n{own('builtin_interfaces', 'Time')}"
        f"\n{sep}\nMSG: unique_identifier_msgs/UUID\n{own('unique_identifier_msgs', 'UUID')}")

    # A reader that knows nothing but this text resolves every field and round-trips a message.
    typestore = get_typestore(Stores.EMPTY)
    typestore.register(get_types_from_msg(feedback, "demo_msgs/action/Spin_FeedbackMessage"))
    types = typestore.types
    angle, header = types["demo_msgs/msg/Angle"], types["std_msgs/msg/Header"]
    message = types["demo_msgs/action/Spin_FeedbackMessage"](
        goal_id=types["unique_identifier_msgs/msg/UUID"](uuid=np.arange(16, dtype=np.uint8)),
        feedback=types["demo_msgs/action/Spin_Feedback"](
            reached=[angle(radians=0.5)], header=header(stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=2),
                                                        frame_id="claw")))
    raw = typestore.serialize_cdr(message, "demo_msgs/action/Spin_FeedbackMessage")
    back = typestore.deserialize_cdr(raw, "demo_msgs/action/Spin_FeedbackMessage")
    assert back.feedback.reached[0].radians == 0.5
    assert back.feedback.header.frame_id == "claw"
    assert list(back.goal_id.uuid) == list(range(16))


def test_foxglove_ros2_decoder_reads_our_schemas(tmp_path):
    # mcap-ros2-support is Foxglove's own ros2msg parser and CDR decoder for Python.
    import mcap_ros2.decoder as decoder
    from mcap.reader import make_reader

    written, _ = write_sample_bag(tmp_path / "run", n=5)
    with open(tmp_path / "run" / "run_0.mcap", "rb") as f:
        decoded = [(channel.topic, message) for _, channel, _, message
                   in make_reader(f, decoder_factories=[decoder.DecoderFactory()]).iter_decoded_messages()]
    assert [m.status[0].values[0].value for t, m in decoded if t == "/diagnostics"] == [
        d.status[0].values[0].value for d in written["/diagnostics"]]
    assert [bytes(m.data) for t, m in decoded if t == "/camera/image"] == [
        bytes(i.data) for i in written["/camera/image"]]


def test_foxglove_ros2_decoder_reads_every_message_channel_of_a_recorded_run():
    # Every type the cell publishes, as recorded by `make demo`; the action feedback channels
    # (pkg/action/A_FeedbackMessage) are the ones its parser cannot name (see dispense_tools.bag).
    import mcap_ros2.decoder as decoder
    from mcap.reader import make_reader

    (mcap,) = (REPO / "bags" / "granule_demo").glob("*.mcap")
    with open(mcap, "rb") as f:
        reader = make_reader(f, decoder_factories=[decoder.DecoderFactory()])
        channels = reader.get_summary().channels.values()
        topics = [c.topic for c in channels if "/_action/" not in c.topic]
        decoded = {channel.topic for _, channel, _, _ in reader.iter_decoded_messages(topics=topics)}
    assert len(topics) >= 10 and decoded == set(topics)


def test_action_feedback_of_the_cell_reads_back_with_its_type_hash_checked(tmp_path):
    # The generated module, present once dispense_msgs is built and sourced (install/setup.bash).
    import dispense_msgs.action._dispense_from_gallipot as generated
    feedback_type = "dispense_msgs/action/DispenseFromGallipot_FeedbackMessage"
    feedback = generated.DispenseFromGallipot.Impl.FeedbackMessage()
    feedback.goal_id.uuid = np.arange(16, dtype=np.uint8)
    feedback.feedback.phase_name, feedback.feedback.grams = "discharging", 2.5
    with BagWriter(tmp_path / "run") as writer:
        writer.add_topic("/shelf_1/dispense_from_gallipot/_action/feedback", feedback_type)
        writer.write("/shelf_1/dispense_from_gallipot/_action/feedback", feedback, T0)
    assert type_description_hash(feedback_type).startswith("RIHS01_")
    with AnyReader([tmp_path / "run"]) as reader:  # checks the schema text against the hash
        (decoded,) = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert (decoded.feedback.phase_name, decoded.feedback.grams) == ("discharging", 2.5)
    assert list(decoded.goal_id.uuid) == list(range(16))
    (again,) = BagReader(tmp_path / "run").messages(deserialize=True)
    assert again.message == feedback
