"""Shelf weigher node: one per shelf (namespace /shelf_N), a lifecycle node over the weighing
controller's driver, serving the action dispense_from_gallipot.

One goal is one spoonful: move the guide to the gallipot (limit switch and step count must
agree, powder paper Fig. 24), read the gallipot's identity tag, extend the platform, discharge
into the spoon until the target, retract, return to the lift position, wait for the bowl, pour.
The sequence itself is shelf_weigher_node.sequence (ROS-free); this file adapts it to ROS.

Service check_scale: the spoon's load cell against a test weight between doses
(dispense_tools.scale_service). A failed check takes the shelf out of service until one passes.
"""
import threading
import time

import rclpy
from action_msgs.msg import GoalStatus
from rclpy.action import ActionServer, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from dispense_common import errors
from dispense_msgs.action import BringBowlToShelf, DispenseFromGallipot
from dispense_msgs.msg import AxisState, WeightReading
from dispense_msgs.srv import ReleaseBowl
from dispense_tools.action_client import ActionClient
from dispense_tools.device_node import LATCHED, TELEMETRY, DeviceNode
from dispense_tools.scale_service import ScaleChecks
from dispense_tools.spin import spin_until_signal
from shelf_weigher_node.driver import ShelfWeigherDriver, weight_sample
from shelf_weigher_node.learner_file import LearnerFile
from shelf_weigher_node.sequence import (DEVICE_FAULT, LOAD_CELL_RESOLUTION_G, DispenseOutcome, DispenseRequest,
                                         DispenseSequence, SequenceError)
from shelf_weigher_node.spoon import SpoonWatch

Goal = DispenseFromGallipot.Goal
Result = DispenseFromGallipot.Result
Feedback = DispenseFromGallipot.Feedback
LIFT_SERVER_WAIT_S = 10.0  # wall seconds for the lift's action server to appear


