"""Which topics the recorder takes, and the QoS conversions it applies (no graph needed)."""
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from dispense_tools.bag import Qos
from dispense_tools.recorder import DEFAULT_TOPICS, TopicSelector, glob_to_regex, qos_from_rclpy, qos_to_rclpy


def test_default_topic_set_covers_the_cell_and_leaves_out_clock():
    select = TopicSelector(DEFAULT_TOPICS)
    for topic in ["/prescriptions", "/prescription_status", "/dose_records", "/diagnostics",
                  "/sim/ground_truth", "/shelf_1/weight", "/shelf_10/spoon/weight", "/weight",
                  "/lift/axis", "/shelf_3/dispense_from_gallipot/_action/feedback",
                  "/claw/fill_packet_with_herb/_action/status", "/bowl_exchanges", "/lift/bowl",
                  "/powder_2/lift/bowl", "/claw_cell/packets", "/herb_2/claw_cell/packets"]:
        assert select(topic), topic
    for topic in ["/clock", "/rosout", "/parameter_events", "/shelf_1/weight_raw",
                  "/shelf_3/dispense_from_gallipot/_action/feedback/extra", "/camera/image_raw"]:
        assert not select(topic), topic


def test_glob_star_stays_within_one_name_token():
    assert glob_to_regex("/shelf_*/weight").fullmatch("/shelf_12/weight")
    assert not glob_to_regex("/shelf_*/weight").fullmatch("/shelf_1/spoon/weight")
    assert glob_to_regex("/**").fullmatch("/a/b/c")


def test_all_regex_exclude_and_literal_names():
    everything = TopicSelector(all_topics=True)
    assert everything("/camera/image_raw") and not everything("/clock")
    assert TopicSelector(["/clock"])("/clock")  # named literally: recorded despite the exclude
    assert not TopicSelector(["/**"])("/clock")
    by_regex = TopicSelector(regex=r"image", exclude=r"compressed")
    assert by_regex("/camera/image_raw")
    assert not by_regex("/camera/image_raw/compressed")
    assert not by_regex("/dose_records")
    assert TopicSelector(all_topics=True, exclude="")("/clock")


def test_qos_converts_both_ways_with_the_rmw_policy_names():
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=3, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL, deadline=Duration(seconds=2, nanoseconds=5))
    qos = qos_from_rclpy(profile)
    assert (qos.history, qos.depth, qos.reliability, qos.durability, qos.deadline_ns) == (
        "keep_last", 3, "best_effort", "transient_local", 2_000_000_005)
    assert qos_from_rclpy(qos_to_rclpy(qos)) == qos
    latched = qos_to_rclpy(Qos(durability="transient_local"))
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert latched.reliability == ReliabilityPolicy.RELIABLE


def test_a_bag_of_an_older_message_definition_is_decoded_from_its_own_schema(tmp_path, monkeypatch):
    """A pharmacy's archive outlives message changes: a record made before a field was added
    still reads, with the fields it was recorded with."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from dispense_tools import bag as bag_module
    from dispense_tools.bag import BagReader, BagWriter

    kind, older = "dispense_msgs/msg/DoseRecord", "string dose_id\nfloat64 measured_g\n"
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(older, kind))
    data = store.serialize_cdr(store.types[kind](dose_id="RX-1/0/0/0", measured_g=1.25), kind)
    with monkeypatch.context() as m:
        m.setattr(bag_module, "message_definition", lambda _: older)
        with BagWriter(tmp_path / "old") as writer:
            writer.add_topic("/dose_records", kind)
            writer.write("/dose_records", data, 1_000)
    (message,) = BagReader(tmp_path / "old").messages(deserialize=True)
    assert (message.message.dose_id, message.message.measured_g) == ("RX-1/0/0/0", 1.25)
    assert not hasattr(message.message, "fine_from_s")
