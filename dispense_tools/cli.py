"""`dispense`: the operator's command line for the cell.

    dispense submit FILE.yaml [--sign KEY --signer ID] [--watch]
    dispense watch [PRESCRIPTION_ID]
    dispense inventory [MEDICINE]
    dispense refill CONTAINER GRAMS --lot LOT --expires YYYY-MM-DD --operator ID [--emptied]
                    [--medicine CODE] [--sign KEY]
    dispense count-stock CONTAINER GRAMS --reason TEXT --operator ID [--medicine CODE] [--sign KEY]
    dispense exchange-bowl CELL PRESCRIPTION_ID --operator ID [--sign KEY]
    dispense cancel PRESCRIPTION_ID --operator ID --reason TEXT [--sign KEY]
    dispense trace-lot LOT
    dispense show PRESCRIPTION_ID
    dispense stock-card CONTAINER [--last N]
    dispense check-scale DEVICE GRAMS --operator ID [--adjust] [--sign KEY]
    dispense reassign-container CONTAINER [CONTAINER ...] --operator ID --reason TEXT
    dispense calibrate HERB|--all [--seed N] [--json FILE]
    dispense record -o DIR [TOPIC ...]
    dispense play BAG [--rate R]
    dispense report BAG -o OUT.html [--calibration FILE]

Errors print one line, `dispense: <cause>`, and exit non-zero (EXIT_CODES below). Every wait for
the master or another node is bounded by --timeout, and ROS's teardown after the answer by
TEARDOWN_S; a watch runs until its prescription ends, or until Ctrl-C.
"""
from __future__ import annotations

import argparse
import faulthandler
import json
import os
import sys
import threading
import time
import uuid
from pathlib import Path

from dispense_common.times import minute
from dispense_tools.progress import (TERMINAL_STATES, Board, Screen, about_a_copy, can_redraw, device_of,
                                     outcome_name, reason_text, state_name, table)

EXIT_OK = 0
EXIT_ERROR = 1  # bad input, or the cell refused the request
EXIT_USAGE = 2  # bad command line (argparse)
EXIT_NO_CELL = 3  # the master or a device is not on this ROS domain, or did not answer in time
EXIT_REJECTED = 4  # the master rejected the prescription
EXIT_FAILED = 5  # the prescription failed while dispensing
EXIT_INTERRUPTED = 130  # Ctrl-C before the watched prescription ended (128 + SIGINT)
EXIT_CODES = f"""exit codes:
  {EXIT_OK}    done (a watched prescription is DONE)
  {EXIT_ERROR}    bad input, or the cell refused the request
  {EXIT_USAGE}    bad command line
  {EXIT_NO_CELL}    no master (or node) on this ROS domain, or no answer within --timeout
  {EXIT_REJECTED}    the prescription was REJECTED
  {EXIT_FAILED}    the prescription FAILED
  {EXIT_INTERRUPTED}  interrupted before the watched prescription ended
"""

DEFAULT_TIMEOUT_S = 5.0  # assumption: DDS discovery on one host takes well under a second
# Commands that do not wait for the cell, so take no --timeout.
OFFLINE_COMMANDS = frozenset({"reassign-container", "calibrate", "record", "play", "report"})
# assumption: what the master has latched (statuses, records) reaches a new subscriber within
# this time of its publisher being matched.
LATCH_SETTLE_S = 0.5
FEEDBACK_DISCOVERY_S = 1.0  # how often `watch` looks for device action feedback topics
REDRAW_S = 0.25  # assumption: 4 redraws a second are smooth enough and cheap on a dumb terminal
MASTER_GONE_S = 3.0  # the watch gives up when the master has been off the graph this long
TEARDOWN_S = 10.0  # assumption: ROS shuts down in well under this; beyond it the process exits without
TEARDOWN_GRACE_S = 2.0  # for close_all's own exit, before the watchdog of a teardown that keeps the GIL
FEEDBACK_TYPES = {  # action feedback the watch shows, by message type
    "dispense_msgs/action/DispenseFromGallipot_FeedbackMessage",
    "dispense_msgs/action/FillPacketWithHerb_FeedbackMessage",
    "dispense_msgs/action/BringBowlToShelf_FeedbackMessage",
}
STATUS_TOPIC = "/prescription_status"
RECORDS_TOPIC = "/dose_records"
PRESCRIPTIONS_TOPIC = "/prescriptions"


class CliError(Exception):
    def __init__(self, message: str, code: int = EXIT_ERROR):
        super().__init__(message)
        self.code = code


def _domain() -> str:
    return os.environ.get("ROS_DOMAIN_ID", "0")


def _no_master(what: str, timeout_s: float) -> CliError:
    return CliError(f"no master on this ROS domain (ROS_DOMAIN_ID={_domain()}): {what} within "
                    f"{timeout_s:g} s", EXIT_NO_CELL)


