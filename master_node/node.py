"""Master node: prescriptions from /prescriptions become device goals; every dose is recorded.

Topics: /prescriptions (in), /prescription_status (latched), /dose_records, /inventory
(latched), /bowl_exchanges (latched), /diagnostics (status "master", WARN while authentication
is off); services ~/get_inventory, ~/refill, ~/count_stock, ~/exchange_bowl,
~/cancel_prescription, ~/trace_lot, ~/get_prescription, ~/get_stock_card,
~/get_claw_calibration, ~/set_claw_calibration; action clients /<shelf>/dispense_from_gallipot
and /claw_cell/fill_packet_with_herb.
The order book itself is master_node.dispatcher (ROS-free); this node only adapts messages.
"""
import json
import pathlib
import time
import uuid

import rclpy
from action_msgs.msg import GoalStatus
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from dispense_common import errors, signing, state_lock, units
from dispense_common.ledger import DatabaseFileError, Ledger
from dispense_common.signing import AuthError, Verifier
from dispense_msgs.action import DispenseFromGallipot, FillPacketWithHerb
from dispense_msgs.msg import (BowlExchange, ClawCalibration, DeviceStatus, DoseRecord, Inventory, InventoryItem,
                               Prescription, PrescriptionStatus, SimTruth, StockMove)
from dispense_msgs.srv import (CancelPrescription, CountStock, ExchangeBowl, GetClawCalibration, GetInventory,
                               GetPrescription, GetStockCard, Refill, SetClawCalibration, TraceLot)
from dispense_tools import diagnostics
from dispense_tools.action_client import ActionClient
from dispense_tools.spin import spin_until_signal
from master_node import sendings
from master_node.dispatcher import Backlog, DeviceResult, Dispatcher, StatusUpdate
from master_node.formulary import DATA_DIR, HERB_QUEUE, Formulary, FormularyError, claw_calibration_params
from master_node.planning import PlanConfig

LATCHED = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RECORDS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Every prescription must get an answer: a burst must not push orders out of the queue.
INTAKE = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
GOAL_RESPONSE_TIMEOUT_S = 5.0
OUTBOX_PERIOD_S = 0.1  # only goals whose server is not up yet, and lost answers, wait this long
# How long a stopping master still waits for the answer to a goal whose server has left the
# graph (sendings.StopWait): a device node that stops answers first, then ends, so its answer is
# already on its way; only a device that died (its process killed, which the graph notices after
# DDS's lease, measured 19.6 s) leaves a goal that no answer will come to.
SERVER_GONE_S = 1.0


def record_msg(rec) -> DoseRecord:
    """A ledger dose record as the message."""
    return DoseRecord(
        dose_id=rec.dose_id, prescription_id=rec.prescription_id, item_index=rec.item_index,
        packet_index=rec.packet_index, medicine=rec.medicine, container=rec.container,
        container_tag=rec.container_tag, lot=rec.lot, device=rec.device,
        target_g=float(rec.target_g), measured_g=float(rec.measured_g),
        tolerance_g=float(rec.tolerance_g), within_tolerance=bool(rec.within_tolerance),
        grasps=int(rec.grasps), discharge_time_s=float(rec.discharge_time_s),
        fine_from_s=float(rec.fine_from_s),
        device_time_s=float(rec.device_time_s), start=to_time_msg(rec.start),
        end=to_time_msg(rec.end), outcome=int(rec.outcome), error_code=int(rec.error_code),
        error_text=rec.error_text)


def lot_summary(lot: str, records, patients: list[str]) -> str:
    """'lot L-7: 12 doses, 38.4 g, in 5 prescriptions for 4 patients' (patients named in them)."""
    if not records:
        return f"lot {lot}: no dose was weighed from it"
    prescriptions = {r.prescription_id for r in records}
    named = {p for p in patients if p}
    return (f"lot {lot}: {len(records)} dose(s), {sum(r.measured_g for r in records):.1f} g, in "
            f"{len(prescriptions)} prescription(s) for {len(named)} named patient(s)")


