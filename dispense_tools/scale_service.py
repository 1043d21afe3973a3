"""A device node's check_scale service (dispense_msgs/srv/CheckScale): its load cell against a
test weight between goals (dispense_common.scale_check), kept beside its dose journal. A failed
check is a fault of the device, which serves again once a check passes; a restarted node whose
last check on record failed stays out of service. So does a device whose scheduled check
(`scale_check_interval_h`) has fallen due, or that has none on record.

An adjustment sets the span that every later dose is weighed by, so with authentication on a
request must be signed by a trusted operator key, name this device and use a fresh request id,
as the master's operator requests do."""
import threading
import time
from typing import Callable

from dispense_common import errors, scale_check
from dispense_common.errors import DeviceError
from dispense_common.signing import AuthError, Verifier
from dispense_common.times import minute
from dispense_msgs.srv import CheckScale

# How often, wall seconds, a device asks whether its scheduled check has fallen due: a minute
# late on a schedule of hours is nothing, and the question costs two floats compared.
DUE_CHECK_PERIOD_S = 60.0


class ScaleChecks:
    """`weigh()` is the settled reading of the load cell, tared empty; `span(g)` sets its span so
    that the load on it reads g; `busy` is the lock the node holds while it dispenses; `label`
    names the device in messages ("shelf 1"). The node declares load_cell_capacity_g and
    load_cell_resolution_g."""

    def __init__(self, node, busy: threading.Lock, weigh: Callable[[], float], span: Callable[[float], None],
                 label: str, callback_group=None):
        self.node, self.busy, self.weigh, self.span, self.label = node, busy, weigh, span, label
        self.log = scale_check.CheckLog(node.journal.path.with_suffix(".scale_checks.jsonl"))
        self.last = self.log.last()
        node._declare("require_signatures", True, "scale checks must be signed by a trusted operator key "
                                                  "(off on the simulated example cell)")
        node._declare("trusted_keys", "config/keys/trusted", "directory of the operators' public keys, read "
                                                             "at each scale check")
        node._declare("scale_check_interval_h", 24.0, "a passing scale check is due this often, hours of wall "
                      "time: a device without one that recent (or with none on record) is out of service "
                      "until a check passes; 0: no schedule (the simulated example cell)")
        node.create_service(CheckScale, "check_scale", self._check, callback_group=callback_group)
        node.create_timer(DUE_CHECK_PERIOD_S, self._judge_due, callback_group=callback_group)

    def judge_last(self) -> None:
        """At activation: out of service if the last check on record failed, or a check is due."""
        if self.last is not None:
            self._judge(self.last)
        self._judge_due()

    def _judge_due(self) -> None:
        reason = scale_check.due(self.last, self.node.param("scale_check_interval_h"), time.time())
        if reason and self.node.driver is not None:
            device = self.node.get_namespace().strip("/")
            self.node.raise_fault("scale", errors.LOADCELL_FAULT, (
                f"{self.label}: {reason}: check it with a test weight (dispense check-scale {device} GRAMS "
                "--operator ID); it serves again once a check passes"))

    def refusal(self) -> str:
        """Why no dose may be weighed now, "" when one may: the master sends a device out of
        service nothing, but a goal sent to it by hand is refused here too."""
        text = self.node.fault_text("scale")
        return f"not dispensed: {text}" if text else ""

    def diagnostic_values(self) -> dict[str, str]:
        interval_h = self.node.param("scale_check_interval_h")
        if self.last is None:
            last, due = "none on record", "now" if interval_h > 0 else "no schedule"
        else:
            last = minute(self.last.time) + " " + self.last.text()
            due = ("no schedule" if interval_h <= 0 else "now, after the failed check" if not self.last.passed
                   else minute(self.last.time + interval_h * 3600.0))
        return {"last scale check": last, "next scale check due": due}

    def _check(self, request, response):
        if self.node.driver is None or not self.busy.acquire(blocking=False):
            response.success, response.message = False, (
                f"{self.label}: not configured, or dispensing: check the scale between goals")
            return response
        try:
            self._authenticate(request)
            check = scale_check.run(self.weigh, self.span, request.reference_g, request.adjust,
                                    self.node.param("load_cell_capacity_g"), self.node.param("load_cell_resolution_g"),
                                    request.operator_id, request_id=request.request_id)
        except (DeviceError, ValueError) as exc:
            response.success, response.message = False, f"{self.label}: no scale check: {exc}"
            return response
        finally:
            self.busy.release()
        self.log.add(check)
        self.last = check
        response.success, response.reading_g, response.tolerance_g = check.passed, check.reading_g, check.tolerance_g
        response.message = self._judge(check)
        self.node.get_logger().info(response.message)
        return response

    def _authenticate(self, request) -> None:
        """Raises ValueError naming why the request may not be acted on."""
        if request.device.rstrip("/") != self.node.get_namespace().rstrip("/"):
            raise ValueError(f"the request is for {request.device or 'no device'!r}, not {self.node.get_namespace()}")
        if self.node.param("require_signatures"):
            try:
                Verifier.from_path(self.node.param("trusted_keys"), seen=self.log.knows_request).verify(
                    request, "check_scale")
            except AuthError as exc:
                raise ValueError(f"authentication failed: {exc.reason}") from None
        elif request.request_id and self.log.knows_request(request.request_id):
            raise ValueError(f"request_id {request.request_id!r} already used")

    def _judge(self, check: scale_check.ScaleCheck) -> str:
        text = f"{self.label}: {check.text()} (by {check.operator_id})"
        if check.passed:
            self.node.clear_fault("scale", text)
        else:
            self.node.raise_fault("scale", errors.LOADCELL_FAULT, (
                f"{text}: the load cell is out of tolerance; adjust it with the test weight (dispense check-scale "
                "... --adjust) or have it serviced; it serves again once a check passes"))
        return text
