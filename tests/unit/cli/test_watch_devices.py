"""`dispense watch` names each device by its whole namespace: in a pharmacy of several cells the
second powder cell's shelves and lift are rows of their own, and its dose records say which
shelf weighed them. On a stand-in session (no ROS graph)."""
from types import SimpleNamespace

from dispense_msgs.action import BringBowlToShelf, DispenseFromGallipot
from dispense_msgs.msg import DoseRecord
from dispense_tools.cli import Watcher
from dispense_tools.progress import Board

FEEDBACK = {
    "/shelf_1/dispense_from_gallipot/_action/feedback": "DispenseFromGallipot",
    "/powder_2/shelf_1/dispense_from_gallipot/_action/feedback": "DispenseFromGallipot",
    "/powder_2/shelf_2/dispense_from_gallipot/_action/feedback": "DispenseFromGallipot",
    "/powder_2/lift/bring_bowl_to_shelf/_action/feedback": "BringBowlToShelf",
}


class StandInNode:
    def __init__(self):
        self.callbacks = {}

    def create_subscription(self, msg_type, topic, callback, qos):
        self.callbacks[topic] = callback
        return SimpleNamespace(get_publisher_count=lambda: 1)

    def get_topic_names_and_types(self):
        return [(topic, [f"dispense_msgs/action/{action}_FeedbackMessage"]) for topic, action in FEEDBACK.items()]


def test_devices_and_records_of_a_further_cell_are_named_by_their_whole_namespace():
    node = StandInNode()
    board = Board()
    watcher = Watcher(SimpleNamespace(node=node, timeout_s=1.0), board)
    watcher.discover(now=True)
    for topic, action in FEEDBACK.items():
        if action == "DispenseFromGallipot":
            feedback = DispenseFromGallipot.Feedback(phase_name="discharging", grams=1.0, target_g=2.0)
            node.callbacks[topic](DispenseFromGallipot.Impl.FeedbackMessage(feedback=feedback))
        else:
            feedback = BringBowlToShelf.Feedback(position_mm=100.0, target_mm=300.0)
            node.callbacks[topic](BringBowlToShelf.Impl.FeedbackMessage(feedback=feedback))
    watcher._on_record(DoseRecord(dose_id="RX-1/0/0/0", prescription_id="RX-1", medicine="Licorice",
                                  device="/powder_2/shelf_2", target_g=2.0, measured_g=2.01, tolerance_g=0.1))
    rows = {row.key: row.text for row in board.rows()}
    assert {key for key in rows if key.startswith("device ")} == {
        "device shelf_1", "device powder_2/shelf_1", "device powder_2/shelf_2", "device powder_2/lift"}
    assert rows["dose RX-1/0/0/0"].endswith("powder_2/shelf_2")