def master_status(require_signatures: bool, trusted_keys: str, backlog: Backlog, queues,
                  accepted: int, rejected: int, absent: frozenset = frozenset(),
                  expired: tuple = ()) -> diagnostics.Status:
    """The master's diagnostic status: WARN while authentication is off, with its order book
    (backlog) per device queue and the prescriptions accepted and rejected since it started.
    `absent` are the queues whose device's action server is not on the graph: ERROR while one of
    them has a dose in flight (a device that died mid-dose; its prescription waits for it), WARN
    while doses for one of them wait. `expired`: the containers whose lot is past its expiry
    date, WARN while there is one (nothing is dispensed from it)."""
    in_progress = f"{backlog.in_progress} prescription(s) in progress"
    stuck = sorted(q for q in backlog.in_flight if q in absent)
    unserved = sorted(q for q in absent if backlog.waiting.get(q))
    if stuck:
        level, message = diagnostics.ERROR, (
            f"a dose in flight on {', '.join(stuck)}, whose device is not on the graph: its outcome is "
            "recorded once the device is back (restart it)")
    elif unserved:
        level, message = diagnostics.WARN, f"doses wait for {', '.join(unserved)}, whose device is not on the graph"
    elif expired:
        level, message = diagnostics.WARN, (f"lot past its expiry date in {', '.join(expired)}: nothing is "
                                            "dispensed from it until it is emptied and refilled")
    elif require_signatures:
        level, message = diagnostics.OK, f"authentication on; {in_progress}"
    else:
        level, message = diagnostics.WARN, ("authentication off: unsigned prescriptions are accepted "
                                            "(simulated cell only)")
    values = {
        "require_signatures": str(require_signatures).lower(),
        "trusted keys": trusted_keys if require_signatures else "not used",
        "prescriptions in progress": str(backlog.in_progress),
        "accepted since start": str(accepted),
        "rejected since start": str(rejected),
    }
    for queue in sorted(set(queues) | set(backlog.waiting) | backlog.in_flight):
        value = f"{backlog.waiting.get(queue, 0)} waiting, {int(queue in backlog.in_flight)} in flight"
        if queue in backlog.out_of_service:
            value += f"; out of service: {backlog.out_of_service[queue]}"
        if queue in absent:
            value += "; its device is not on the graph"
        values[f"queue {queue}"] = value
    values["offline cells"] = ", ".join(backlog.offline_cells) or "none"
    values["expired lots"] = ", ".join(expired) or "none"
    values["bowls and packets to take away"] = ", ".join(f"{cell}: {pid}" for cell, pid in sorted(backlog.bowls_waiting.items())) \
        or "none"
    return diagnostics.Status(level, message, values)