# ---------------------------------------------------------------------------------------------
# The ROS side: one node, spun in this thread

class Session:
    """rclpy, one node and an executor for the duration of a command.

    A command does not tear ROS down: main() does, once the command's answer is printed, and
    bounds it by TEARDOWN_S, since the middleware's teardown is the one wait in a command that no
    --timeout covers (a run once hung there, its answer unprinted)."""
    opened: list[Session] = []

    def __init__(self, timeout_s: float):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.timeout_s = timeout_s
        self._rclpy = rclpy
        try:
            # Ctrl-C stays Python's KeyboardInterrupt, so a watch can end cleanly.
            rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
        except Exception as exc:  # rclpy raises RCLError for a broken middleware setup
            raise CliError(f"cannot start ROS: {exc}", EXIT_NO_CELL) from None
        self.node = rclpy.create_node(f"dispense_cli_{os.getpid()}")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        Session.opened.append(self)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown()

    @classmethod
    def close_all(cls, timeout_s: float) -> bool:
        """Close every session opened; False if that did not finish within timeout_s."""
        def close():
            while cls.opened:
                cls.opened.pop().close()
        closer = threading.Thread(target=close, name="ros-teardown", daemon=True)
        closer.start()
        closer.join(timeout_s)
        return not closer.is_alive()

    def spin_until(self, done, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def call(self, srv_type, name: str, request):
        client = self.node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=self.timeout_s):
            if not name.startswith("/master/"):
                raise CliError(f"no {name} on this ROS domain (ROS_DOMAIN_ID={_domain()}) within "
                               f"{self.timeout_s:g} s: is the device's node running and active?", EXIT_NO_CELL)
            raise _no_master(f"{name} not found", self.timeout_s)
        future = client.call_async(request)
        if not self.spin_until(future.done, self.timeout_s):
            raise CliError(f"{name} did not answer within {self.timeout_s:g} s", EXIT_NO_CELL)
        return future.result()