class ShelfWeigherNode(DeviceNode):
    device_kind = "shelf weigher"

    def __init__(self, **kwargs):  # kwargs as rclpy.node.Node takes them, e.g. to compose nodes
        super().__init__("shelf_weigher", **kwargs)
        self._declare("shelf", 1, "shelf number (1 = lowest)")
        self._declare("slots", 5, "gallipots on this shelf")
        self._declare("controller", "ours", "discharge controller: ours (coarse/fine) or paper (constant speed)")
        self._declare("profile", "scurve", "guide motion profile: scurve or trapezoid")
        self._declare("sample_rate_sps", 80, "HX711 samples per second: 10 or 80")
        self._declare("telemetry_hz", 10.0, "weight and axis telemetry to the host while it works, Hz")
        self._declare("lift_namespace", "/lift", "namespace of the lift node")
        self._declare("lift_timeout_s", 300.0, "longest wait for the bowl, wall seconds")
        self._declare("load_cell_capacity_g", 1000.0, "the spoon's load cell capacity (powder paper §2.2.2: up "
                      "to 1 kg): a scale check takes test weights of 5-100 % of it")
        self._declare("load_cell_resolution_g", LOAD_CELL_RESOLUTION_G, "the load cell's display step (powder "
                      "paper §2.2.2: 0.01 g), the finest tolerance of a scale check or a dose")
        self.open_journal()
        # Beside the journal and named as it is: what this shelf has learned of its powders.
        self._learner_file = LearnerFile(self.journal.path.with_suffix(".learner.json"), self.get_logger())
        self.watch_stock(self.get_namespace().strip("/") + "/")  # its gallipots: "[cell/]shelf_N/slot_K"

        group = ReentrantCallbackGroup()
        self._weight_pub = self.create_publisher(WeightReading, "weight", TELEMETRY)
        self._axis_pub = self.create_publisher(AxisState, "axis", TELEMETRY)
        # The platform's state for the lift (lift_node), latched and only when it changes: the
        # axis telemetry comes at 1 Hz of controller time even at rest, 60 a wall second at rate 60.
        self._platform_pub = self.create_publisher(AxisState, "platform", LATCHED)
        self._platform_key = None
        lift = self._param_str("lift_namespace")
        self._lift = ActionClient(self, BringBowlToShelf, f"{lift}/bring_bowl_to_shelf", callback_group=group)
        self._release = self.create_client(ReleaseBowl, f"{lift}/release_bowl", callback_group=group)
        self._busy = threading.Lock()
        self._spoon = SpoonWatch()
        # Its zero is the spoon watch's empty reading: the drift since the last dose's tare is followed.
        self.scale = ScaleChecks(self, self._busy, lambda: self.driver.weigh().grams - self._spoon.zero_g,
                                 lambda g: self.driver.span(g + self._spoon.zero_g), f"shelf {self.param('shelf')}",
                                 group)
        self._group = group
        # Outlives a re-activation (a new sequence): a dose id sent again is answered with its
        # outcome; after a restart of the process the journal answers instead.
        self._finished: dict[str, DispenseOutcome] = {}
        self.sequence = None
        self._server = None

    def _param_str(self, name):
        return str(self.param(name))

    # -- DeviceNode ---------------------------------------------------------------------
    def make_driver(self, backend):
        return ShelfWeigherDriver(backend)

    def activate_device(self):
        self.sequence = DispenseSequence(self.driver, shelf=self.param("shelf"), slots=self.param("slots"),
                                         bring_bowl=self._bring_bowl, release_bowl=self._release_bowl,
                                         learner_file=self._learner_file, log=self.get_logger(),
                                         journal=self.journal, spoon=self._spoon, finished=self._finished,
                                         resolution_g=self.param("load_cell_resolution_g"))
        # First: it stops a controller left busy by a node that died (RATE would be refused).
        self.sequence.home()
        self.clear_fault("platform", f"shelf {self.param('shelf')}: homed again, its platform in")
        self.scale.judge_last()
        self.driver.set_rates(sps=self.param("sample_rate_sps"), telemetry_hz=self.param("telemetry_hz"),
                              idle_telemetry_hz=self.param("idle_telemetry_hz"))
        # The action exists only while the shelf is active, so a client waiting for the
        # server never sends a goal to a shelf that cannot serve it.
        self._server = ActionServer(
            self, DispenseFromGallipot, "dispense_from_gallipot",
            execute_callback=self._execute, goal_callback=self._on_goal,
            cancel_callback=self.on_cancel_request, callback_group=self._group)

    def deactivate_device(self):
        if self._server is not None:
            self._server.destroy()
            self._server = None
        self.driver.set_rates(telemetry_hz=0)

    def on_telemetry(self, event):
        stamp = self.get_clock().now().to_msg()
        if event.name == "W":
            sample = weight_sample(event)
            self._watch_spoon(sample)
            msg = WeightReading(grams=sample.grams, raw_counts=int(sample.counts), stable=sample.stable)
            msg.header.stamp = stamp
            msg.header.frame_id = f"shelf_{self.param('shelf')}_spoon"
            self._weight_pub.publish(msg)
        elif event.name == "AX":
            f = event.fields
            msg = AxisState(axis=f.get("axis", ""), steps=int(float(f.get("steps", 0))),
                            position_mm=float(f.get("mm", 0.0)), moving=f.get("moving") == "1",
                            limit_active=f.get("lim") == "1", homed=self.homed and f.get("homed") == "1")
            msg.header.stamp = stamp
            self._axis_pub.publish(msg)
            if msg.axis == "platform":
                key = (msg.moving, msg.limit_active, msg.homed, int(msg.position_mm // 10))
                if key != self._platform_key:
                    self._platform_key = key
                    self._platform_pub.publish(msg)
        elif event.kind == "event":
            self.get_logger().info(f"controller event {event.name}: {event.fields}")

    def _watch_spoon(self, sample):
        turned = self._spoon.push(sample.t, sample.grams, sample.stable, idle=not self._busy.locked())
        shelf = self.param("shelf")
        if turned:
            self.raise_fault("spoon", DEVICE_FAULT,
                             f"shelf {shelf}: the spoon reads {sample.grams - self._spoon.zero_g:+.2f} g "
                             "between doses (powder left in it, a test weight on it, or load-cell drift): empty it "
                             "by hand and check the load cell; the shelf serves again once the spoon reads empty")
        elif turned is False:
            self.clear_fault("spoon", f"shelf {shelf}: the spoon reads empty again")

    def diagnostic_values(self):
        values = {"shelf": str(self.param("shelf")), "controller": self._param_str("controller")}
        values.update(self.scale.diagnostic_values())
        if self.sequence is not None:
            values["last dose"] = self.sequence.last_summary
            values["weight stable"] = str(self.sequence.weight_stable)
        return values

    # -- lift coordination (called from the sequence, in the action's thread) -----------
    def _bring_bowl(self, dose_id: str, prescription_id: str, cancel: threading.Event) -> None:
        if not wait_for(self._lift.server_is_ready, LIFT_SERVER_WAIT_S, cancel):
            if cancel.is_set():
                raise SequenceError(Result.CANCELLED, "cancelled while waiting for the lift")
            raise SequenceError(Result.LIFT_UNAVAILABLE, "lift action server not available")
        goal = BringBowlToShelf.Goal(shelf=self.param("shelf"), prescription_id=prescription_id,
                                     dose_id=dose_id)
        sent = self._lift.send_goal_async(goal)
        deadline = time.monotonic() + self.param("lift_timeout_s")  # for the answer and the arrival together
        handle = _wait(sent, self.param("lift_timeout_s"), cancel)
        if handle is None:
            # Given up before the lift answered: the goal may still reach it, and would bring
            # the lift here to hold for a shelf that will not pour. Take it back when it does.
            sent.add_done_callback(lambda future: self._take_back(future, dose_id))
        if handle is not None and handle.accepted:
            wrapped = _wait(handle.get_result_async(), max(0.0, deadline - time.monotonic()), cancel)
            if wrapped is None:
                handle.cancel_goal_async()
            if wrapped is None or cancel.is_set():
                # The lift may have arrived as the wait ended or the cancel came (too late to cancel
                # its goal): it would hold here until its hold timeout, keeping the bowl from every
                # other shelf.
                self._release_bowl(dose_id, "", 0.0)
        if cancel.is_set():
            raise SequenceError(Result.CANCELLED, "cancelled while waiting for the lift")
        if handle is None or not handle.accepted:
            raise SequenceError(Result.LIFT_UNAVAILABLE, "lift refused to bring the bowl")
        if wrapped is None:
            raise SequenceError(Result.LIFT_UNAVAILABLE, "lift did not arrive in time")
        if wrapped.status != GoalStatus.STATUS_SUCCEEDED or wrapped.result.error_code:
            raise SequenceError(Result.LIFT_UNAVAILABLE,
                                f"lift failed: {wrapped.result.error_msg or 'no reason given'}")

    def _take_back(self, sent, dose_id: str) -> None:
        handle = sent.result()
        if handle.accepted:
            handle.cancel_goal_async()
            self._release.call_async(self._release_request(dose_id, "", 0.0))

    def _release_request(self, dose_id: str, medicine: str, grams: float) -> ReleaseBowl.Request:
        return ReleaseBowl.Request(shelf=self.param("shelf"), dose_id=dose_id, medicine=medicine, grams=grams)

    def _release_bowl(self, dose_id: str, medicine: str, grams: float) -> bool | None:
        """Whether the lift took the release (None: it did not answer)."""
        if self._release.wait_for_service(timeout_sec=10.0):
            response = _wait(self._release.call_async(self._release_request(dose_id, medicine, grams)), 30.0, None)
            return None if response is None else response.success
        self.get_logger().error("lift release service not available; the lift will time out")
        return None

    # -- action -------------------------------------------------------------------------
    def _on_goal(self, goal: Goal):
        if self.sequence is None or not self.serving:
            self.get_logger().warning(f"refusing {goal.dose_id}: shelf not active")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _execute(self, goal_handle):
        with self.cancel_flag(goal_handle) as cancel:
            return self._dispense(goal_handle, cancel)

    def _dispense(self, goal_handle, cancel: threading.Event):
        goal = goal_handle.request
        request = DispenseRequest(
            dose_id=goal.dose_id, prescription_id=goal.prescription_id, medicine=goal.medicine,
            medicine_code=goal.medicine_code, slot=goal.slot, expected_tag=goal.expected_tag,
            target_g=goal.target_g, tolerance_g=goal.tolerance_g,
            controller=goal.controller or self._param_str("controller"),
            profile=goal.profile or self._param_str("profile"))

        def feedback(phase: int, name: str, grams: float):
            goal_handle.publish_feedback(Feedback(phase=phase, phase_name=name, grams=grams,
                                                  target_g=goal.target_g))

        with self._busy:  # one spoon, one goal at a time; later goals wait their turn
            self.set_busy(True)
            try:
                # A dose begun already is answered with its outcome even while the shelf is out of
                # service: refused, a dose that reached the bowl would be recorded as not dispensed.
                outcome = (self.sequence.answered_before(request) or self._refusal()
                           or self.sequence.run(request, feedback, cancel))
            finally:
                self.set_busy(False)
            if not outcome.platform_in:
                # Out of service until homed again (_refusal); its platform state says "not homed"
                # meanwhile, which keeps the lift from leaving (lift_node).
                self.homed = False
                self.raise_fault("platform", DEVICE_FAULT, outcome.error_msg)
        result = Result(error_code=outcome.error_code, error_msg=outcome.error_msg,
                        measured_g=outcome.measured_g, discharge_time_s=outcome.discharge_time_s,
                        fine_from_s=outcome.fine_from_s,
                        device_time_s=outcome.device_time_s, container_tag=outcome.container_tag,
                        overshoot_recorded=outcome.overshoot, retries=outcome.retries)
        return self.end_goal(goal_handle, result)

    def _refusal(self) -> DispenseOutcome | None:
        """Why no dose may start now, None when one may: the master sends a shelf out of service
        nothing, but a goal sent to it by hand is refused here."""
        platform = self.fault_text("platform")
        if platform:
            # The sequence would home the mechanism, which a person was told to free by hand.
            return DispenseOutcome(DEVICE_FAULT, f"not dispensed, the platform fault of shelf "
                                                 f"{self.param('shelf')} stands: {platform}")
        refused = self.scale.refusal()
        return DispenseOutcome(errors.LOADCELL_FAULT, refused) if refused else None


def wait_for(ready, timeout_s: float, cancel: threading.Event | None) -> bool:
    """Poll ready() in this (action) thread until it holds (True), or timeout_s wall seconds pass
    or cancel is set (False)."""
    deadline = time.monotonic() + timeout_s
    while not ready():
        if time.monotonic() > deadline or (cancel is not None and cancel.is_set()):
            return False
        time.sleep(0.05)
    return True


def _wait(future, timeout_s: float, cancel: threading.Event | None):
    """Block this (action) thread until a future completes; None on timeout or cancel."""
    return future.result() if wait_for(future.done, timeout_s, cancel) else None


def main(args=None):
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)  # see spin_until_signal
    node = None
    try:
        node = ShelfWeigherNode()
        executor = MultiThreadedExecutor(num_threads=8)
        executor.add_node(node)
        spin_until_signal(executor, node.stop_goals)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
