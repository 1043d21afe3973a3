"""The recorder takes what is still on its way when it is told to stop: a stopping cell publishes
its last dose records just before the launcher stops the recorder. A recorder node and a
publisher node in this process, on a domain of their own."""
import threading
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from dispense_msgs.msg import DoseRecord
from dispense_tools.bag import BagReader, BagWriter
from dispense_tools.recorder import DEFAULT_SYNC_TOPICS, DEFAULT_TOPICS, Recorder, TopicSelector, spin_until_stopped
from master_node.node import RECORDS
from tests.ros_graph import fresh_domain_id

pytestmark = pytest.mark.timeout(60)
BURST = 150


def test_records_published_just_before_the_stop_reach_the_bag(tmp_path):
    rclpy.init(domain_id=fresh_domain_id())  # the recorder's node is on the default context
    writer = BagWriter(tmp_path / "bag", sync_topics=DEFAULT_SYNC_TOPICS)
    publisher_node = Node("burst")
    records = publisher_node.create_publisher(DoseRecord, "/dose_records", RECORDS)
    recorder = Recorder(writer, TopicSelector(DEFAULT_TOPICS))
    executor = SingleThreadedExecutor()
    try:
        executor.add_node(recorder)
        deadline = time.monotonic() + 20.0
        while "/dose_records" not in recorder._recorded or records.get_subscription_count() == 0:
            assert time.monotonic() < deadline, "the recorder did not subscribe"
            executor.spin_once(timeout_sec=0.1)
        stop: list = []

        def burst():
            for i in range(BURST):
                records.publish(DoseRecord(dose_id=f"RX-1/{i}/0/0"))
            stop.append(True)  # told to stop the moment the last record is out
        threading.Thread(target=burst).start()
        spin_until_stopped(executor, stop)
    finally:
        executor.shutdown()
        recorder.destroy_node()
        publisher_node.destroy_node()
        writer.close()
        rclpy.shutdown()
    assert BagReader(tmp_path / "bag").message_counts.get("/dose_records") == BURST