def to_time_msg(seconds: float):
    from builtin_interfaces.msg import Time
    ns = round(seconds * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class MasterNode(Node):
    def __init__(self, **kwargs):  # kwargs as rclpy.node.Node takes them, e.g. to compose nodes
        super().__init__("master", **kwargs)
        self._declare("state_dir", "runs/state", "where the formulary and ledger databases live")
        self._declare("data_dir", str(DATA_DIR), "formulary data (medicines, rules, cell layouts) to seed from")
        self._declare("claw_cell_namespace", "/claw_cell", "namespace of the herb-claw cell")
        # Above the device nodes' own stop_timeout_s (60 s), in which they answer what they stop.
        self._declare("stop_timeout_s", 70.0, "wall seconds a stopping master (given a stop signal) waits "
                                              "for the answers to the goals in progress")
        self._declare("offline_cells", "", "cells out of service, comma-separated: they finish what they "
                      "have begun, and their other prescriptions move to cells that can take them")
        self._declare("controller", "ours", "discharge controller asked of the shelves: ours or paper")
        self._declare("profile", "scurve", "guide motion profile asked of the shelves")
        self._declare("claw_method", "ours", "claw calibration method asked of the claw cell")
        self._declare("spoon_capacity_g", PlanConfig.spoon_capacity_g, "largest spoonful, g")
        self._declare("granule_tolerance_g", PlanConfig.granule_tolerance_g, "powder dose tolerance, g")
        self._declare("herb_threshold_g", PlanConfig.herb_threshold_g, "herb packet threshold, g")
        self._declare("require_signatures", True,
                      "accept only prescriptions signed by a trusted key (off only on a simulated cell)")
        self._declare("trusted_keys", "config/keys/trusted", "folder or YAML of trusted public keys")
        self._declare("confirm_bowl_exchange", True,
                      "a cell's next prescription waits until an operator confirms (exchange_bowl) that the last "
                      "one's bowl was taken off the lift (a herb cell: its packets off the turntable); off only "
                      "where a conveyor takes each bowl and each set of packets away")
        # Assumption: a day. A hospital system sends an order again within hours; a refill of the same
        # formula comes once the days its doses last are over.
        self._declare("repeat_window_h", 24.0, "a patient's prescription of the same medicines as one of theirs "
                      "accepted within this many hours is accepted with a warning naming it; 0: no check")

        state_dir = pathlib.Path(self._param("state_dir"))
        state_dir.mkdir(parents=True, exist_ok=True)
        self._state_lock = state_lock.hold(state_dir, "master")
        self.formulary = Formulary(str(state_dir / "formulary.sqlite"),
                                   data_dir=pathlib.Path(self._param("data_dir")))
        self.ledger = Ledger(str(state_dir / "ledger.sqlite"))

        self._status_pub = self.create_publisher(PrescriptionStatus, "/prescription_status", LATCHED)
        self._record_pub = self.create_publisher(DoseRecord, "/dose_records", RECORDS)
        self._inventory_pub = self.create_publisher(Inventory, "/inventory", LATCHED)
        self._exchange_pub = self.create_publisher(BowlExchange, "/bowl_exchanges", LATCHED)
        # The exchanges the last master published went with its process: each cell's latest again,
        # for a lift or claw cell that was down when it was confirmed and still shows that bowl.
        for last in self.ledger.last_exchanges():
            self._exchange_pub.publish(BowlExchange(stamp=self.get_clock().now().to_msg(), cell=last["cell"],
                                                    prescription_id=last["prescription_id"],
                                                    operator_id=last["operator_id"]))

        # The master runs on one thread (main() below) and no callback blocks: the order book,
        # the ledger and the outbox each have one writer.
        # One queue, and one action client, per device that serves a container: each shelf's
        # weigher of each powder cell, each herb cell's claw (Container.queue).
        queues = sorted({box.queue for box in self.formulary.containers()})
        self._device_clients = {
            queue: ActionClient(self, FillPacketWithHerb if self._is_claw(queue) else DispenseFromGallipot,
                                f"{self._namespace_of(queue)}/"
                                f"{'fill_packet_with_herb' if self._is_claw(queue) else 'dispense_from_gallipot'}")
            for queue in queues}

        # A goal goes straight to a ready server; otherwise it waits here and a timer sends it
        # when the server appears, so no callback ever waits for discovery.
        self._outbox: list = []
        self._sendings = sendings.GoalSendings()
        self._started: dict[str, float] = {}
        self.create_timer(OUTBOX_PERIOD_S, self._flush_outbox)

        self.dispatcher = Dispatcher(
            self.formulary, self.ledger, self._publish_status, self._publish_record, self._send_goal,
            PlanConfig(self._param("spoon_capacity_g"), self._param("granule_tolerance_g"),
                       self._param("herb_threshold_g")),
            on_stock_low=self._stock_low, authenticate=self._make_authenticator(),
            confirm_bowl_exchange=self._param("confirm_bowl_exchange"),
            repeat_window_s=3600.0 * self._param("repeat_window_h"))
        self._operator_verifier = (
            Verifier.from_path(self._param("trusted_keys"), seen=self.ledger.knows_request)
            if self._param("require_signatures") else None)
        # As read at start-up: what the authenticator above enforces, whatever is set later.
        self._signatures_required = self._param("require_signatures")
        self._trusted_keys = self._param("trusted_keys")
        self._accepted = self._rejected = 0
        diagnostics.publish_periodically(self, self._diagnostic_status)

        self.create_subscription(Prescription, "/prescriptions", self._on_prescription, INTAKE)
        self.create_subscription(SimTruth, "/sim/ground_truth", self._on_truth, INTAKE)
        self.create_service(GetInventory, "~/get_inventory", self._get_inventory)
        self.create_service(Refill, "~/refill", self._refill)
        self.create_service(CountStock, "~/count_stock", self._count_stock)
        self.create_service(ExchangeBowl, "~/exchange_bowl", self._exchange_bowl)
        self.create_service(CancelPrescription, "~/cancel_prescription", self._cancel_prescription)
        self.create_service(TraceLot, "~/trace_lot", self._trace_lot)
        self.create_service(GetPrescription, "~/get_prescription", self._get_prescription)
        self.create_service(GetStockCard, "~/get_stock_card", self._get_stock_card)
        self.create_service(GetClawCalibration, "~/get_claw_calibration", self._get_calibration)
        self.create_service(SetClawCalibration, "~/set_claw_calibration", self._set_calibration)
        # A device node that restarts publishes its status afresh: its sequence numbers start
        # again. A goal it had in flight is lost with it.
        self._status_seq: dict[str, int] = {}
        for queue in self._device_clients:
            self.create_subscription(DeviceStatus, f"{self._namespace_of(queue)}/status",
                                     lambda msg, info, queue=queue: self._on_device_status(queue, msg, info),
                                     QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                                durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.add_post_set_parameters_callback(self._on_parameters)
        self._take_offline(self._param("offline_cells"))
        resumed = self.dispatcher.resume()
        if resumed:
            self.get_logger().warning(f"resumed {resumed} dose(s) from the ledger after a restart")
        self._publish_inventory()  # after resume: it takes off the stock what was recorded before a stop
        # A jin of the wrong place would weigh every traditional-unit item wrong by the same share.
        self.get_logger().info(f"master ready; state in {state_dir}; 1 mace (qian) = "
                               f"{units.to_grams(1, 'qian', self.formulary.policy.jin_g):.4g} g by policy.yaml")

    def _make_authenticator(self):
        if not self._param("require_signatures"):
            self.get_logger().warning(
                "AUTHENTICATION IS OFF: unsigned prescriptions are accepted (simulated cell only)")
            return None
        verifier = Verifier.from_path(self._param("trusted_keys"), seen=self.ledger.holds)
        self.get_logger().info(f"authentication on; trusted keys from {self._param('trusted_keys')}")

        def authenticate(msg):
            try:
                verifier.verify(msg)
            except AuthError as exc:
                return StatusUpdate(getattr(msg, "id", ""), PrescriptionStatus.REJECTED, exc.code,
                                    f"authentication failed: {exc.reason}")
            return None
        return authenticate

    def _is_claw(self, queue: str) -> bool:
        return queue.rpartition("/")[2] == HERB_QUEUE

    def _namespace_of(self, queue: str) -> str:
        return self._param("claw_cell_namespace") if queue == HERB_QUEUE else f"/{queue}"

    def _on_parameters(self, parameters):
        for p in parameters:
            if p.name == "offline_cells":
                self._take_offline(p.value)

    def _take_offline(self, cells: str) -> None:
        wanted = {c.strip() for c in cells.split(",") if c.strip()}
        known = set(self.dispatcher.cells())
        for cell in sorted(wanted - known):
            self.get_logger().error(f"offline_cells: no cell {cell!r} (cells: {', '.join(sorted(known))})")
        for cell in sorted(known):
            if self.dispatcher.is_online(cell) == (cell in wanted):
                self.get_logger().warning(f"cell {cell!r} {'taken offline' if cell in wanted else 'back online'}")
                self.dispatcher.set_cell_online(cell, cell not in wanted)

    def _declare(self, name, default, description):
        self.declare_parameter(name, default, ParameterDescriptor(description=description))

    def _param(self, name):
        return self.get_parameter(name).value

    # -- intake -------------------------------------------------------------------------
    def _on_prescription(self, msg: Prescription):
        update = self.dispatcher.submit(msg)
        if update.state == PrescriptionStatus.REJECTED:
            self._rejected += 1
            self.get_logger().warning(f"rejected {update.prescription_id!r}: {update.reason}")
        else:
            self._accepted += 1
            self.get_logger().info(f"accepted {update.prescription_id!r}: {update.total} dose(s)")

    def _on_device_status(self, queue: str, msg: DeviceStatus, info):
        # A restarted device first: its goal in flight is lost with the old process, whatever the
        # new one reports (it may report a fault the lost goal left behind).
        seq = info["publication_sequence_number"]
        last = self._status_seq.get(queue)
        self._status_seq[queue] = seq
        if last is not None and seq <= last:
            self._device_restarted(queue)
        if msg.state == DeviceStatus.FAULT:
            reason = f"{queue} is out of service: {msg.last_error or 'fault'}"
            self.dispatcher.out_of_service(queue, reason)
            for goal in [g for g in self._outbox if g.queue == queue]:  # not (or no longer) being sent
                self._outbox.remove(goal)
                self._finish(goal, self.dispatcher.unsent_result(goal, reason, sent=goal.dose_id in self._started))
        else:
            self.dispatcher.out_of_service(queue, None)

    def _device_restarted(self, queue: str) -> None:
        # A goal still waiting here never reached the old process: the new one gets it.
        if any(g.queue == queue and g.dose_id not in self._started for g in self._outbox):
            return
        record = self.dispatcher.device_lost(queue, f"{queue} restarted")
        if record is None:
            return
        # Recorded as not dispensed again, so no sending of it may go out again (a resend would
        # reach the new process, which has never seen it) nor be waited for on stopping.
        self._outbox = [g for g in self._outbox if g.dose_id != record.dose_id]
        self._sendings.finished(record.dose_id)
        self._started.pop(record.dose_id, None)
        self.get_logger().error(f"{record.dose_id}: {record.error_text}")
        self._publish_inventory()

    def _on_truth(self, msg: SimTruth):
        # Only what reached the bowl or a packet is the dose; a spill is not.
        if msg.dose_id and (msg.destination == "bowl" or msg.destination.startswith("packet")):
            self.dispatcher.truth[msg.dose_id] = self.dispatcher.truth.get(msg.dose_id, 0.0) + msg.true_g

    # -- devices ------------------------------------------------------------------------
    def _send_goal(self, goal):
        # Called from inside the dispatcher: an unknown queue is reported by the timer instead,
        # so the dispatcher is never re-entered from its own call.
        client = self._device_clients.get(goal.queue)
        if client is not None and client.server_is_ready():
            self._transmit(goal, client)
        else:
            self._outbox.append(goal)

    def _flush_outbox(self):
        if not self.dispatcher.dispatching:  # stopping: the outbox sends nothing more either
            return
        now = time.monotonic()
        for goal in self._sendings.overdue(now, GOAL_RESPONSE_TIMEOUT_S):  # lost with a server gone away?
            self.get_logger().warning(f"{goal.dose_id}: no answer from {goal.queue}; sending it again")
            self._outbox.append(goal)
        for goal in list(self._outbox):
            client = self._device_clients.get(goal.queue)
            if client is None:
                self._outbox.remove(goal)
                self._finish(goal, DeviceResult(errors.BAD_ARGUMENT, f"no device for queue {goal.queue}"))
            elif client.server_is_ready():
                self._outbox.remove(goal)
                self._transmit(goal, client)

    def stop_dispatching(self, why: str) -> None:
        """Before the master stops (a stop signal, main): send nothing more, and wait up to
        stop_timeout_s for the answers to the goals in progress. The devices, stopped with the
        cell, stop those doses and answer with what they weighed; recorded, each is a dose on
        record rather than one whose outcome the next start can only call unknown. A goal whose
        device has left the graph is not waited for: its answer cannot come."""
        self.dispatcher.stop_dispatching()
        wait_s = self._param("stop_timeout_s")
        deadline = time.monotonic() + wait_s
        waiting = sendings.StopWait(SERVER_GONE_S)
        left = self._sendings.in_progress()
        if left:
            self.get_logger().warning(f"{why}: sending nothing more; waiting up to {wait_s:g} s for the "
                                      f"answers to {', '.join(sorted(left))}")
        while left and time.monotonic() < deadline:
            time.sleep(0.05)
            left, gone = waiting.still_waiting(self._sendings.in_progress(),
                                               lambda queue: self._device_clients[queue].server_is_ready(),
                                               time.monotonic())
            if gone:
                self.get_logger().error(f"{why}: no answer to {', '.join(sorted(gone))}: its device has left "
                                        "the graph; the next start asks it again")
        if left:
            self.get_logger().error(f"{why}: no answer to {', '.join(sorted(left))} after {wait_s:g} s; the "
                                    "next start asks their devices again")

    def _transmit(self, goal, client):
        self._started[goal.dose_id] = self.get_clock().now().nanoseconds / 1e9
        self._sendings.sent(goal, time.monotonic())
        client.send_goal_async(self._goal_msg(goal)).add_done_callback(
            lambda f: self._on_goal_response(goal, f))

    def _goal_msg(self, goal):
        if goal.kind == "raw_herbs":
            return FillPacketWithHerb.Goal(
                dose_id=goal.dose_id, prescription_id=goal.prescription_id, herb=goal.medicine,
                herb_code=goal.medicine_code, drawer=goal.container.rpartition("/")[2],
                expected_tag=goal.expected_tag,
                packet_index=goal.packet_index, first_packet=goal.first_packet,
                last_packet=goal.last_packet, target_g=goal.target_g, threshold_g=goal.tolerance_g,
                method=self._param("claw_method"))
        return DispenseFromGallipot.Goal(
            dose_id=goal.dose_id, prescription_id=goal.prescription_id, medicine=goal.medicine,
            medicine_code=goal.medicine_code, slot=goal.slot, expected_tag=goal.expected_tag,
            target_g=goal.target_g, tolerance_g=goal.tolerance_g,
            controller=self._param("controller"), profile=self._param("profile"))

    def _on_goal_response(self, goal, future):
        handle = future.result()
        action = self._sendings.answered(goal.dose_id, handle.accepted)
        if action == sendings.FOLLOW:
            self._outbox = [g for g in self._outbox if g.dose_id != goal.dose_id]  # no second sending
            handle.get_result_async().add_done_callback(lambda f: self._on_result(goal, f))
        elif action == sendings.REFUSED:
            self._finish(goal, DeviceResult(errors.BUSY, f"{goal.queue} refused the goal"))

    def _on_result(self, goal, future):
        wrapped = future.result()
        self._finish(goal, device_result(goal, wrapped.status, wrapped.result, self.dispatcher.unsent_result,
                                         self._started.pop(goal.dose_id, 0.0),
                                         self.get_clock().now().nanoseconds / 1e9))

    def _finish(self, goal, result: DeviceResult):
        self._sendings.finished(goal.dose_id)
        if result.error_code:
            self.get_logger().error(f"{goal.dose_id} ({goal.medicine}) failed: {result.error_msg}")
        self.dispatcher.on_result(goal, result)
        self._publish_inventory()

    # -- publishing ---------------------------------------------------------------------
    def _publish_status(self, update: StatusUpdate):
        msg = PrescriptionStatus(
            prescription_id=update.prescription_id, state=update.state, code=update.code,
            reason=update.reason, item=update.item, done=update.done, total=update.total,
            cell=update.cell)
        msg.stamp = self.get_clock().now().to_msg()
        self._status_pub.publish(msg)

    def _publish_record(self, rec):
        self._record_pub.publish(record_msg(rec))

    def _inventory_items(self, medicine: str = ""):
        code = None
        if medicine:
            found = self.formulary.lookup(medicine)
            if found is None:
                return None
            code = found.code
        items, today = [], self.formulary.today()
        for c in self.formulary.containers(medicine_code=code):
            items.append(InventoryItem(
                container=c.id, kind="gallipot" if c.shelf is not None else "drawer",
                medicine_code=c.medicine_code, medicine=self.formulary.medicine(c.medicine_code).label,
                tag=c.tag, lot=c.lot, expires=c.expires, expired=c.expired(today), grams=float(c.stock_g),
                low_threshold_g=float(c.low_threshold_g), low=bool(c.low)))
        return items

    def _publish_inventory(self):
        msg = Inventory(items=self._inventory_items())
        msg.stamp = self.get_clock().now().to_msg()
        self._inventory_pub.publish(msg)

    def _diagnostic_status(self) -> diagnostics.Status:
        absent = frozenset(q for q, client in self._device_clients.items() if not client.server_is_ready())
        today = self.formulary.today()
        expired = tuple(c.id for c in self.formulary.containers() if c.expired(today))
        return master_status(self._signatures_required, self._trusted_keys, self.dispatcher.backlog(),
                             self._device_clients, self._accepted, self._rejected, absent, expired)

    def _stock_low(self, container: str, grams: float):
        self.get_logger().warning(f"stock low in {container}: {grams:.1f} g left; refill it")

    # -- operator services --------------------------------------------------------------
    def _get_inventory(self, request, response):
        response.items = self._inventory_items(request.medicine) or []
        return response

    def _refused(self, kind: str, request) -> str:
        """Why an operator request may not go ahead ("" if it may). One that passes is kept in
        the ledger (_spend) before it is acted on, and its answer after."""
        if self._operator_verifier is not None:
            try:
                self._operator_verifier.verify(request, kind)
            except AuthError as exc:
                self.get_logger().warning(f"{kind} by {request.operator_id!r} refused: {exc.reason}")
                return f"authentication failed: {exc.reason}"
        elif request.request_id and self.ledger.knows_request(request.request_id):
            return f"request_id {request.request_id!r} already used"
        return ""

    def _spend(self, kind: str, request) -> str:
        """Keep a request that passed authentication before acting on it, which spends its
        request_id: a master that stops while acting (the refill in the formulary, the answer not
        yet kept) must not act on the same request again when it is sent again, and count a
        refill twice. Returns the id it is kept under."""
        request_id = request.request_id or f"unsigned/{uuid.uuid4()}"
        signed_fields = json.loads(signing.canonical(request, kind))["fields"]
        self.ledger.add_request(request_id, kind, request.operator_id, signed_fields, False,
                                "not answered: the master stopped while it acted on it; check before sending it anew")
        return request_id

    def _operator_request(self, kind: str, label: str, request, response, act, refusals=(ValueError,)):
        """Authenticate an operator request, keep it in the ledger, do it (`act()` returns the
        answer's message; raising one of `refusals` refuses it), and keep its answer."""
        refusal = self._refused(kind, request)
        if refusal:
            response.success, response.message = False, f"{label} refused: {refusal}"
            return response
        request_id = self._spend(kind, request)
        try:
            response.message = act()
            response.success = True
        except refusals as exc:
            response.success, response.message = False, f"{label} refused: {exc}"
        self.ledger.answer_request(request_id, response.success, response.message)
        return response

    def _refill(self, request, response):
        def refill():
            self.dispatcher.refill(request.container, request.grams, request.lot, request.operator_id,
                                   request.expires, medicine_code=request.medicine_code or None,
                                   emptied=request.emptied)
            response.item = [i for i in self._inventory_items() if i.container == request.container][0]
            emptied = "emptied, then " if request.emptied else ""
            return (f"{request.container}: {emptied}+{request.grams:.1f} g of lot {request.lot} "
                    f"(expires {request.expires})")
        self._operator_request("refill", "refill", request, response, refill, (FormularyError, ValueError, KeyError))
        self._publish_inventory()
        return response

    def _count_stock(self, request, response):
        def count():
            before = self.dispatcher.count_stock(request.container, request.grams, request.operator_id,
                                                 request.reason, medicine_code=request.medicine_code or None)
            response.item = [i for i in self._inventory_items() if i.container == request.container][0]
            message = (f"{request.container}: counted {request.grams:.1f} g, the book said {before:.1f} g "
                       f"({request.grams - before:+.1f} g; {request.reason})")
            self.get_logger().info(f"{message} (by {request.operator_id!r})")
            return message
        self._operator_request("count_stock", "stock count", request, response, count,
                               (FormularyError, ValueError, KeyError))
        self._publish_inventory()
        return response

    def _exchange_bowl(self, request, response):
        def exchange():
            message = self.dispatcher.exchange_bowl(request.cell, request.prescription_id, request.operator_id)
            self.get_logger().info(f"{message} (by {request.operator_id!r})")
            self._exchange_pub.publish(BowlExchange(
                stamp=self.get_clock().now().to_msg(), cell=request.cell, prescription_id=request.prescription_id,
                operator_id=request.operator_id))
            return message
        return self._operator_request("exchange_bowl", "bowl exchange", request, response, exchange)

    def _cancel_prescription(self, request, response):
        def cancel():
            # Goals waiting here for their device's server have reached no device: withdrawn too.
            unsent = [g for g in self._outbox
                      if g.prescription_id == request.prescription_id and g.dose_id not in self._started]
            message = self.dispatcher.cancel(request.prescription_id, request.operator_id, request.reason, unsent)
            self._outbox = [g for g in self._outbox if g not in unsent]
            self.get_logger().warning(message)
            return message
        return self._operator_request("cancel", "cancellation", request, response, cancel)

    def _trace_lot(self, request, response):
        lot = request.lot.strip()
        if not lot:
            response.success, response.message = False, "name the lot to trace"
            return response
        found = self.dispatcher.trace_lot(lot)
        response.records = [record_msg(rec) for rec, _, _ in found]
        response.patients = [patient for _, patient, _ in found]
        response.recorded = [to_time_msg(t) for _, _, t in found]
        response.success = True
        response.message = lot_summary(lot, [rec for rec, _, _ in found], response.patients)
        return response

    def _get_prescription(self, request, response):
        found = self.dispatcher.account(request.prescription_id.strip())
        if found is None:
            response.success = False
            response.message = f"the ledger holds no prescription {request.prescription_id.strip()!r}"
            return response
        response.success, response.message = True, found.summary()
        response.state, response.reason, response.patient = found.state, found.reason, found.patient
        response.received_json = json.dumps(found.received, ensure_ascii=False, sort_keys=True)
        response.received = to_time_msg(found.received_time)
        response.doses_planned = found.doses_planned
        response.records = [record_msg(rec) for rec in found.records]
        response.recorded = [to_time_msg(t) for t in found.recorded]
        response.bowl = found.bowl
        return response

    def _get_stock_card(self, request, response):
        container = request.container.strip()
        try:
            box = self.formulary.container(container)
        except KeyError:
            response.success, response.message = False, f"the formulary has no container {container!r}"
            return response
        moves = self.formulary.stock_card(container, request.last)
        response.moves = [StockMove(
            stamp=to_time_msg(m["time"]), kind=m["kind"], change_g=float(m["change_g"]),
            stock_g=float(m["stock_after"]), lot=m["lot"], expires=m["expires"], operator_id=m["operator"],
            dose_id=m["dose_id"] or "", reason=m["reason"]) for m in moves]
        shown = f"{len(moves)} move{'' if len(moves) == 1 else 's'}"
        if request.last and len(moves) == request.last:
            shown = f"the latest {shown}"
        response.success = True
        response.message = (f"{container} ({box.medicine_code} {self.formulary.medicine(box.medicine_code).label}): "
                            f"{shown}; {box.stock_g:.1f} g on the book")
        return response

    def _get_calibration(self, request, response):
        found = self.formulary.lookup(request.herb)
        stored = self.formulary.get_claw_calibration(found.code, request.method or None) if found else None
        response.found = stored is not None
        if stored is not None:
            method, params = stored
            response.calibration = ClawCalibration(
                herb=found.code, method=method, params_json=json.dumps(params))
        return response

    def _set_calibration(self, request, response):
        def store():
            cal = request.calibration
            found = self.formulary.lookup(cal.herb)
            if found is None:
                raise ValueError(f"unknown herb {cal.herb!r}")
            params = claw_calibration_params(cal.method, cal.params_json, cal.coefficients, cal.r_squared)
            self.formulary.set_claw_calibration(found.code, cal.method, params)
            return f"calibration of {found.code} stored"
        return self._operator_request("calibrate", "calibration", request, response, store)

    def destroy_node(self):
        self.formulary.close()
        self.ledger.close()
        self._state_lock.close()
        super().destroy_node()


def device_result(goal, status: int, r, unknown, start: float, end: float) -> DeviceResult:
    """A device action's answer to `goal` as the dispatcher takes it. A goal that did not succeed
    and names no error (a device whose execute callback raised: rclpy aborts it with an empty
    result; a goal its server lost) says nothing of what reached the bowl or the packet: that is
    `unknown(goal, why, sent=True)`, not 0 g dispensed."""
    if status != GoalStatus.STATUS_SUCCEEDED and not r.error_code:
        return unknown(goal, f"{goal.queue} ended the goal (status {status}) without a result", sent=True)
    return DeviceResult(
        error_code=r.error_code, error_msg=r.error_msg, measured_g=r.measured_g,
        discharge_time_s=getattr(r, "discharge_time_s", 0.0), fine_from_s=getattr(r, "fine_from_s", 0.0),
        device_time_s=r.device_time_s, grasps=getattr(r, "grasps", 0), container_tag=r.container_tag,
        device=f"/{goal.queue}", start=start, end=end, cancelled=r.error_code == errors.CANCELLED)


def main(args=None):
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)  # see spin_until_signal
    node = None
    try:
        node = MasterNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin_until_signal(executor, node.stop_dispatching)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (state_lock.StateDirInUse, DatabaseFileError, FormularyError) as exc:  # said plainly, not as a traceback
        rclpy.logging.get_logger("master").fatal(str(exc))
        raise SystemExit(1) from None
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
