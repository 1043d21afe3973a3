"""What every device node of the cell shares: a lifecycle node over a driver backend.

The backend is serial (a real controller, or the simulated firmware on a pseudo-terminal) or
simulated in process, chosen by the `driver` parameter; the subclass only ever sees the typed
driver it builds from the backend, so it cannot tell which it got (as ros2_control's hardware
interfaces do for real and mock hardware).

Lifecycle: the port is opened and the controller identified in on_configure, the device is
homed and its telemetry switched on in on_activate, telemetry is switched off in
on_deactivate, and the port is released in on_cleanup / on_shutdown. With `autostart` (the
default of the example cell) the node walks itself to active, like Nav2's lifecycle manager
would.

Status (latched) and diagnostics (1 Hz) are published in every state, so an operator sees an
unconfigured or faulted device too.
"""
import contextlib
import pathlib
import threading
import time
from typing import Callable

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.action import CancelResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from dispense_common import errors
from dispense_common.device import make_backend
from dispense_common.errors import DeviceError
from dispense_common.journal import DoseJournal
from dispense_common.state_file import StateFile
from dispense_msgs.msg import DeviceStatus, Inventory
from dispense_tools import diagnostics
from dispense_tools.clock_thread import ClockThread

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TELEMETRY = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)
# How long a node that stops serving waits, by default, for its goals to make the mechanism safe:
# a shelf stopped mid-dose homes the guide (the stop lost its position) and brings it back to the
# lift, 27 s at the powder paper's speeds (sim_cell.yaml). The master waits longer for the answer
# (its stop_timeout_s, 70 s), the launcher longer still before it kills a node
# (dispense_tools/launcher.py, NODE_STOP_GRACE_S).
STOP_TIMEOUT_S = 60.0
RESULT_SEND_S = 0.2  # wall seconds for the executor to send the results of goals just stopped