def _latched(depth: int):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Watcher:
    """Feeds a progress Board from /prescription_status, /dose_records and every device's action
    feedback topic (found on the graph as the devices come up)."""

    def __init__(self, session: Session, board, keep_statuses_of: str | None = None):
        from dispense_msgs.msg import DoseRecord, PrescriptionStatus

        self.session = session
        self.board = board
        # Every status of one prescription, as received (a submission looks for its answer among
        # them); a watch of the whole cell, which may run for days, keeps none.
        self.keep_statuses_of = keep_statuses_of
        self.kept_statuses: list = []
        node = session.node
        # Depths as the master's publishers (dispense_msgs / master_node QoS), so the whole
        # latched history arrives.
        self.status_sub = node.create_subscription(PrescriptionStatus, STATUS_TOPIC, self._on_status,
                                                   _latched(100))
        node.create_subscription(DoseRecord, RECORDS_TOPIC, self._on_record, _latched(200))
        self._feedback: dict[str, object] = {}  # topic -> subscription
        self._next_discovery = 0.0

    def _on_status(self, msg) -> None:
        if msg.prescription_id == self.keep_statuses_of:
            self.kept_statuses.append(msg)
        if about_a_copy(msg):  # the order itself goes on: the board keeps its state
            return
        self.board.prescription(msg.prescription_id, state_name(msg.state), msg.done, msg.total,
                                msg.code, msg.reason, msg.item)

    def _on_record(self, msg) -> None:
        self.board.dose(msg.dose_id, msg.prescription_id, msg.medicine, msg.target_g, msg.measured_g,
                        msg.tolerance_g, msg.outcome, device_of(msg.device), msg.error_text)

    def discover(self, now: bool = False) -> None:
        """Subscribe to action feedback topics that have appeared since the last look."""
        if not now and time.monotonic() < self._next_discovery:
            return
        self._next_discovery = time.monotonic() + FEEDBACK_DISCOVERY_S
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from dispense_tools.bag import message_class  # imports the message packages it names

        for topic, types in self.session.node.get_topic_names_and_types():
            if topic in self._feedback or not topic.endswith("/_action/feedback"):
                continue
            kind = next((t for t in types if t in FEEDBACK_TYPES), None)
            if kind is None:
                continue
            device = device_of(topic.removesuffix("/_action/feedback").rpartition("/")[0])
            # Best effort matches any publisher; a missed feedback is replaced by the next one.
            self._feedback[topic] = self.session.node.create_subscription(
                message_class(kind), topic, lambda m, d=device: self._on_feedback(d, m.feedback),
                QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))

    def _on_feedback(self, device: str, fb) -> None:
        if hasattr(fb, "phase_name"):
            self.board.device(device, fb.phase_name or str(fb.phase), fb.grams, fb.target_g,
                              grasps=getattr(fb, "grasps", None))
        else:  # the lift reports where it is going
            self.board.device(device, "moving", fb.position_mm, fb.target_mm, unit="mm")

    def wait_for_master(self, need_subscriber: bool = False) -> None:
        """Until the master's status publisher is matched (and, for a submission, the master
        listens on /prescriptions), then until its latched history has arrived."""
        node, timeout_s = self.session.node, self.session.timeout_s

        def found():
            listening = not need_subscriber or node.count_subscribers(PRESCRIPTIONS_TOPIC) > 0
            return listening and self.status_sub.get_publisher_count() > 0

        if not self.session.spin_until(found, timeout_s):
            what = (f"nobody subscribes to {PRESCRIPTIONS_TOPIC}" if need_subscriber and
                    node.count_subscribers(PRESCRIPTIONS_TOPIC) == 0 else f"nobody publishes {STATUS_TOPIC}")
            raise _no_master(what, timeout_s)
        # Feedback is not latched: subscribe to the devices already up before anything is
        # submitted, or the first dose's phases pass while discovery catches up.
        self.discover(now=True)
        self.session.spin_until(
            lambda: all(sub.get_publisher_count() > 0 for sub in self._feedback.values()), LATCH_SETTLE_S)
        self.session.spin_until(lambda: False, LATCH_SETTLE_S)

    def run(self, prescription_id: str | None, title: str) -> int:
        """Show progress until the prescription ends (its exit code) or, without one, Ctrl-C."""
        screen = Screen(sys.stdout, can_redraw(sys.stdout, os.environ))
        next_draw = 0.0
        master_seen = time.monotonic()
        try:
            while True:
                self.session.executor.spin_once(timeout_sec=0.05)
                self.discover()
                now = time.monotonic()
                state = self.board.state_of(prescription_id) if prescription_id else None
                # A log (not a terminal) gets every milestone, however short; a terminal is
                # redrawn at REDRAW_S.
                if not screen.redraw or now >= next_draw or state in TERMINAL_STATES:
                    screen.show(self.board.rows(), f"{title}   (ROS_DOMAIN_ID={_domain()}, "
                                                   f"{time.strftime('%H:%M:%S')}, Ctrl-C to stop)")
                    next_draw = now + REDRAW_S
                if state in TERMINAL_STATES:
                    code = _exit_for(state, prescription_id, self.board.reason_of(prescription_id))
                    print(self.board.summary(prescription_id))
                    return code
                if self.status_sub.get_publisher_count() > 0:
                    master_seen = now
                elif now - master_seen > MASTER_GONE_S:
                    raise CliError(f"the master left ROS_DOMAIN_ID={_domain()} (no {STATUS_TOPIC} "
                                   f"publisher for {MASTER_GONE_S:g} s)", EXIT_NO_CELL)
        except KeyboardInterrupt:
            if prescription_id is None:
                return EXIT_OK
            state = self.board.state_of(prescription_id) or "unknown to the master"
            raise CliError(f"interrupted; {prescription_id} is {state} (the cell carries on)",
                           EXIT_INTERRUPTED) from None


def _exit_for(state: str, pid: str, reason: str) -> int:
    if state == "REJECTED":
        raise CliError(f"{pid} REJECTED: {reason}", EXIT_REJECTED)
    if state == "FAILED":
        raise CliError(f"{pid} FAILED: {reason}", EXIT_FAILED)
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# Commands

def prescription_message(rx: dict, path: str | None = None):
    """The Prescription message of a prescription mapping (as dispense_tools.sign reads it, the
    demo writes it, master_node.fhir maps it), its field types and ranges checked (rosidl's
    check_fields; off by default in Jazzy): CliError naming `path` (by default the id) and the
    field. An amount written as a whole number is the float the message's float64 holds."""
    from dispense_msgs.msg import Prescription, PrescriptionItem

    path = path or f"prescription {rx.get('id')!r}"

    def filled(msg, fields: dict, where: str):
        for name, value in fields.items():
            if name == "amount" and type(value) is int:  # not a bool, which is no amount
                value = float(value)
            try:
                setattr(msg, name, value)
            except AssertionError as exc:
                raise CliError(f"{path}: {where}{name}: {exc}") from None
        return msg

    fields = dict(rx)
    items = fields.pop("items", [])
    msg = filled(Prescription(check_fields=True), fields, "")
    msg.items = [filled(PrescriptionItem(check_fields=True), item, f"items[{i}].")
                 for i, item in enumerate(items)]
    return msg


