"""Claw cell node: the herb-claw cell's lifecycle node, serving fill_packet_with_herb.

One goal is one herb into one packet (herb paper Fig. 5): on the herb's first packet read the
drawer's tag and open the drawer; grasp with the width the herb's calibration gives, weigh,
correct (grasp more, or take back a quantity proportional to the excess) until the pan is
within the threshold, pour into the packet; on the last packet put back what the claw still
holds and close the drawer (or, when the herb's next packet does not come for
`drawer_idle_close_s`, between goals). The vision node finds each grasp point. The packet's work is
claw_cell_node.packets, its loop claw_cell_node.retrieval and the mechanism adapter
claw_cell_node.cell (all ROS-free).

The claw width model of each herb starts from the stored calibration (the master's database,
else the shipped calibration file of the §3.1 experiment) and, with the method "ours", is
refined with every grasp and stored back in the master's database after the herb's last packet
(claw_cell_node.models).

A packet that fails leaves what it weighed on the pan (claw_cell_node.packets): the cell then
publishes FAULT, so the master sends it nothing, until the pan weighs empty again. The pan's
telemetry marks a reading stable only after a WEIGH, so where a shelf watches its resting spoon's
telemetry, this node weighs the pan every `recheck_period_s` meanwhile. Service check_scale: the
pan's load cell against a test weight between packets (dispense_tools.scale_service).

Latched topic packets: what each packet on the turntable holds (claw_cell_node.turntable); empty
packets once the master's /bowl_exchanges says the prescription's packets were taken off.
"""
import json
import pathlib
import threading
import uuid

import rclpy
import yaml
from rclpy.action import ActionServer, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from claw_cell_node import calibration
from claw_cell_node.driver import ClawDriver
from claw_cell_node.models import ModelStore
from claw_cell_node.packets import DEVICE_FAULT, PacketFiller, PacketRequest, vision_error
from claw_cell_node.retrieval import Scan
from claw_cell_node.turntable import Turntable
from dispense_common import signing
from dispense_common.errors import DeviceError
from dispense_common.logs import log_at
from dispense_msgs.action import FillPacketWithHerb
from dispense_msgs.msg import BowlExchange, ClawCalibration, PacketContents, Packets, WeightReading
from dispense_msgs.srv import FindGraspRegion, GetClawCalibration, SetClawCalibration
from dispense_tools.device_node import LATCHED, TELEMETRY, DeviceNode
from dispense_tools.scale_service import ScaleChecks
from dispense_tools.spin import spin_until_signal
from master_node.formulary import DATA_DIR, cell_packets

Result = FillPacketWithHerb.Result
Feedback = FillPacketWithHerb.Feedback
Goal = FillPacketWithHerb.Goal
PHASES = {Goal.PHASE_OPENING_DRAWER: "opening drawer", Goal.PHASE_CHECKING_TAG: "checking tag",
          Goal.PHASE_GRASPING: "grasping", Goal.PHASE_WEIGHING: "weighing",
          Goal.PHASE_CORRECTING: "correcting", Goal.PHASE_POURING: "pouring",
          Goal.PHASE_CLOSING_DRAWER: "closing drawer"}
ROOT = pathlib.Path(__file__).resolve().parents[1]


