"""Lift node: brings the mixing bowl to a shelf when that shelf's spoon is full.

Action bring_bowl_to_shelf (goals served in arrival order; the lift holds at the shelf until
release_bowl), service release_bowl, latched topic bowl (what has been poured so far; a clean
bowl once the master's /bowl_exchanges says its prescription's bowl was taken away), axis
telemetry, status and diagnostics. Scheduling is lift_node.bowl (ROS-free). The shelves' own
platform state (<shelves_namespace>/shelf_N/platform, latched) tells it where their platforms are: it homes
only once every shelf's platform is seen in (a restarted lift does not know who held it), and a
shelf that keeps it past its hold is left only once that shelf's platform is seen in.
"""
import threading
import time

import rclpy
from rclpy.action import ActionServer, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from dispense_common import errors
from dispense_common.errors import DeviceError
from dispense_msgs.action import BringBowlToShelf
from dispense_msgs.msg import AxisState, BowlContents, BowlExchange
from dispense_msgs.srv import ReleaseBowl
from dispense_tools.device_node import LATCHED, TELEMETRY, DeviceNode
from dispense_tools.spin import spin_until_signal
from lift_node.bowl import LiftSchedule
from lift_node.driver import LiftDriver

Result = BringBowlToShelf.Result
# assumption: a live shelf's latched platform state arrives within a second of discovery; one
# not heard from in three is down, not slow.
LISTEN_S = 3.0


