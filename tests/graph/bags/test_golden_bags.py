"""CI replays the golden bags in bags/.

(a) Each bag's prescriptions go through a fresh simulated cell made as its scenario.yaml says
    (same cell file, seed and faults); the new dose records must match the recorded ones: the
    same doses with the same outcome and error code, and weights that agree within the dose's
    tolerance. They cannot agree to the last digit: the load cell's noise runs on the
    simulated clock between commands, and when commands arrive on that clock depends on the
    scheduling of separate processes; the grams fed are the same stream of gear teeth.
(b) Each bag is read by the independent `rosbags` library with a typestore built only from the
    schema text stored in the bag, and its values agree with our own reader's.
"""
import pathlib

import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from dispense_tools.bag import BagReader
from dispense_tools.golden import recorded_doses, replay
from tests.ros_graph import fresh_domain_id

BAGS = sorted(p.parent for p in (pathlib.Path(__file__).resolve().parents[3] / "bags").glob("*/scenario.yaml"))


def test_golden_bags_exist_and_are_small():
    assert {b.name for b in BAGS} >= {"granule_demo", "rejected", "fault_empty_gallipot"}
    for bag in BAGS:
        assert sum(p.stat().st_size for p in bag.iterdir()) < 5_000_000, bag


def _statuses(bag):
    final = {}
    for m in BagReader(bag).messages(["/prescription_status"], deserialize=True):
        final[m.message.prescription_id] = (m.message.state, m.message.code)
    return final


@pytest.mark.timeout(400)
@pytest.mark.parametrize("bag", BAGS, ids=lambda b: b.name)
def test_redispensing_a_golden_bag_gives_the_recorded_doses(bag, tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain_id()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    recorded = recorded_doses(bag)
    # A bag recorded again without its prescriptions would compare nothing with nothing.
    assert _statuses(bag), f"{bag.name} holds no prescription status"
    assert recorded or bag.name == "rejected", f"{bag.name} holds no dose record"
    client = replay(bag, tmp_path)
    assert set(client.records) == set(recorded)
    for dose_id, old in recorded.items():
        new = client.records[dose_id]
        assert (new.outcome, new.error_code) == (old.outcome, old.error_code), dose_id
        assert abs(new.measured_g - old.measured_g) <= old.tolerance_g, (dose_id, new.measured_g, old.measured_g)
    assert {pid: (st.state, st.code) for pid, st in client.status.items()} == _statuses(bag)


@pytest.mark.parametrize("bag", BAGS, ids=lambda b: b.name)
def test_rosbags_reads_every_golden_bag_from_its_own_schema_text(bag):
    ours = BagReader(bag)
    typestore = get_typestore(Stores.EMPTY)
    for topic in ours.topics.values():
        if topic.definition:
            typestore.register(get_types_from_msg(topic.definition, topic.type))
    counts, values = {}, []
    with AnyReader([bag], default_typestore=typestore) as reader:
        for connection, _, raw in reader.messages():
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            if connection.topic == "/dose_records":
                msg = reader.deserialize(raw, connection.msgtype)
                values.append((msg.dose_id, round(msg.measured_g, 9), msg.error_code))
    assert counts == {t: n for t, n in ours.message_counts.items() if n}
    mine = [(m.message.dose_id, round(m.message.measured_g, 9), m.message.error_code)
            for m in ours.messages(["/dose_records"], deserialize=True)]
    assert values == mine
    scenario = yaml.safe_load((bag / "scenario.yaml").read_text())
    assert scenario["seed"] and scenario["cell"]
