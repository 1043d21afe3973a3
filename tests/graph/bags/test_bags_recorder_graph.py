"""The recorder and player as separate processes on an isolated graph.

Each test runs in its own ROS_DOMAIN_ID with discovery kept on this host; every process is
started with a bounded lifetime in its own process group and stopped by its PID.
"""
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import SeekingReader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from dispense_tools.bag import BagReader
from tests import ros_graph
from tests.ros_graph import read_line, running, stop

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
TOPICS = ["/dose_records", "/shelf_1/weight", "/prescription_status"]


def graph_env() -> dict:
    env = ros_graph.graph_env()
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


@contextlib.contextmanager
def started(args: list, env: dict):
    """A child process whose stdout is piped; on the way out it is stopped by PID if still alive."""
    with running([sys.executable, *map(str, args)], env, stdout=subprocess.PIPE,
                 stderr=subprocess.DEVNULL, text=True) as proc:
        try:
            yield proc
        finally:
            stop(proc)  # before its pipe closes under it
            proc.stdout.close()


def wait_for(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if result := condition():
            return result
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def recorder_args(bag: Path) -> list:
    return ["-m", "dispense_tools.recorder", "-o", bag, "--topics", *TOPICS, "--flush-period", "0.2"]


def contents(bag: Path) -> list[tuple[str, object]]:
    """(topic, value) of every message our reader finds: dose key, telemetry index, status text."""
    values = {"/dose_records": lambda m: m.key, "/shelf_1/weight": lambda m: int(m.temperature),
              "/prescription_status": lambda m: m.data}
    return [(m.topic, values[m.topic](m.message)) for m in BagReader(bag).messages(deserialize=True)]


def on(topic: str, items) -> list:
    return [value for t, value in items if t == topic]


def test_sigkill_mid_run_keeps_every_record_flushed_before_it(tmp_path):
    env = graph_env()
    bag = tmp_path / "run"
    with started(recorder_args(bag), env) as recorder, \
         started([HERE / "bag_publisher.py", "--doses", "8", "--duration", "30"], env) as publisher:
        lines = [read_line(publisher.stdout, 30) for _ in range(8)]
        assert None not in lines, lines
        assert lines[-1].startswith("dose 7 ")
        # Dose records are fsynced as they arrive: all eight are in the file while it is written.
        on_disk = wait_for(lambda: (items := contents(bag)) and len(on("/dose_records", items)) == 8 and items,
                           10, "the eighth dose record on disk")
        time.sleep(0.5)  # telemetry keeps arriving and being written while the kill lands
        os.killpg(recorder.pid, signal.SIGKILL)  # `timeout` and the recorder under it
        assert recorder.wait(timeout=10) == -signal.SIGKILL

    after = contents(bag)
    assert on("/dose_records", after) == [str(i) for i in range(8)]
    assert on("/prescription_status", after) == ["rx-1 DONE"]  # latched before the recorder came
    weights = on("/shelf_1/weight", after)
    assert weights == list(range(weights[0], weights[0] + len(weights)))  # no gap, no damage
    before = on("/shelf_1/weight", on_disk)
    assert weights[:len(before)] == before
    # Every sample published before the last dose record reached the bag.
    last_before_dose = int(lines[-1].split()[-1])
    assert weights[-1] >= last_before_dose

    reader = BagReader(bag)
    assert reader.topics["/prescription_status"].qos[0].durability == "transient_local"
    typestore = get_typestore(Stores.EMPTY)
    with AnyReader([bag], default_typestore=typestore) as other:
        for connection in other.connections:
            typestore.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
        seen = [(c.topic, typestore.deserialize_cdr(raw, c.msgtype)) for c, _, raw in other.messages()]
    assert [m.key for t, m in seen if t == "/dose_records"] == [str(i) for i in range(8)]
    assert len(seen) == len(after)


def test_sigint_closes_the_bag_and_the_player_replays_it_latched_and_with_clock(tmp_path):
    env = graph_env()
    bag = tmp_path / "run"
    with started(recorder_args(bag), env) as recorder:
        with started([HERE / "bag_publisher.py", "--doses", "3", "--duration", "3"], env) as publisher:
            assert publisher.wait(timeout=40) == 0
        time.sleep(0.5)
        os.kill(recorder.pid, signal.SIGINT)  # `timeout` passes it on to the recorder
        assert recorder.wait(timeout=10) == 0

    reader = BagReader(bag)
    recorded = contents(bag)
    assert not reader.recovered
    assert on("/dose_records", recorded) == ["0", "1", "2"]
    assert reader.metadata["message_count"] == len(recorded)
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in reader.metadata["topics_with_message_count"]} \
        == reader.message_counts
    with open(bag / "run_0.mcap", "rb") as f:
        assert SeekingReader(f, validate_crcs=True).get_summary().statistics.message_count == len(recorded)

    with started([HERE / "bag_listener.py"], env) as listener:
        assert read_line(listener.stdout, 30) == "listening"
        # --delay: the doses go out in the playback's first tenth of a second, so the player's
        # volatile writers must have matched the listener by then, on a machine however busy.
        with started(["-m", "dispense_tools.player", bag, "--clock", "50", "--rate", "2", "--delay", "3"],
                     env) as player:
            assert player.wait(timeout=40) == 0
        heard = json.loads(read_line(listener.stdout, 40))
    assert heard["status"] == ["rx-1 DONE"]  # only a transient-local publisher matches that subscription
    assert heard["doses"] == ["0", "1", "2"]
    assert [int(w) for w in heard["weights"]] == on("/shelf_1/weight", recorded)
    # Played at rate 2: the telemetry arrives over half the time it was recorded over (1.5 s of 3 s;
    # the margin is for a busy machine's late first or last arrival).
    recorded_span = [m.log_time_ns for m in reader.messages(["/shelf_1/weight"])]
    played_span = heard["weight_wall_s"][-1] - heard["weight_wall_s"][0]
    assert abs(played_span - (recorded_span[-1] - recorded_span[0]) / 2e9) < 0.5
    first, last = reader.time_range_ns
    assert heard["clock_ns"] == sorted(heard["clock_ns"])
    assert first <= heard["clock_ns"][0] and heard["clock_ns"][-1] <= last + 10**9