class ClawCellNode(DeviceNode):
    device_kind = "claw cell"

    def __init__(self, **kwargs):  # kwargs as rclpy.node.Node takes them, e.g. to compose nodes
        super().__init__("claw_cell", **kwargs)
        self._declare("method", "ours", "claw calibration: interpolation, least_squares, refinement or ours")
        self._declare("drawers_file", str(DATA_DIR / "herb_cell.yaml"), "drawer layout (the formulary's herb cell file)")
        self._declare("calibration_file", str(ROOT / "config" / "claw_calibration.json"),
                      "the §3.1 grasp-volume experiment's fits per herb, used when the master has none")
        self._declare("master_namespace", "/master", "namespace of the master's calibration services")
        self._declare("vision_service", "find_grasp_region", "the vision node's FindGraspRegion service")
        self._declare("telemetry_hz", 5.0, "pan weight telemetry to the host while it works, Hz")
        self._declare("recheck_period_s", 2.0, "while a failure has left herbs on the pan or in the claw: "
                                               "how often the pan is weighed again, wall seconds")
        self._declare("load_cell_capacity_g", 5000.0, "the pan's load cell capacity (herb paper §2.1: TAL220, "
                      "5 kg): a scale check takes test weights of 5-100 % of it")
        self._declare("load_cell_resolution_g", 0.1, "the pan reading's display step, the finest tolerance of a "
                      "scale check")
        self._declare("drawer_idle_close_s", 60.0, "a drawer left open by a herb whose next packet has not come "
                                                   "for this long is closed, the claw's herbs put back, wall seconds")
        self._declare("signer_id", "claw_cell", "the id the master trusts this cell's key under")
        self._declare("signing_key", "", "private key (PEM) that signs refined calibrations; "
                                         "empty: unsigned, for a master with authentication off")
        key_path = self.param("signing_key")
        self._signing_key = signing.load_private_key(key_path) if key_path else None
        layout = yaml.safe_load(pathlib.Path(self.param("drawers_file")).read_text(encoding="utf-8"))
        self.slots = {d["id"]: i for i, d in enumerate(layout["drawers"])}
        group = ReentrantCallbackGroup()
        self._group = group
        master = self.param("master_namespace")
        self._vision = self.create_client(FindGraspRegion, self.param("vision_service"), callback_group=group)
        self._get_cal = self.create_client(GetClawCalibration, f"{master}/get_claw_calibration", callback_group=group)
        self._set_cal = self.create_client(SetClawCalibration, f"{master}/set_claw_calibration", callback_group=group)
        self._weight_pub = self.create_publisher(WeightReading, "weight", TELEMETRY)
        self.turntable = Turntable()
        self._turntable_lock = threading.Lock()  # the action's thread pours, the exchange's empties
        self._packets_pub = self.create_publisher(Packets, "packets", LATCHED)
        self._packets_file = self.contents_file(self.turntable.restore, "the packets")
        self._publish_packets()  # packets kept from before a restart are still on the turntable
        self.create_subscription(BowlExchange, "/bowl_exchanges", self._on_exchange, LATCHED)
        self._server = None
        self._busy = threading.Lock()
        self.calibrations = ModelStore(self._fetch_calibration, self._save_calibration,
                                       self.param("calibration_file"), self._log)
        self.open_journal()
        self.packets = PacketFiller(None, self._locate, self.slots, self.journal, self.calibrations.model,
                                    self.calibrations.store, self._log,
                                    holders=cell_packets(layout, self.param("drawers_file")))
        self.watch_stock(drawer_prefix(self.get_namespace()))
        self.scale = ScaleChecks(self, self._busy, lambda: self.driver.weigh().grams, lambda g: self.driver.span(g),
                                 "claw cell", group)
        self.create_timer(self.param("recheck_period_s"), self._recheck, clock=Clock(clock_type=ClockType.STEADY_TIME),
                          callback_group=MutuallyExclusiveCallbackGroup())

    # -- DeviceNode ---------------------------------------------------------------------
    def make_driver(self, backend):
        return ClawDriver(backend)

    def activate_device(self):
        self.packets.driver = self.driver  # the driver of this configuration
        self.driver.set_telemetry(self.param("telemetry_hz"), self.param("idle_telemetry_hz"))
        self.driver.home()
        self.scale.judge_last()
        self._server = ActionServer(
            self, FillPacketWithHerb, "fill_packet_with_herb", execute_callback=self._execute,
            goal_callback=lambda _: GoalResponse.ACCEPT if self.serving else GoalResponse.REJECT,
            cancel_callback=self.on_cancel_request,
            callback_group=self._group)

    def deactivate_device(self):
        if self._server is not None:
            self._server.destroy()
            self._server = None
        # The herb in progress is tied to this configuration's driver: kept, its drawer would stand
        # open, and after a reconfigure its next packet would run on the closed backend.
        with self._busy:
            if self.packets.herb is not None:
                try:
                    self._put_away("the node is deactivating")
                except DeviceError as exc:
                    self.get_logger().error(f"deactivating: could not put the herb in progress away: {exc}")
        self.driver.set_telemetry(0)

    def on_telemetry(self, event):
        if event.name == "W":
            f = event.fields
            msg = WeightReading(grams=float(f.get("grams", 0.0)), raw_counts=int(float(f.get("counts", 0))),
                                stable=f.get("stable") == "1")
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = "claw_cell_pan"
            self._weight_pub.publish(msg)

    def diagnostic_values(self):
        herb = self.packets.herb  # once: an action thread may end the herb meanwhile
        return {"method": self.param("method"), "herb in progress": herb.drawer if herb else "none",
                **self.scale.diagnostic_values()}

    def _log(self, level: str, text: str) -> None:
        log_at(self.get_logger(), level, text)

    def _recheck(self):
        def idle():
            return self.packets.herb is not None and self.packets.idle_s() >= self.param("drawer_idle_close_s")
        if not self.serving or not (idle() or self.packets.stranded) or not self._busy.acquire(blocking=False):
            return
        try:
            if idle():  # again, with the cell ours: a goal may have ended the herb meanwhile
                self._put_away(f"no packet of its herb came for {self.param('drawer_idle_close_s'):g} s")
            # Cleared before a goal can take the cell: one that failed with herbs on the pan again
            # raises its fault after this, not before (a late clear would drop it).
            for reason, text in self.packets.recheck().items():
                self.clear_fault(reason, text)
        except DeviceError as exc:
            self.get_logger().warning(f"could not check the drawer, pan and claw between goals: {exc}",
                                      throttle_duration_sec=60.0)
        finally:
            self._busy.release()

    def _put_away(self, why: str):
        self.get_logger().info(f"closing {self.packets.put_away()}: {why}")
        self._raise_stranded()

    def _raise_stranded(self):
        for reason, text in self.packets.stranded.items():
            self.raise_fault(reason, DEVICE_FAULT, text)

    # -- calibration --------------------------------------------------------------------
    def _fetch_calibration(self, code: str, method: str) -> dict | None:
        answer = self._call(self._get_cal, GetClawCalibration.Request(herb=code, method=method), 10.0)
        if answer is None:
            return None
        return {answer.calibration.method: json.loads(answer.calibration.params_json)} if answer.found else {}

    def _save_calibration(self, code: str, model: calibration.WidthModel) -> None:
        cal = ClawCalibration(herb=code, method=model.method, r_squared=float(model.r2 or 0.0),
                              params_json=json.dumps(model.to_dict()))
        signer = self.param("signer_id")
        request = SetClawCalibration.Request(calibration=cal, operator_id=signer,
                                             request_id=f"{signer}/{code}/{uuid.uuid4()}")
        if self._signing_key is not None:
            request.signature = signing.sign(request, self._signing_key, signer, kind="calibrate")
        answer = self._call(self._set_cal, request, 10.0)
        if answer is None or not answer.success:
            self.get_logger().warning(f"could not store the refined calibration of {code}: "
                                      f"{answer.message if answer else 'the master did not answer'}")

    def _call(self, client, request, timeout_s: float):
        if not client.wait_for_service(timeout_sec=timeout_s):
            return None
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        return future.result() if done.wait(timeout_s) else None

    def _locate(self, drawer: str, width_mm: float, xyz, joints, candidates: int, avoid_xy) -> Scan:
        request = FindGraspRegion.Request(drawer=drawer, claw_width_mm=float(width_mm),
                                          joint_angles_deg=[float(j) for j in joints],
                                          platform_xyz_mm=[float(v) for v in xyz], candidates=candidates,
                                          avoid_drawer_xy_mm=[float(c) for p in avoid_xy for c in p])
        answer = self._call(self._vision, request, 30.0)
        if answer is None or not answer.success:
            raise vision_error(drawer, answer.message if answer else "no answer",
                               answer is not None and answer.no_herb_in_view)
        return Scan(answer.drawer_x_mm, answer.drawer_y_mm, answer.fill_fraction, answer.bed_mm)

    # -- action -------------------------------------------------------------------------
    def _execute(self, goal_handle):
        goal = goal_handle.request
        with self.cancel_flag(goal_handle) as cancel, self._busy:
            self.set_busy(True)
            try:
                result = self._fill(goal, goal_handle, cancel)
            finally:
                self.set_busy(False)
            # Settled while its flag is held, so a node stopping waits for the answer.
            return self.end_goal(goal_handle, result)

    def _fill(self, goal, goal_handle, cancel: threading.Event) -> Result:
        request = PacketRequest(
            dose_id=goal.dose_id, herb=goal.herb, herb_code=goal.herb_code, drawer=goal.drawer,
            expected_tag=goal.expected_tag, target_g=goal.target_g, threshold_g=goal.threshold_g,
            packet_index=goal.packet_index, first_packet=goal.first_packet, last_packet=goal.last_packet,
            method=goal.method or self.param("method"))

        def feedback(phase, grasps=0, grams=0.0):
            goal_handle.publish_feedback(Feedback(phase=phase, phase_name=PHASES.get(phase, ""), grasps=grasps,
                                                  grams=grams, target_g=goal.target_g))

        refused = self.scale.refusal()
        if refused:
            return Result(error_code=Result.LOADCELL_FAULT, error_msg=refused)
        out = self.packets.fill(request, cancel, feedback)
        if out.poured:
            with self._turntable_lock:
                if self.turntable.poured(goal.prescription_id, goal.packet_index, goal.dose_id, goal.herb,
                                         out.measured_g):
                    self._publish_packets()
        self._raise_stranded()
        return Result(error_code=out.error_code, error_msg=out.error_msg, measured_g=out.measured_g,
                      grasps=out.grasps, device_time_s=out.device_time_s, container_tag=out.container_tag)

    def _on_exchange(self, msg):
        with self._turntable_lock:
            if self.turntable.exchanged(msg.prescription_id):
                self.get_logger().info(f"packets of {msg.prescription_id} taken off by {msg.operator_id}: "
                                       "empty packets")
                self._publish_packets()

    def _publish_packets(self):
        """Keep the packets in the state file, then show them (the caller holds _turntable_lock)."""
        t = self.turntable
        self.keep_contents(self._packets_file, t.state(), "the packets")
        packets = [PacketContents(packet_index=p.index, dose_ids=list(p.dose_ids), medicines=list(p.medicines),
                                  grams=[float(g) for g in p.grams], total_g=float(p.total_g))
                   for _, p in sorted(t.packets.items())]
        msg = Packets(turntable_id=t.turntable_id, prescription_id=t.prescription_id, packets=packets,
                      total_g=float(t.total_g))
        msg.stamp = self.get_clock().now().to_msg()
        self._packets_pub.publish(msg)


def drawer_prefix(namespace: str) -> str:
    """What the ids of this cell's drawers start with in the formulary (master_node.formulary):
    "drawer_" for the cell at /claw_cell, "herb_2/drawer_" for the one at /herb_2/claw_cell."""
    cell = namespace.strip("/").rpartition("/")[0]
    return f"{cell}/drawer_" if cell else "drawer_"


def main(args=None):
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)  # see spin_until_signal
    node = None
    try:
        node = ClawCellNode()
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