def _answer_to_submission(session: Session, statuses: list, pid: str, before: int, timeout_s: float):
    """The master's answer to a prescription `pid` just published, from its statuses as they
    arrive, given how many had arrived before. A new id's first status is the answer. An id the
    master already holds can only be answered REJECTED (a copy); meanwhile the order under that
    id goes on publishing its own progress, which is no answer to this submission."""
    from dispense_msgs.msg import PrescriptionStatus

    def answer():
        new = statuses[before:]
        if before:
            new = [s for s in new if s.state == PrescriptionStatus.REJECTED]
        return new[0] if new else None

    def refusal():
        return next((s for s in statuses[before:] if about_a_copy(s)), None)

    if not session.spin_until(lambda: answer() is not None, timeout_s):
        raise CliError(f"the master sent no status for {pid} within {timeout_s:g} s", EXIT_NO_CELL)
    if not before and not about_a_copy(answer()):
        # The latched history of an order already under this id may come later than the settle
        # allowed it, and its first status ahead of the refusal of this copy.
        session.spin_until(lambda: refusal() is not None, LATCH_SETTLE_S)
    return refusal() or answer()


def cmd_submit(args) -> int:
    from dispense_common import signing
    from dispense_msgs.msg import Prescription
    from dispense_tools.sign import read_prescription

    if bool(args.sign) != bool(args.signer):
        raise CliError("signing needs both --sign KEY and --signer ID", EXIT_USAGE)
    try:
        rx = read_prescription(args.file)
        if args.sign:
            rx = signing.signed(rx, signing.load_private_key(args.sign), args.signer)
    except ValueError as exc:  # also KeyFileError and EncodingError
        raise CliError(str(exc)) from None
    msg = prescription_message(rx, args.file)
    if not msg.id:
        raise CliError(f"{args.file}: the prescription has no id")
    session = Session(args.timeout)
    board = Board(msg.id)
    watcher = Watcher(session, board, keep_statuses_of=msg.id)
    publisher = session.node.create_publisher(Prescription, PRESCRIPTIONS_TOPIC, 50)
    watcher.wait_for_master(need_subscriber=True)
    before = len(watcher.kept_statuses)
    publisher.publish(msg)
    answer = _answer_to_submission(session, watcher.kept_statuses, msg.id, before, args.timeout)
    if before or about_a_copy(answer):  # this submission was refused; the order under its id is another's
        raise CliError(f"{msg.id} REJECTED: {answer.code}: {answer.reason}", EXIT_REJECTED)
    if args.watch:
        return watcher.run(msg.id, f"dispense: {msg.id}")
    state, reason = state_name(answer.state), reason_text(answer)
    code = _exit_for(state, msg.id, reason)  # raises for REJECTED
    print(f"{msg.id}: {state}" + (f" ({reason})" if reason else ""))
    return code


def cmd_watch(args) -> int:
    session = Session(args.timeout)
    watcher = Watcher(session, Board(args.prescription_id))
    watcher.wait_for_master()
    return watcher.run(args.prescription_id, f"dispense watch {args.prescription_id or ''}".strip())


def cmd_inventory(args) -> int:
    from dispense_msgs.srv import GetInventory

    items = Session(args.timeout).call(GetInventory, "/master/get_inventory",
                                       GetInventory.Request(medicine=args.medicine)).items
    if not items:
        raise CliError(f"no container holds {args.medicine!r}" if args.medicine else
                       "the master lists no containers")
    rows = [[i.container, i.kind, f"{i.medicine} ({i.medicine_code})", f"{i.grams:.1f}",
             f"{i.low_threshold_g:.1f}", i.lot, i.expires or "not recorded", i.tag,
             " ".join(word for word, on in (("LOW", i.low), ("EXPIRED", i.expired)) if on)] for i in items]
    print("\n".join(table(["container", "kind", "medicine", "grams", "low at", "lot", "expires", "tag", "stock"],
                          rows)))
    low, expired = sum(i.low for i in items), sum(i.expired for i in items)
    if low:
        print(f"{low} container(s) low: refill with `dispense refill CONTAINER GRAMS --lot LOT --expires "
              "YYYY-MM-DD --operator ID`")
    if expired:
        print(f"{expired} container(s) past their lot's expiry date, dispensed from no more: empty and refill "
              "with `dispense refill CONTAINER GRAMS --lot LOT --expires YYYY-MM-DD --operator ID --emptied`")
    return EXIT_OK


def _operator_request(srv_type, service: str, kind: str, args, **fields):
    """Sign (with --sign) and send an operator request to `service` (the master's, or a device's);
    its answer, or CliError with the refusal."""
    from dispense_common import signing

    request = srv_type.Request(operator_id=args.operator, request_id=f"{kind}/{uuid.uuid4()}", **fields)
    if args.sign:
        try:
            request.signature = signing.sign(request, signing.load_private_key(args.sign), args.operator,
                                             kind=kind)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    return _ask(srv_type, service, request, args.timeout)


