"""A tiny stand-in for the master, for the `dispense` graph tests.

Serves /master/get_inventory, /master/refill and /master/count_stock from a fixed stock, and /master/cancel_prescription
by repeating what it was asked (refusing an id it never saw); answers each prescription on
/prescriptions: REJECTED when its id starts with "BAD", REJECTED as DUPLICATE_PRESCRIPTION when it
has the id of one answered before, else ACCEPTED, then one dose per item (and dose), each with
shelf_1 action feedback, a dose record and an IN_PROGRESS status, then DONE.
Prints "ready" once it is up.

    python tests/graph/cli/fake_master.py
"""
import sys

import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from unique_identifier_msgs.msg import UUID

from dispense_msgs.action import DispenseFromGallipot
from dispense_msgs.msg import DoseRecord, InventoryItem, Prescription, PrescriptionStatus
from dispense_msgs.srv import CancelPrescription, CheckScale, CountStock, GetInventory, Refill, TraceLot

# The master's QoS (master_node/node.py).
LATCHED = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RECORDS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
STEP_S = 0.05
PHASES = ("moving", "checking tag", "extending", "discharging", "pouring")
STOCK = [
    InventoryItem(container="shelf_1/slot_1", kind="gallipot", medicine_code="HQ", medicine="Astragalus",
                  tag="TAG-1", lot="L-100", expires="2027-06-30", grams=412.5, low_threshold_g=50.0, low=False),
    InventoryItem(container="shelf_1/slot_2", kind="gallipot", medicine_code="GC", medicine="Licorice",
                  tag="TAG-2", lot="L-101", expires="2026-11-30", expired=True, grams=31.0, low_threshold_g=50.0,
                  low=True),
    InventoryItem(container="drawer_1", kind="drawer", medicine_code="SS", medicine="Radix Glehniae",
                  tag="TAG-3", lot="L-102", grams=800.0, low_threshold_g=100.0, low=False),
]