class DeviceNode(LifecycleNode):
    """Base of the shelf weigher, lift and claw cell nodes. Subclasses implement make_driver,
    activate_device and, optionally, on_telemetry and diagnostic_values."""

    device_kind = "device"

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, **kwargs)
        self._declare("driver", "serial", "serial: a controller on `port`; sim: in-process firmware")
        self._declare("port", "/dev/ttyACM0", "serial port of the controller")
        self._declare("baud", 115200, "serial baud rate")
        self._declare("sim_config", "", "sim driver: cell simulation file")
        self._declare("sim_device", "", "sim driver: device name in the simulation file")
        self._declare("sim_seed", 1, "sim driver: seed of the simulated firmware")
        self._declare("sim_rate", 0.0, "sim driver: simulated seconds per wall second (0: as fast as possible)")
        self._declare("autostart", True, "configure and activate at start-up")
        self._declare("hardware_id", "", "hardware id in diagnostics; empty: the node's name")
        self._declare("diagnostics_period_s", diagnostics.PERIOD_S, "period of /diagnostics, wall seconds")
        # At rest the telemetry only repeats itself; at 60 x simulated time it was most of an
        # idle cell's CPU (docs/performance.md).
        self._declare("stop_timeout_s", STOP_TIMEOUT_S, "wall seconds a stopping node (deactivated, shut "
                      "down, given a stop signal) waits for its goal in progress to make the mechanism "
                      "safe and answer")
        self._declare("idle_telemetry_hz", 1.0, "telemetry while the mechanism rests, Hz of "
                                                "controller time (at most telemetry_hz)")

        self.backend = None
        self.driver = None
        self.journal: DoseJournal | None = None
        self._stock_prefix: str | None = None
        self._stock_low: list[str] = []
        self.identity: dict = {}
        self.homed = False
        self.state = DeviceStatus.UNCONFIGURED
        self.last_error = ""
        self.last_error_code = 0
        self._activation_fault = False  # FAULT because the last activation failed
        self._faults: dict[str, tuple[int, str]] = {}  # reason -> (code, text) of what raise_fault raised
        self.serving = False  # active and taking goals; False from the moment it begins to stop
        self._lock = threading.Lock()
        # state and last error change from action threads and from the driver's reader thread
        # (a shelf's spoon watch); each change and the status it publishes go together
        self._state_lock = threading.RLock()
        self._cancels: dict[bytes, threading.Event] = {}  # goal id -> its work's cancel flag
        self._clock_thread = ClockThread(self)  # device nodes spin a MultiThreadedExecutor
        self._status_pub = self.create_publisher(DeviceStatus, "status", LATCHED)
        self._diag_timer = diagnostics.publish_periodically(self, self._diagnostic_status,
                                                           self.param("diagnostics_period_s"))
        self._publish_status()
        if self.param("autostart"):
            # Homing can take many seconds on a real machine: in a group of its own, so the
            # diagnostics, /inventory and the lifecycle services go on answering meanwhile.
            self._autostart_timer = self.create_timer(0.01, self._autostart,
                                                      callback_group=MutuallyExclusiveCallbackGroup())

    # -- parameters ---------------------------------------------------------------------
    def _declare(self, name, default, description):
        self.declare_parameter(name, default, ParameterDescriptor(description=description))

    def param(self, name):
        return self.get_parameter(name).value

    def state_path(self, suffix: str) -> pathlib.Path:
        """Where this node keeps a file of its own state that outlives a restart: <node>.<suffix>
        in the state directory, beside the master's ledger."""
        if not self.has_parameter("state_dir"):
            self._declare("state_dir", "runs/state", "the master's state directory; this node's own state is "
                                                     "kept there: a shelf's and the claw cell's journal of started "
                                                     "doses (<node>.doses), a shelf's discharge learner "
                                                     "(<node>.learner.json) and scale checks "
                                                     "(<node>.scale_checks.jsonl), what the lift's bowl and the "
                                                     "claw cell's packets hold (<node>.contents.json)")
        name = self.get_fully_qualified_name().strip("/").replace("/", "_")
        return pathlib.Path(self.param("state_dir")) / f"{name}.{suffix}"

    def open_journal(self) -> DoseJournal:
        """For a node that dispenses: the journal of the doses it has started
        (dispense_common.journal)."""
        self.journal = DoseJournal(self.state_path("doses"))
        return self.journal

    def contents_file(self, restore: Callable[[dict], None], what: str) -> StateFile:
        """For a node that shows what a receptacle holds: its state file, and what it held before a
        restart handed to `restore` (one that cannot be read is reported, and the receptacle shown
        as it is now: nothing poured, which the next pour corrects)."""
        file = StateFile(self.state_path("contents.json"))
        try:
            kept = file.read()
            if kept is not None:
                restore(kept)
        except (OSError, ValueError) as exc:
            self.get_logger().error(f"cannot restore what {what} held before the restart from {file.path} "
                                    f"({exc}); it is shown from its next pour: see the dose records for the "
                                    "earlier ones")
        return file

    def keep_contents(self, file: StateFile, state: dict, what: str) -> None:
        try:
            file.write(state)
        except OSError as exc:
            self.get_logger().error(f"cannot write {file.path} ({exc}): what {what} holds would not be shown "
                                    "after a restart of this node; check the state directory")

    def watch_stock(self, prefix: str) -> None:
        """For a node that dispenses: report in diagnostics which of its containers (ids that
        start with prefix) the master's /inventory marks low."""
        self._stock_prefix = prefix
        self.create_subscription(Inventory, "/inventory", self._on_inventory, LATCHED)

    def _on_inventory(self, msg) -> None:
        self._stock_low = low_stock(msg.items, self._stock_prefix)

    # -- cancelling a goal ------------------------------------------------------------------
    # rclpy only marks a goal whose cancel it accepted (is_cancel_requested), which work that is
    # moving a motor or waiting for the lift does not look at. The cancel callback raises the
    # goal's flag at once instead; the drivers ESTOP a command whose flag is up.
    @contextlib.contextmanager
    def cancel_flag(self, goal_handle):
        """The flag the work of this goal watches, for as long as the work runs."""
        key = bytes(goal_handle.goal_id.uuid)
        with self._lock:
            flag = self._cancels.setdefault(key, threading.Event())
            if not self.serving:  # accepted as the node began to stop: stopped at once
                flag.set()
        try:
            yield flag
        finally:
            with self._lock:
                self._cancels.pop(key, None)

    def on_cancel_request(self, goal_handle) -> CancelResponse:
        """Action servers' cancel callback: accept, and raise the goal's flag (a goal whose work
        has not picked its flag up yet finds it raised)."""
        if goal_handle.is_active:
            with self._lock:
                self._cancels.setdefault(bytes(goal_handle.goal_id.uuid), threading.Event()).set()
        return CancelResponse.ACCEPT

    def end_goal(self, goal_handle, result):
        """Settle an action goal by its result's error_code, and keep a failure for the status:
        CANCELLED ends as canceled when a client asked for it (a node stopping its own goals
        aborts them), any other error aborts, none succeeds. Returns the result."""
        if result.error_code:
            self.record_error(DeviceError(result.error_code, result.error_msg))
        if result.error_code == errors.CANCELLED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif result.error_code:
            goal_handle.abort()
        else:
            goal_handle.succeed()
        return result

    def stop_goals(self, why: str) -> None:
        """Before the device stops serving: raise the flag of every goal in progress and wait for
        its work to make the mechanism safe and answer. A server destroyed under a running goal
        would drop it unanswered, and a port closed under it would leave the mechanism wherever
        it was (a platform out, a drawer open)."""
        with self._lock:
            self.serving = False
            count = len(self._cancels)
        if not count:
            return
        wait_s = self.param("stop_timeout_s")
        self.get_logger().warning(f"{why}: stopping the {count} goal(s) in progress (up to {wait_s:g} s)")
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            with self._lock:
                if not self._cancels:
                    break
                for flag in self._cancels.values():  # a goal accepted meanwhile is stopped too
                    flag.set()
            time.sleep(0.05)
        else:
            self.get_logger().error(f"{why}: goal(s) still in progress after {wait_s:g} s")
            return
        # The work has settled its goals; rclpy sends their results from the executor once the
        # execute callbacks return, and a server destroyed before that drops them.
        time.sleep(RESULT_SEND_S)

    def destroy_node(self):
        self.stop_goals("node stopping")
        self._close_backend()  # first: its reader thread publishes on this node
        self._clock_thread.close()
        if self.journal is not None:
            self.journal.close()
        super().destroy_node()

    # -- to be provided by the device ---------------------------------------------------
    def make_driver(self, backend):
        raise NotImplementedError

    def activate_device(self) -> None:
        """Home the mechanism and switch telemetry on."""
        raise NotImplementedError

    def deactivate_device(self) -> None:
        """Switch telemetry off; the mechanism stays where it is."""

    def on_telemetry(self, event) -> None:
        """Telemetry and unsolicited events from the driver's reader thread."""

    def diagnostic_values(self) -> dict[str, str]:
        return {}

    # -- lifecycle ----------------------------------------------------------------------
    def _on_driver_event(self, event) -> None:
        # The serial reader thread can outlive the context (one shut down under the node, as a
        # test's or a composed process's may be); what arrives after that has nowhere to go.
        if not self.context.ok():
            return
        try:
            self.on_telemetry(event)
        except Exception:
            if self.context.ok():
                raise

    def _autostart(self):
        self._autostart_timer.cancel()
        self.destroy_timer(self._autostart_timer)
        if self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
            self.trigger_activate()

    def on_configure(self, state):
        kind = self.param("driver")
        try:
            if kind == "serial":
                self.backend = make_backend("serial", port=self.param("port"), baud=self.param("baud"))
            elif kind == "sim":
                self.backend = make_backend("sim", firmware=self.make_sim_firmware(),
                                            rate=float(self.param("sim_rate")))
            else:
                raise DeviceError(errors.BAD_ARGUMENT, f"driver must be serial or sim, not {kind!r}")
            self.driver = self.make_driver(self.backend)
            identity = self.driver.open()
            self.identity = {"device": identity.device, "fw": identity.fw, "proto": identity.proto}
            self.driver.subscribe(self._on_driver_event)
        except Exception as exc:  # rclpy would swallow it and leave the device in ERROR, unexplained
            self._fail(f"configure failed on {self.describe_port()}: {exc}", exc)
            self._close_backend()
            return TransitionCallbackReturn.FAILURE
        self.state = DeviceStatus.IDLE
        self.get_logger().info(
            f"{self.device_kind} on {self.describe_port()}: firmware {self.identity.get('fw', '?')}")
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        self.serving = True  # before the action servers appear: their first goal is served
        try:
            self.activate_device()
        except Exception as exc:  # as in on_configure
            self.serving = False
            self._fail(f"activation failed: {exc}", exc)
            self._activation_fault = True
            return TransitionCallbackReturn.FAILURE
        with self._state_lock:
            self.homed = True
            if self._activation_fault and self.state == DeviceStatus.FAULT:
                # An activation that failed (a jam while homing) and has now succeeded: the device
                # is ready again; a fault raised for another reason stays until it is cleared.
                self.state = DeviceStatus.IDLE
                self.last_error, self.last_error_code = "", 0
            self._activation_fault = False
            self._publish_status()
        return super().on_activate(state)

    def on_deactivate(self, state):
        self.stop_goals("deactivating")
        try:
            self.deactivate_device()
        except DeviceError as exc:
            self.get_logger().warning(f"deactivate: {exc}")
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        self._close_backend()
        self.state = DeviceStatus.UNCONFIGURED
        self.homed = False
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        self.stop_goals("shutting down")
        if self.driver is not None:  # shut down from active or inactive: the servers go too
            try:
                self.deactivate_device()
            except Exception as exc:
                self.get_logger().warning(f"shutting down: {exc}")
        self._close_backend()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state):
        self._close_backend()
        self.state = DeviceStatus.FAULT
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def make_sim_firmware(self):
        from sim_hardware.cell_config import build_firmware  # the sim driver only
        return build_firmware(self.param("sim_config"), self.param("sim_device"), self.param("sim_seed"))

    def _close_backend(self):
        if self.backend is not None:
            try:
                self.backend.close()
            except (DeviceError, OSError) as exc:
                self.get_logger().warning(f"closing {self.describe_port()}: {exc}")
        self.backend = None
        self.driver = None

    # -- status and diagnostics ---------------------------------------------------------
    def describe_port(self) -> str:
        return self.param("port") if self.param("driver") == "serial" else "in-process simulation"

    def set_busy(self, busy: bool) -> None:
        with self._state_lock:
            if self.state not in (DeviceStatus.FAULT, DeviceStatus.ESTOP):
                self.state = DeviceStatus.BUSY if busy else DeviceStatus.IDLE
            self._publish_status()

    def record_error(self, exc: Exception) -> None:
        """Remember a device error for status and diagnostics; the device stays usable. A FAULT
        keeps its own reason, which says what a person must do (the goal's error is in its result)."""
        with self._state_lock:
            if self.state == DeviceStatus.FAULT:
                return
            self.last_error = str(exc)
            self.last_error_code = getattr(exc, "code", errors.INTERNAL)
            self._publish_status()

    def raise_fault(self, reason: str, code: int, text: str) -> None:
        """A condition of the device that needs a person (`reason` names it: a shelf's "spoon",
        the lift's "kept"): FAULT, until every condition raised is mended (clear_fault). The
        status says all of them."""
        with self._state_lock:
            if self._faults.get(reason) == (code, text) and self.state == DeviceStatus.FAULT:
                return  # raised already and standing: said once, not at every look
            self._faults[reason] = (code, text)
            self._fail("; ".join(t for _, t in self._faults.values()), DeviceError(code, text))

    def fault_text(self, reason: str) -> str:
        """What the condition raised as `reason` says, "" when it is not raised."""
        with self._state_lock:
            return self._faults.get(reason, (0, ""))[1]

    def clear_fault(self, reason: str, text: str) -> None:
        """The condition raised as `reason` is mended (text: how it was seen to be); the device
        serves again once none is left. A reason not raised changes nothing."""
        with self._state_lock:
            if self._faults.pop(reason, None) is None:
                return
            if self._faults:
                self.get_logger().info(text)
                code = next(iter(self._faults.values()))[0]
                self._fail("; ".join(t for _, t in self._faults.values()), DeviceError(code, ""))
            elif self.state == DeviceStatus.FAULT:
                self.get_logger().info(f"{text}; back in service")
                self.state = DeviceStatus.IDLE
                self.last_error, self.last_error_code = "", 0
                self._publish_status()

    def _fail(self, text: str, exc: Exception) -> None:
        self.get_logger().error(text)
        with self._state_lock:
            self._activation_fault = False
            self.last_error = text
            self.last_error_code = getattr(exc, "code", errors.INTERNAL)
            self.state = DeviceStatus.FAULT
            self._publish_status()

    def _publish_status(self):
        msg = DeviceStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.device = self.get_fully_qualified_name()
        msg.state = self.state
        msg.driver = self.param("driver")
        msg.port = self.describe_port()
        msg.firmware = str(self.identity.get("fw", ""))
        msg.homed = self.homed
        msg.error_code = self.last_error_code
        msg.last_error = self.last_error
        self._status_pub.publish(msg)

    def _diagnostic_status(self) -> diagnostics.Status:
        level = {DeviceStatus.FAULT: diagnostics.ERROR, DeviceStatus.ESTOP: diagnostics.ERROR,
                 DeviceStatus.UNCONFIGURED: diagnostics.WARN}.get(self.state, diagnostics.OK)
        values = {
            "driver": self.param("driver"),
            "port": self.describe_port(),
            "firmware version": str(self.identity.get("fw", "")),
            "homed": str(self.homed),
            "state": _STATE_NAMES[self.state],
            "last error": self.last_error,
        }
        values.update(self.diagnostic_values())
        message = self.last_error or _STATE_NAMES[self.state]
        if self._stock_prefix is not None:
            values["stock low"] = ", ".join(self._stock_low) or "none"
            if self._stock_low and level == diagnostics.OK:
                level, message = diagnostics.WARN, f"stock low: {values['stock low']}"
        return diagnostics.Status(level, message, values, hardware_id=self.param("hardware_id"))


def low_stock(items, prefix: str) -> list[str]:
    """'container (grams g)' of each inventory item under prefix that is marked low."""
    return [f"{i.container} ({i.grams:.1f} g)" for i in items if i.container.startswith(prefix) and i.low]


_STATE_NAMES = {
    DeviceStatus.UNCONFIGURED: "unconfigured", DeviceStatus.IDLE: "idle", DeviceStatus.BUSY: "busy",
    DeviceStatus.FAULT: "fault", DeviceStatus.ESTOP: "estop", DeviceStatus.OFFLINE: "offline",
}