def _ask(srv_type, service: str, request, timeout_s: float):
    """Send `request` to `service`; its answer, or CliError with the message of a refusal."""
    response = Session(timeout_s).call(srv_type, service, request)
    if not response.success:
        raise CliError(response.message)
    return response


def cmd_refill(args) -> int:
    from dispense_msgs.srv import Refill

    response = _operator_request(Refill, "/master/refill", "refill", args, container=args.container,
                                 medicine_code=args.medicine or "", grams=args.grams, lot=args.lot,
                                 expires=args.expires, emptied=args.emptied)
    item = response.item
    print(f"{response.message}; {item.container} now holds {item.grams:.1f} g of {item.medicine}")
    return EXIT_OK


def cmd_count_stock(args) -> int:
    from dispense_msgs.srv import CountStock

    response = _operator_request(CountStock, "/master/count_stock", "count_stock", args, container=args.container,
                                 medicine_code=args.medicine or "", grams=args.grams, reason=args.reason)
    print(f"{response.message}; {response.item.container} now holds {response.item.grams:.1f} g of "
          f"{response.item.medicine}")
    return EXIT_OK


def cmd_exchange_bowl(args) -> int:
    from dispense_msgs.srv import ExchangeBowl

    print(_operator_request(ExchangeBowl, "/master/exchange_bowl", "exchange_bowl", args, cell=args.cell,
                            prescription_id=args.prescription_id).message)
    return EXIT_OK


def cmd_cancel(args) -> int:
    from dispense_msgs.srv import CancelPrescription

    print(_operator_request(CancelPrescription, "/master/cancel_prescription", "cancel", args,
                            prescription_id=args.prescription_id, reason=args.reason).message)
    return EXIT_OK


def cmd_trace_lot(args) -> int:
    from dispense_msgs.srv import TraceLot

    response = _ask(TraceLot, "/master/trace_lot", TraceLot.Request(lot=args.lot), args.timeout)
    rows = [[minute(t.sec), r.prescription_id, patient or "-",
             r.medicine, r.container, r.lot, f"{r.measured_g:.2f}", outcome_name(r.outcome)]
            for r, patient, t in zip(response.records, response.patients, response.recorded)]
    if rows:
        print("\n".join(table(["recorded", "prescription", "patient", "medicine", "container", "lots held", "grams",
                              "outcome"], rows)))
    print(response.message)
    return EXIT_OK


def cmd_show(args) -> int:
    from dispense_msgs.srv import GetPrescription

    response = _ask(GetPrescription, "/master/get_prescription",
                    GetPrescription.Request(prescription_id=args.prescription_id), args.timeout)
    print(_as_prescribed(json.loads(response.received_json or "{}")))
    rows = [[r.dose_id, r.medicine, r.container, r.lot or "-", f"{r.target_g:.2f}",
             f"{r.measured_g:.2f}", outcome_name(r.outcome), minute(t.sec),
             r.error_text] for r, t in zip(response.records, response.recorded)]
    if rows:
        print("\n".join(table(["dose", "medicine", "container", "lot", "target g", "weighed g", "outcome",
                               "recorded", "note"], rows)))
    print(response.message)
    return EXIT_OK


def _as_prescribed(received) -> str:
    """'as prescribed by Dr Lin: Yi Guan Jian, granules, 3 doses: Chinese Angelica 0.6 g, ...', from
    the prescription as the master received it (a rejected one may lack any of it)."""
    if not isinstance(received, dict):
        return "as prescribed: (not a prescription the master could read)"
    items = received.get("items") if isinstance(received.get("items"), list) else []
    doses = received.get("doses") or 1
    what = ", ".join(str(x) for x in (received.get("formula"), received.get("kind"),
                                      f"{doses} dose{'' if doses == 1 else 's'}") if x)
    written = ", ".join(f"{i.get('medicine', '?')} {i.get('amount', '?')} {i.get('unit', '')}".rstrip()
                        for i in items if isinstance(i, dict))
    by = f" by {received['prescriber']}" if received.get("prescriber") else ""
    return f"as prescribed{by}: {what}: {written or 'no items'}"


def cmd_stock_card(args) -> int:
    from dispense_msgs.srv import GetStockCard

    response = _ask(GetStockCard, "/master/get_stock_card",
                    GetStockCard.Request(container=args.container, last=args.last), args.timeout)
    rows = [[minute(m.stamp.sec), m.kind,
             f"{m.change_g:+.2f}" if m.kind != "reassign" else "set", f"{m.stock_g:.2f}", m.lot, m.operator_id or "-",
             m.dose_id or m.reason] for m in response.moves]
    if rows:
        print("\n".join(table(["when", "move", "change g", "stock g", "lot", "operator", "dose or reason"], rows)))
    print(response.message)
    return EXIT_OK