class LiftNode(DeviceNode):
    device_kind = "lift"

    def __init__(self, **kwargs):  # kwargs as rclpy.node.Node takes them, e.g. to compose nodes
        super().__init__("lift", **kwargs)
        self._declare("shelves", 2, "number of shelves the lift serves")
        self._declare("profile", "scurve", "lift motion profile: scurve or trapezoid")
        self._declare("telemetry_hz", 5.0, "axis telemetry to the host while it moves, Hz")
        self._declare("hold_timeout_s", 120.0, "longest hold at a shelf without release, wall seconds; "
                      "after it the lift leaves a shelf whose platform is seen retracted by its node, "
                      "still on the graph")
        self._declare("shelves_namespace", "", "namespace of the shelves' nodes (shelf_N beneath it); "
                      "empty: the one the lift's own namespace is in")
        self._declare("check_platforms", True, "home, and leave a shelf past its hold, only once the shelves' "
                      "platforms are seen retracted on their platform state; off only where a hardware "
                      "interlock keeps the lift from moving into a platform")
        self._declare("platform_wait_s", 60.0, "wait at activation for every shelf's platform to be seen "
                      "retracted before the lift reports (FAULT) why it does not home, wall seconds")
        self.schedule = LiftSchedule(self._may_leave, self.param("hold_timeout_s"))
        self._platforms: dict[int, AxisState] = {}  # shelf -> its platform's latest state
        self._kept_by: int | None = None  # a shelf past its hold whose platform is not seen in
        self._motion = threading.Lock()
        self._position_mm = 0.0
        group = ReentrantCallbackGroup()
        self._bowl_pub = self.create_publisher(BowlContents, "bowl", LATCHED)
        self._bowl_lock = threading.Lock()  # the goals', the release service's and the exchanges' threads
        self._bowl_file = self.contents_file(self.schedule.restore, "the bowl")
        self._publish_bowl()  # a bowl kept from before a restart is still on the lift
        self._axis_pub = self.create_publisher(AxisState, "axis", TELEMETRY)
        self.create_service(ReleaseBowl, "release_bowl", self._on_release, callback_group=group)
        self.create_subscription(BowlExchange, "/bowl_exchanges", self._on_exchange, LATCHED)
        self._group = group
        self._server = None
        shelves = self.param("shelves_namespace") or self.get_namespace().rsplit("/", 1)[0]
        self._shelf_topics = {n: f"{shelves.rstrip('/')}/shelf_{n}/platform" for n in range(1, self.param("shelves") + 1)}
        # Their own group: activation waits for them, in a callback of the default group.
        shelf_group = MutuallyExclusiveCallbackGroup()
        for shelf, topic in self._shelf_topics.items():
            self.create_subscription(AxisState, topic, lambda msg, shelf=shelf: self._on_shelf_platform(shelf, msg),
                                     LATCHED, callback_group=shelf_group)

    def make_driver(self, backend):
        return LiftDriver(backend)

    def activate_device(self):
        self._wait_platforms_in()
        self.driver.set_telemetry(self.param("telemetry_hz"), self.param("idle_telemetry_hz"))
        self.driver.home()
        # Served only while active (see the shelf weigher).
        self._server = ActionServer(
            self, BringBowlToShelf, "bring_bowl_to_shelf", execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=self.on_cancel_request,
            callback_group=self._group)

    def deactivate_device(self):
        if self._server is not None:
            self._server.destroy()
            self._server = None
        self.driver.set_telemetry(0)

    def on_telemetry(self, event):
        if event.name != "AX":
            return
        f = event.fields
        self._position_mm = float(f.get("mm", self._position_mm))
        msg = AxisState(axis="lift", steps=int(float(f.get("steps", 0))), position_mm=self._position_mm,
                        moving=f.get("moving") == "1", limit_active=f.get("lim") == "1",
                        homed=self.homed and f.get("homed") == "1")
        msg.header.stamp = self.get_clock().now().to_msg()
        self._axis_pub.publish(msg)

    def _on_shelf_platform(self, shelf: int, msg: AxisState):
        self._platforms[shelf] = msg
        if shelf == self._kept_by and self._platform_in(shelf):
            # The shelf that kept the lift is clear: the next shelf to ask gets the lift at once.
            with self._state_lock:
                self._kept_by = None
            self.clear_fault("kept", f"shelf {shelf}'s platform is seen retracted")

    def _platform_in(self, shelf: int) -> bool:
        """The shelf's platform is at rest on its retracted switch (the switch at 0 mm, not the
        extended one at the end of the stroke), as the shelf last reported, with its position
        known. A shelf that never reported is not known to be clear."""
        if not self.param("check_platforms"):
            return True
        msg = self._platforms.get(shelf)
        return msg is not None and msg.homed and not msg.moving and msg.limit_active and msg.position_mm < 50.0

    def _may_leave(self, holder: int) -> bool:
        """A shelf past its hold is left only once its platform is seen in, by a shelf node still
        on the graph: the last word of a node that has gone (killed, crashed) may
        predate an extend it had just commanded, which its controller finishes on its own."""
        return self._platform_in(holder) and (not self.param("check_platforms") or self._shelf_alive(holder))

    def _shelf_alive(self, shelf: int) -> bool:
        return self.count_publishers(self._shelf_topics[shelf]) > 0

    def _platform_seen(self, shelf: int) -> str:
        last = self._platforms.get(shelf)
        return f"{self._shelf_topics[shelf]}: " + ("nothing heard" if last is None else (
            f"last seen at {last.position_mm:.1f} mm, {'moving' if last.moving else 'at rest'}"
            f"{'' if last.homed else ', position not known'}"
            f"{'' if self._shelf_alive(shelf) else ', by a shelf node since gone from the graph'}"))

    def _wait_platforms_in(self):
        """Before homing: a lift that restarted does not know whether a shelf held it with its
        platform out over the bowl, so it waits until no shelf's platform is seen out and no
        shelf holds it (a shelf it stood at before a re-activation will pour and release it),
        saying so (FAULT) once that takes longer than platform_wait_s. A shelf that says nothing
        within LISTEN_S is not waited for: its node is down, and a cell with one shelf down still
        serves the others. A node stopping ends the wait."""
        start = time.monotonic()
        told = False
        while True:
            listening = time.monotonic() - start < LISTEN_S
            held = self.schedule.held_by
            out = [n for n in self._shelf_topics
                   if n == held or (not self._platform_in(n) and (n in self._platforms or listening))]
            if not out:
                break
            if not self.serving:
                raise DeviceError(errors.CANCELLED, "stopped while waiting for the shelves' platforms")
            if not told and time.monotonic() - start > self.param("platform_wait_s"):
                told = True
                self.raise_fault("platforms", errors.TIMEOUT, "the lift does not home while " + "; ".join(
                    f"shelf {n} holds it" if n == held else self._platform_seen(n) for n in out)
                    + ": it homes once every platform is seen retracted and the holder has released it "
                    f"(free it by hand: ros2 service call {self.get_namespace()}/release_bowl "
                    "dispense_msgs/srv/ReleaseBowl \"{shelf: N}\")")
            time.sleep(0.05)
        silent = [n for n in self._shelf_topics if n not in self._platforms]
        if silent and self.param("check_platforms"):
            self.get_logger().warning("homing with no word from " + ", ".join(self._shelf_topics[n] for n in silent))
        self.clear_fault("platforms", "no platform is seen out and no shelf holds the lift: it homes")

    def _kept(self, holder: int):
        """Called by the schedule, with its lock held, when a hold past its time keeps the lift."""
        with self._state_lock:
            if self._kept_by == holder:
                return
            self._kept_by = holder
        self.raise_fault("kept", errors.TIMEOUT, (
            f"shelf {holder} has kept the lift over {self.param('hold_timeout_s'):.0f} s without releasing "
            f"it, and its platform is not known to be retracted ({self._platform_seen(holder)}): the lift "
            f"stays, so as not to drive the bowl into it. Retract the platform (restart or home shelf "
            f"{holder}), or, once it is clear, free the lift: ros2 service call {self.get_namespace()}"
            f"/release_bowl dispense_msgs/srv/ReleaseBowl \"{{shelf: {holder}}}\""))

    def _unkept(self):
        with self._state_lock:
            if self._kept_by is None or self.schedule.held_by == self._kept_by:
                return
            holder, self._kept_by = self._kept_by, None
        self.clear_fault("kept", f"shelf {holder} no longer keeps the lift")

    def diagnostic_values(self):
        held = self.schedule.held_by
        return {"held by shelf": str(held) if held is not None else "none",
                "waiting": str(self.schedule.queue_length()),
                "bowl": self.schedule.bowl.bowl_id if self.schedule.bowl else "none"}

    def _on_goal(self, goal):
        if not self.serving or not 1 <= goal.shelf <= self.param("shelves"):
            self.get_logger().warning(f"refusing bowl request for shelf {goal.shelf}")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _execute(self, goal_handle):
        with self.cancel_flag(goal_handle) as cancel:
            return self.end_goal(goal_handle, self._bring(goal_handle, cancel))

    def _bring(self, goal_handle, cancel) -> Result:
        goal = goal_handle.request
        ahead = self.schedule.wait_turn(goal.shelf, goal.prescription_id, cancelled=cancel.is_set,
                                        blocked=self._kept)
        self._unkept()
        if ahead < 0:
            return Result(error_code=Result.CANCELLED, error_msg="cancelled while waiting")
        goal_handle.publish_feedback(BringBowlToShelf.Feedback(
            position_mm=self._position_mm, queue_position=ahead))
        self._publish_bowl()
        try:
            with self._motion:
                self.set_busy(True)
                moved = self._move(goal.shelf)
        except Exception as exc:  # a DeviceError, or the driver gone with the node stopping
            # The lift is this shelf's from its turn on: a move that failed must free it.
            self.schedule.abandon(goal.shelf)
            code = exc.code if isinstance(exc, DeviceError) and exc.code < 50 else Result.DEVICE_FAULT
            return Result(error_code=code, error_msg=f"lift to shelf {goal.shelf}: {exc}")
        finally:
            self.set_busy(False)
        self.schedule.arrived(goal.shelf)
        if self.schedule.held_by != goal.shelf:  # freed by hand meanwhile: another shelf's move may follow
            return Result(error_code=Result.DEVICE_FAULT, position_mm=moved.mm,
                          error_msg=f"the lift reached shelf {goal.shelf}, which no longer holds it: do not pour")
        if cancel.is_set():  # the shelf gave up waiting: it will not pour
            self.schedule.abandon(goal.shelf)
            return Result(error_code=Result.CANCELLED, error_msg=f"cancelled; the lift is at shelf {goal.shelf}",
                          position_mm=moved.mm)
        return Result(error_code=Result.NONE, position_mm=moved.mm)

    def _move(self, shelf: int):
        """Move to a shelf; a stall, or a lift that lost its home in an earlier one, homes and
        tries once more (powder paper Fig. 24, as the shelf guide does). Shelves are numbered
        from 1 (lowest), the controller's switches from 0. A cancel lets the move end: an ESTOP
        would lose the lift's position."""
        try:
            return self.driver.move_to_shelf(shelf - 1, self.param("profile"))
        except DeviceError as exc:
            if exc.code not in (errors.STALL, errors.NOT_HOMED):
                raise
            self.get_logger().warning(f"lift to shelf {shelf}: {exc}; homing and trying once more")
        self.homed = False  # until the lift is where it says again: the status says so meanwhile
        self.driver.home()
        moved = self.driver.move_to_shelf(shelf - 1, self.param("profile"))
        self.homed = True
        return moved

    def _on_release(self, request, response):
        response.success = self.schedule.release(request.shelf, request.dose_id, request.medicine,
                                                 request.grams)
        response.message = "released" if response.success else f"the lift is not held by shelf {request.shelf}"
        self._unkept()
        self._publish_bowl()
        return response

    def _on_exchange(self, msg):
        if self.schedule.exchanged(msg.prescription_id):
            self.get_logger().info(f"bowl of {msg.prescription_id} taken off by {msg.operator_id}: a clean bowl")
            self._publish_bowl()

    def _publish_bowl(self):
        """Keep the bowl in the state file, then show it."""
        with self._bowl_lock:
            state = self.schedule.state()
            self.keep_contents(self._bowl_file, state, "the bowl")
            bowl = state["bowl"]
            if bowl is None:
                return
            msg = BowlContents(bowl_id=bowl["bowl_id"], prescription_id=bowl["prescription_id"],
                               dose_ids=bowl["dose_ids"], medicines=bowl["medicines"],
                               grams=[float(g) for g in bowl["grams"]], total_g=float(sum(bowl["grams"])))
            msg.stamp = self.get_clock().now().to_msg()
            self._bowl_pub.publish(msg)


def main(args=None):
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)  # see spin_until_signal
    node = None
    try:
        node = LiftNode()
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
