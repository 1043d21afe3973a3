"""Crash safety: a SIGKILLed writer leaves a bag that our reader and rosbags read to the last flush."""
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml
from mcap.reader import SeekingReader
from rosbags.highlevel import AnyReader
from std_msgs.msg import String

from dispense_tools.bag import BagReader, BagWriter, Qos, reindex

REPO = Path(__file__).resolve().parents[3]
T0 = 1_700_000_000_000_000_000

# Five dose records (sync topic) each after 60 weight samples, then 30 more samples still in
# the open chunk when the process kills itself. Chunks are far larger than all of it, so only the
# dose records' flushes put anything on disk. Prints how many messages preceded the kill.
WRITER = """
import os, signal, sys
from std_msgs.msg import String
from dispense_tools.bag import BagWriter, Qos
T0 = 1_700_000_000_000_000_000
writer = BagWriter(sys.argv[1], sync_topics=["/dose_records"])
writer.add_topic("/shelf_1/weight", "std_msgs/msg/String")
writer.add_topic("/dose_records", "std_msgs/msg/String", [Qos(durability="transient_local")])
t = 0
for dose in range(5):
    for _ in range(60):
        writer.write("/shelf_1/weight", String(data=f"w{t}"), T0 + t)
        t += 1
    writer.write("/dose_records", String(data=f"dose{dose}"), T0 + t)
    t += 1
for _ in range(30):
    writer.write("/shelf_1/weight", String(data=f"w{t}"), T0 + t)
    t += 1
print(t, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_sigkill_leaves_every_flushed_record_readable(tmp_path):
    bag = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", WRITER, str(bag)], env=env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == -signal.SIGKILL, done.stderr
    assert int(done.stdout) == 335

    reader = BagReader(bag)
    messages = [(m.topic, m.message.data) for m in reader.messages(deserialize=True)]
    assert reader.recovered  # never closed: no summary
    doses = [data for topic, data in messages if topic == "/dose_records"]
    weights = [data for topic, data in messages if topic == "/shelf_1/weight"]
    assert doses == [f"dose{i}" for i in range(5)]
    # Every sample before the last dose record is there, in order; the 30 after it were lost.
    assert weights == [f"w{t}" for t in range(305) if (t + 1) % 61]

    # The provisional metadata.yaml lists both topics, so rosbags opens the directory as it is,
    # and starts at the first message: `ros2 bag play` seeks to its starting_time, which said the
    # end of time, after every message, until the bag was closed. It counts the first chunk.
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert [t["topic_metadata"]["name"] for t in info["topics_with_message_count"]] == [
        "/shelf_1/weight", "/dose_records"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["message_count"] == 61
    with AnyReader([bag]) as other:
        seen = [(c.topic, other.deserialize(raw, c.msgtype).data) for c, _, raw in other.messages()]
        latched = next(c for c in other.connections if c.topic == "/dose_records")
    assert seen == messages
    assert latched.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"

    reindex(bag)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(messages)
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]} == {
        "/shelf_1/weight": len(weights), "/dose_records": 5}
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0


def test_a_tail_cut_anywhere_reads_back_every_whole_chunk_before_it(tmp_path):
    with BagWriter(tmp_path / "run", chunk_size=1024) as writer:
        writer.add_topic("/shelf_2/weight", "std_msgs/msg/String")
        for t in range(400):
            writer.write("/shelf_2/weight", String(data=f"w{t}"), T0 + t)
    mcap = tmp_path / "run" / "run_0.mcap"
    data = mcap.read_bytes()
    with open(mcap, "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes
    ends = [(c.chunk_start_offset + c.chunk_length, c.message_end_time - T0 + 1) for c in chunks]
    assert len(ends) > 10
    cut_dir = tmp_path / "cut"
    cut_dir.mkdir()
    rng = np.random.default_rng(11)
    for cut in rng.integers(chunks[0].chunk_start_offset, len(data) - 40, size=25):
        (cut_dir / "cut.mcap").write_bytes(data[:cut])
        reader = BagReader(cut_dir / "cut.mcap")
        got = [m.message.data for m in reader.messages(deserialize=True)]
        whole = max((n for end, n in ends if end <= cut), default=0)
        assert got == [f"w{t}" for t in range(whole)], cut
        assert reader.recovered
    shutil.rmtree(cut_dir)


def test_writing_to_a_topic_flagged_sync_reaches_the_file_at_once(tmp_path):
    writer = BagWriter(tmp_path / "run", sync_topics=["/prescription_status"])
    writer.add_topic("/prescription_status", "std_msgs/msg/String", [Qos(durability="transient_local")])
    writer.add_topic("/shelf_1/axis", "std_msgs/msg/String")
    writer.write("/shelf_1/axis", String(data="moving"), T0)
    assert [m.topic for m in BagReader(tmp_path / "run").messages()] == []
    writer.write("/prescription_status", String(data="DONE"), T0 + 1)
    assert [m.topic for m in BagReader(tmp_path / "run").messages()] == ["/shelf_1/axis", "/prescription_status"]
    writer.close()