def _moves(text: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 2 ** 32 - 1:  # GetStockCard's uint32
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of moves (1 or more)")
    return int(text)


def cmd_check_scale(args) -> int:
    from dispense_msgs.srv import CheckScale

    device = "/" + args.device.strip("/")
    print(_operator_request(CheckScale, f"{device}/check_scale", "check_scale", args, device=device,
                            reference_g=args.grams, adjust=args.adjust).message)
    return EXIT_OK


def cmd_reassign_container(args) -> int:
    """On the cell's own files, with its master stopped: a start refuses a container that its
    cell file now describes otherwise, so that a gallipot given another medicine is never taken
    for its old one unnoticed; this records that change on purpose."""
    from dispense_common import state_lock
    from dispense_common.ledger import DatabaseFileError, Ledger
    from master_node.formulary import DATA_DIR, Formulary, FormularyError

    state_dir = Path(args.state_dir)
    if not (state_dir / "formulary.sqlite").exists():
        raise CliError(f"{state_dir} holds no formulary.sqlite: name the master's state_dir (--state-dir)")
    try:
        lock = state_lock.hold(state_dir, "master")
    except state_lock.StateDirInUse as exc:
        raise CliError(f"{exc}; reassign containers with the master stopped") from None
    try:
        ledger = Ledger(str(state_dir / "ledger.sqlite"))
        try:
            owed = [g["dose_id"] for g in ledger.unresolved() + ledger.pending() if g["container"] in args.containers]
        finally:
            ledger.close()
        if owed:
            raise CliError(f"doses still to be dispensed from {', '.join(args.containers)} (e.g. {', '.join(owed[:3])}; "
                           f"{len(owed)} in all) were planned for what the container held: put the old cell file "
                           "back, let the master finish them, then reassign")
        for line in Formulary.reassign(str(state_dir / "formulary.sqlite"), args.containers, args.operator,
                                       args.reason, data_dir=Path(args.data_dir or DATA_DIR)):
            print(line)
    except (FormularyError, DatabaseFileError) as exc:
        raise CliError(str(exc)) from None
    finally:
        lock.close()
    return EXIT_OK


def _herb_key(name: str, keys: list[str]) -> str:
    key = name.strip().lower().replace(" ", "_").replace("-", "_")
    if key not in keys:
        raise CliError(f"unknown herb {name!r}; the simulated cell has {', '.join(keys)}", EXIT_USAGE)
    return key


def calibration_records(herb: str, experiment: dict) -> list[dict]:
    """One record per method, with ClawCalibration's fields (the database the fits came from as
    widths_mm/grams) plus `results`: the method's retrieval grasps [width, grams, target]."""
    database = experiment["database"]
    out = []
    for method in ("interpolation", "least_squares", "refinement", "ours"):
        model = experiment[method]
        params = model.params()
        results = experiment.get(f"{method}.results", [])
        out.append({
            "herb": herb, "method": method,
            "coefficients": [params["a"], params["b"]] if "a" in params else [],
            "r_squared": model.r2, "samples": len(database),
            "widths_mm": [s.width_mm for s in database], "grams": [s.grams for s in database],
            "params_json": json.dumps(model.to_dict()),
            "results": [[s.width_mm, s.grams, s.target_g] for s in results],
        })
    return out


def cmd_calibrate(args) -> int:
    from dispense_tools.sim_claw_cell import PAPER_METHODS, PAPER_TABLE3, table3
    from sim_hardware.herbs import YI_GUAN_JIAN

    keys = [k for k, _, _ in YI_GUAN_JIAN]
    herbs = keys if args.all else [_herb_key(args.herb, keys)]
    print(f"herb paper §3.1 grasp-volume experiment on the simulated claw cell (seed {args.seed}): "
          f"{', '.join(herbs)}", flush=True)
    wall0 = time.monotonic()
    experiments = table3(args.seed, herbs)
    wall_s = time.monotonic() - wall0
    methods = (*PAPER_METHODS, "ours")
    rows, ours = [], {m: [] for m in methods}
    for herb, exp in experiments.items():
        paper = dict(zip(PAPER_METHODS, PAPER_TABLE3[keys.index(herb)]))
        row = [herb]
        for m in methods:
            ours[m].append(exp[m].r2)
            row.append(f"{exp[m].r2:.4f}" + (f" ({paper[m]:.4f})" if m in paper else ""))
        rows.append(row)
    if len(experiments) > 1:
        paper_means = {m: sum(r[i] for r in PAPER_TABLE3) / len(PAPER_TABLE3) for i, m in enumerate(PAPER_METHODS)}
        rows.append(["mean"] + [f"{sum(ours[m]) / len(ours[m]):.4f}"
                                + (f" ({paper_means[m]:.4f})" if m in paper_means else "") for m in methods])
    print("R² of the retrieval results, ours (herb paper Table 3 in brackets; the paper's means are "
          "over all six herbs)")
    print("\n".join(table(["herb", "1 interpolation", "2 least squares", "3 refinement", "ours (adaptive)"], rows)))
    grasps = sum(len(exp["truths"]) for exp in experiments.values())
    print(f"{grasps} simulated grasps; wall time {wall_s:.1f} s")
    if args.json:
        records = [r for herb, exp in experiments.items() for r in calibration_records(herb, exp)]
        Path(args.json).write_text(json.dumps(records, indent=1) + "\n")
        print(f"wrote {args.json} (for `dispense report BAG -o OUT.html --calibration {args.json}`)")
    return EXIT_OK


def cmd_record(args) -> int:
    from dispense_tools import recorder

    if Path(args.output).exists():
        raise CliError(f"{args.output} already exists; a bag is never written into an existing folder")
    return recorder.main(["dispense record", "-o", args.output, *(["--topics", *args.topics] if args.topics else [])])


def _check_bag(path: str) -> None:
    from dispense_tools.bag import readable_bag

    try:
        readable_bag(path)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def cmd_play(args) -> int:
    from dispense_tools import player

    if args.rate <= 0:
        raise CliError("--rate must be positive", EXIT_USAGE)
    _check_bag(args.bag)
    return player.main(["dispense play", args.bag, "--rate", str(args.rate)])


def cmd_report(args) -> int:
    from dispense_tools.report import make_report

    _check_bag(args.bag)
    try:
        pngs = make_report(args.bag, args.output, args.calibration)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"{exc.filename or args.output}: {exc.strerror}") from None
    print(f"wrote {args.output} and {len(pngs)} plot(s) in {Path(args.output).stem}_files/")
    return EXIT_OK