class FakeMaster(Node):
    def __init__(self):
        super().__init__("master")
        self.status = self.create_publisher(PrescriptionStatus, "/prescription_status", LATCHED)
        self.records = self.create_publisher(DoseRecord, "/dose_records", RECORDS)
        self.feedback = self.create_publisher(DispenseFromGallipot.Impl.FeedbackMessage,
                                              "/shelf_1/dispense_from_gallipot/_action/feedback", 10)
        self.create_subscription(Prescription, "/prescriptions", self.on_prescription,
                                 QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
        self.create_service(GetInventory, "~/get_inventory", self.get_inventory)
        self.create_service(Refill, "~/refill", self.refill)
        self.create_service(CountStock, "~/count_stock", self.count_stock)
        self.create_service(TraceLot, "~/trace_lot", self.trace_lot)
        self.create_service(CheckScale, "/shelf_1/check_scale", self.check_scale)  # a shelf's, stood in for
        self.create_service(CancelPrescription, "~/cancel_prescription", self.cancel)
        self.steps: list = []  # what to publish next, one per timer tick
        self.seen: set[str] = set()
        self.create_timer(STEP_S, self.step)

    def get_inventory(self, request, response):
        wanted = request.medicine.lower()
        response.items = [i for i in STOCK if not wanted or wanted in (i.medicine.lower(), i.medicine_code.lower())]
        return response

    def refill(self, request, response):
        item = next((i for i in STOCK if i.container == request.container), None)
        if item is None:
            response.success, response.message = False, f"refill refused: no container {request.container}"
            return response
        item.grams += request.grams
        response.success, response.message, response.item = True, f"{item.container}: +{request.grams:.1f} g", item
        return response

    def count_stock(self, request, response):
        item = next((i for i in STOCK if i.container == request.container), None)
        if item is None or not request.reason:
            response.success, response.message = False, f"stock count refused: {request.container}, {request.reason!r}"
            return response
        before, item.grams = item.grams, request.grams
        response.success, response.item = True, item
        response.message = f"{item.container}: counted {request.grams:.1f} g, the book said {before:.1f} g"
        return response

    def trace_lot(self, request, response):
        """Two doses of lot L-100, one of them from the container while it also held L-99."""
        if request.lot != "L-100":
            response.success, response.message = True, f"lot {request.lot}: no dose was weighed from it"
            return response
        response.records = [
            DoseRecord(dose_id="RX-7/0/0/0", prescription_id="RX-7", medicine="Astragalus", container="shelf_1/slot_1",
                       lot="L-100", measured_g=3.02, outcome=DoseRecord.OUTCOME_OK),
            DoseRecord(dose_id="RX-8/0/0/0", prescription_id="RX-8", medicine="Astragalus", container="shelf_1/slot_1",
                       lot="L-99, L-100", measured_g=2.5, outcome=DoseRecord.OUTCOME_FAILED)]
        response.patients = ["Patient/7", ""]
        response.recorded = [Time(sec=1798000000), Time(sec=1798000600)]
        response.success, response.message = True, "lot L-100: 2 dose(s), 5.5 g, in 2 prescription(s) for 1 named patient(s)"
        return response

    def check_scale(self, request, response):
        assert request.device == "/shelf_1" and request.request_id.startswith("check_scale/")
        reading = request.reference_g if request.adjust else request.reference_g * 1.01
        response.success, response.reading_g, response.tolerance_g = request.adjust, reading, 0.1
        response.message = (f"shelf 1: test weight {request.reference_g:.2f} g read {reading:.2f} g (within 0.10 g): "
                            f"{'passed' if request.adjust else 'FAILED'} (by {request.operator_id})")
        return response

    def cancel(self, request, response):
        response.success = request.prescription_id in self.seen and request.request_id.startswith("cancel/")
        response.message = (f"{request.prescription_id} cancelled by {request.operator_id}: {request.reason}"
                            if response.success else f"cancellation refused: {request.prescription_id!r} is not being dispensed")
        return response

    def publish_status(self, pid, state, done=0, total=0, code="", reason=""):
        msg = PrescriptionStatus(prescription_id=pid, state=state, done=done, total=total, code=code,
                                 reason=reason, cell="fake")
        msg.stamp = self.get_clock().now().to_msg()
        self.status.publish(msg)

    def on_prescription(self, rx: Prescription):
        if rx.id in self.seen:
            self.publish_status(rx.id, PrescriptionStatus.REJECTED, code="DUPLICATE_PRESCRIPTION",
                                reason=f"prescription id {rx.id!r} was already received")
            return
        self.seen.add(rx.id)
        if rx.id.startswith("BAD"):
            self.publish_status(rx.id, PrescriptionStatus.REJECTED, code="UNKNOWN_MEDICINE",
                                reason=f"{rx.items[0].medicine if rx.items else 'nothing'} is not in the formulary")
            return
        doses = [(k, item) for k, item in enumerate(rx.items) for _ in range(max(rx.doses, 1))]
        self.publish_status(rx.id, PrescriptionStatus.ACCEPTED, total=len(doses))
        for n, (k, item) in enumerate(doses):
            goal = UUID(uuid=[n + 1] + [0] * 15)
            for phase in PHASES:
                grams = item.amount if phase == "pouring" else item.amount / 2 if phase == "discharging" else 0.0
                self.steps.append(lambda g=goal, p=phase, w=grams, t=item.amount: self.feedback.publish(
                    DispenseFromGallipot.Impl.FeedbackMessage(goal_id=g, feedback=DispenseFromGallipot.Feedback(
                        phase=PHASES.index(p), phase_name=p, grams=w, target_g=t))))
            record = DoseRecord(dose_id=f"{rx.id}/{k}/{n}/0", prescription_id=rx.id, medicine=item.medicine,
                                device="/shelf_1", target_g=item.amount, measured_g=item.amount + 0.01,
                                tolerance_g=0.1, within_tolerance=True)
            self.steps.append(lambda r=record: self.records.publish(r))
            self.steps.append(lambda d=n + 1: self.publish_status(rx.id, PrescriptionStatus.IN_PROGRESS, d, len(doses)))
        self.steps.append(lambda: self.publish_status(rx.id, PrescriptionStatus.DONE, len(doses), len(doses)))

    def step(self):
        # Like a real cell's devices, feedback flows while someone watches: wait for the
        # watcher's subscription so a loaded machine cannot make it miss every phase.
        if self.steps and self.feedback.get_subscription_count() > 0:
            self.steps.pop(0)()


def main():
    rclpy.init()
    node = FakeMaster()
    print("ready", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