# ---------------------------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dispense", description="Operate the dispensing cell: submit and watch prescriptions, "
        "stock, claw calibration, bags and reports.", epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, func, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text, epilog=EXIT_CODES,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p.set_defaults(func=func)
        if name not in OFFLINE_COMMANDS:
            p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S,
                           help=f"seconds to wait for the master or a device (default {DEFAULT_TIMEOUT_S:g})")
        return p

    p = command("submit", cmd_submit, "publish a prescription YAML file on /prescriptions")
    p.add_argument("file", help="prescription YAML (the fields of dispense_msgs/msg/Prescription)")
    p.add_argument("--sign", metavar="KEY", help="sign with this Ed25519 private key (PEM, mode 0600)")
    p.add_argument("--signer", metavar="ID", help="signer id of the key, as the cell's trusted keys name it")
    p.add_argument("--watch", action="store_true", help="show progress until DONE, REJECTED or FAILED")

    p = command("watch", cmd_watch, "live progress of prescriptions, devices and dose records")
    p.add_argument("prescription_id", nargs="?", help="only this prescription; exit when it ends")

    p = command("inventory", cmd_inventory, "stock of every container (low stock marked)")
    p.add_argument("medicine", nargs="?", default="", help="only containers of this medicine (name or code)")

    p = command("refill", cmd_refill, "record a refill of a container")
    p.add_argument("container", help="e.g. shelf_1/slot_3 or drawer_2")
    p.add_argument("grams", type=float)
    p.add_argument("--lot", required=True, help="stock lot poured in")
    p.add_argument("--expires", required=True, metavar="YYYY-MM-DD", help="the lot's expiry date, from its label")
    p.add_argument("--emptied", action="store_true",
                   help="the container was emptied first (an expired or spoilt lot taken out): what it held "
                        "is written off")
    p.add_argument("--operator", required=True, help="operator id (the signer, with --sign)")
    p.add_argument("--medicine", metavar="CODE", help="medicine code; must match the container's")
    p.add_argument("--sign", metavar="KEY", help="sign the request with this private key")

    p = command("count-stock", cmd_count_stock, "record what a container really holds, as counted")
    p.add_argument("container", help="e.g. shelf_1/slot_3 or drawer_2")
    p.add_argument("grams", type=float, help="what it holds, weighed or judged (0 or more)")
    p.add_argument("--reason", required=True, help='why it was counted, e.g. "raked level after EMPTY"')
    p.add_argument("--operator", required=True, help="operator id (the signer, with --sign)")
    p.add_argument("--medicine", metavar="CODE", help="medicine code; must match the container's")
    p.add_argument("--sign", metavar="KEY", help="sign the request with this private key")

    p = command("exchange-bowl", cmd_exchange_bowl, "confirm that a finished prescription's bowl was taken "
                "off a powder cell's lift and a clean one put in its place, or its packets off a herb "
                "cell's turntable and empty ones put in their place")
    p.add_argument("cell", help="the cell, e.g. powder or herb")
    p.add_argument("prescription_id", help="whose bowl (packets) was taken away (as on its label)")
    p.add_argument("--operator", required=True, help="operator id (the signer, with --sign)")
    p.add_argument("--sign", metavar="KEY", help="sign the request with this private key")

    p = command("cancel", cmd_cancel, "stop a prescription: its doses not yet sent to a device are not "
                "dispensed, those a device has begun finish; it ends FAILED, code CANCELLED")
    p.add_argument("prescription_id")
    p.add_argument("--operator", required=True, help="operator id (the signer, with --sign)")
    p.add_argument("--reason", required=True, help="why; kept in every cancelled dose's record")
    p.add_argument("--sign", metavar="KEY", help="sign the request with this private key")

    p = command("trace-lot", cmd_trace_lot, "every dose weighed from a stock lot, with its prescription and "
                "patient (a supplier's recall)")
    p.add_argument("lot", help="the lot, as its refill named it")

    p = command("stock-card", cmd_stock_card, "a container's stock card: every dose, refill, discard and count "
                "of its book stock, with the stock after each")
    p.add_argument("container", help="e.g. shelf_1/slot_3 or drawer_2")
    p.add_argument("--last", type=_moves, default=0, metavar="N", help="only the latest N moves")

    p = command("show", cmd_show, "the ledger's account of one prescription: its state, every dose weighed for "
                "it, and where its bowl (packets) went")
    p.add_argument("prescription_id")

    p = command("check-scale", cmd_check_scale, "check a shelf's (or the claw cell's) load cell against a test "
                "weight put on its empty spoon (pan); exit 1 when it fails: the device is out of service until "
                "a check passes")
    p.add_argument("device", help="the device's namespace: shelf_1, ..., or claw_cell")
    p.add_argument("grams", type=float, help="the test weight's certified value")
    p.add_argument("--operator", required=True, help="operator id")
    p.add_argument("--adjust", action="store_true", help="set the load cell's span to the test weight first")
    p.add_argument("--sign", metavar="KEY", help="sign the request with this private key")

    p = command("reassign-container", cmd_reassign_container, "with the master stopped, record that containers "
                "now hold what their cell files say (another medicine, tag or capacity), or are gone from them")
    p.add_argument("containers", nargs="+", metavar="CONTAINER", help="e.g. shelf_1/slot_5")
    p.add_argument("--operator", required=True, help="who made the change")
    p.add_argument("--reason", required=True, help="why, for the record")
    p.add_argument("--state-dir", default="runs/state", help="the master's state_dir (default runs/state)")
    p.add_argument("--data-dir", help="the master's data_dir (default master_node/data)")

    p = command("calibrate", cmd_calibrate, "run the herb paper §3.1 claw calibration on the simulated "
                "claw cell and print every method's R² (Table 3)")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("herb", nargs="?", help="herb of the simulated cell, e.g. chinese_angelica")
    which.add_argument("--all", action="store_true", help="all six herbs of Yi Guan Jian")
    p.add_argument("--seed", type=int, default=1, help="simulation seed (default 1)")
    p.add_argument("--json", metavar="FILE", help="also write the fits and grasps for `dispense report`")

    p = command("record", cmd_record, "record the cell's topics to a bag (dispense_tools.recorder)")
    p.add_argument("-o", "--output", required=True, help="bag folder to create")
    p.add_argument("topics", nargs="*", help="topics or globs; default: the cell's topic set")

    p = command("play", cmd_play, "replay a bag (dispense_tools.player)")
    p.add_argument("bag")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor")

    p = command("report", cmd_report, "HTML report with plots from a bag")
    p.add_argument("bag")
    p.add_argument("-o", "--output", required=True, help="HTML file; plots go to <name>_files/")
    p.add_argument("--calibration", metavar="FILE", help="calibration JSON from `dispense calibrate --json`")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        code = _run(args)
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        # A teardown stuck in a call that keeps the GIL would hold close_all's own wait too;
        # faulthandler's watchdog needs no GIL: it prints every thread's stack and exits 1.
        faulthandler.dump_traceback_later(TEARDOWN_S + TEARDOWN_GRACE_S, exit=True, file=sys.__stderr__)
        try:
            torn_down = Session.close_all(TEARDOWN_S)
        finally:
            faulthandler.cancel_dump_traceback_later()
    if not torn_down:
        print(f"dispense: ROS did not shut down within {TEARDOWN_S:g} s; exiting without it", file=sys.stderr,
              flush=True)
        os._exit(code)  # a normal exit would wait for that teardown again
    return code


def _run(args) -> int:
    try:
        return args.func(args)
    except CliError as exc:
        print(f"dispense: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        print("dispense: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if os.environ.get("DISPENSE_DEBUG"):
            raise
        print(f"dispense: internal error: {type(exc).__name__}: {exc} (DISPENSE_DEBUG=1 shows the "
              "traceback)", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
