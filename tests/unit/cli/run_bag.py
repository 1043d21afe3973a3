"""A small synthetic bag of a run, written with dispense_tools.bag, for the report's tests.

Three powder doses (two coarse/fine on shelf_1 with a known switch time, one constant-speed on
shelf_2), one herb packet on the claw cell, the lift's goals, dose records, ground truth,
prescription statuses and one herb's claw calibration. Devices stamp their readings with the
cell's clock, which runs RATE times faster than the recorder's (a simulated cell at speed-up RATE).
"""
import json
from dataclasses import dataclass

import numpy as np
from action_msgs.msg import GoalInfo, GoalStatus, GoalStatusArray
from builtin_interfaces.msg import Time
from unique_identifier_msgs.msg import UUID

from claw_cell_node import calibration as cal
from dispense_msgs.action import BringBowlToShelf, DispenseFromGallipot, FillPacketWithHerb
from dispense_msgs.msg import ClawCalibration, DoseRecord, PrescriptionStatus, SimTruth, WeightReading
from dispense_tools.bag import BagWriter

T0_NS = 1_700_000_000_000_000_000  # recorder clock at the start
RATE = 10.0  # cell seconds per recorder second
SAMPLE_S = 0.1  # 10 Hz telemetry, the shelf node's default
LEAD_S = 1.0  # powder reaches the spoon this long after the feed starts
SHELF_PHASES = ("moving", "checking tag", "extending", "discharging", "retracting", "returning",
                "waiting for lift", "pouring")
PHASE_S = {"moving": 3.0, "checking tag": 1.0, "extending": 2.0, "retracting": 2.0, "returning": 3.0,
           "waiting for lift": 1.0, "pouring": 1.0}
HERB_PHASES = ("opening drawer", "checking tag", "looking", "grasping", "weighing", "pouring",
               "returning", "closing drawer")


@dataclass(frozen=True)
class PowderDose:
    dose_id: str
    shelf: str
    medicine: str
    target_g: float
    coarse_g_per_s: float
    fine_g_per_s: float | None  # None: the constant-speed feed
    switch_at_g: float = 0.0  # the feed drops to fine at this reading

    def switch_s(self) -> float | None:
        """Seconds after the discharge starts at which the reading's rate drops."""
        return None if self.fine_g_per_s is None else LEAD_S + self.switch_at_g / self.coarse_g_per_s


DOSES = (
    PowderDose("RX-1/0/0/0", "shelf_1", "Astragalus", 5.0, 0.5, 0.05, switch_at_g=4.5),
    PowderDose("RX-1/1/0/0", "shelf_1", "Licorice", 3.0, 0.5, 0.05, switch_at_g=2.6),
    PowderDose("RX-1/2/0/0", "shelf_2", "Ginseng", 2.0, 0.25, None),
)
HERB_TARGET_G = 9.375  # 3 mace, herb paper Table 2
TOLERANCE_G = {"shelf": 0.1, "claw_cell": 2.0}


def discharge_curve(d: PowderDose, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Reading against time (s since the discharge started) until the target, then 0.5 s still."""
    fine = d.fine_g_per_s or d.coarse_g_per_s
    switch_g = d.switch_at_g if d.fine_g_per_s else d.target_g
    end = LEAD_S + switch_g / d.coarse_g_per_s + (d.target_g - switch_g) / fine + 0.5
    t = np.arange(0.0, end, SAMPLE_S)
    fed = np.clip(t - LEAD_S, 0.0, None)
    coarse_s = switch_g / d.coarse_g_per_s
    g = np.where(fed <= coarse_s, fed * d.coarse_g_per_s, switch_g + (fed - coarse_s) * fine)
    return t, np.minimum(g, d.target_g) + rng.normal(0.0, 0.01, len(t))


def _time(cell_s: float) -> Time:
    return Time(sec=int(cell_s), nanosec=int(round((cell_s % 1) * 1e9)))


class _Bag:
    def __init__(self, writer: BagWriter):
        self.w = writer
        self.topics: set[str] = set()

    def put(self, topic: str, type_name: str, msg, cell_s: float) -> None:
        if topic not in self.topics:
            self.w.add_topic(topic, type_name)
            self.topics.add(topic)
        self.w.write(topic, msg, T0_NS + int(cell_s / RATE * 1e9))


def _uuid(k: int) -> UUID:
    return UUID(uuid=list(k.to_bytes(16, "big")))


def write_run_bag(path, seed: int = 3, *, weights: bool = True, feedback: bool = True, records: bool = True,
                  truth: bool = True, calibration: bool = True, namespace: str = "") -> dict:
    """Write the bag; returns {dose_id: (switch time on the cell clock since the goal started, or
    None)} for the powder doses. Keyword flags leave parts out; `namespace` ("/powder_2") puts the
    shelves and the lift under it, as a pharmacy's further powder cell has them."""
    rng = np.random.default_rng(seed)
    bag = _Bag(BagWriter(path))
    expected = {}
    now = {"shelf_1": 0.0, "shelf_2": 0.0}
    fb_type = "dispense_msgs/action/DispenseFromGallipot_FeedbackMessage"
    if records:
        bag.put("/prescription_status", "dispense_msgs/msg/PrescriptionStatus",
                PrescriptionStatus(prescription_id="RX-1", state=PrescriptionStatus.ACCEPTED, total=4), 0.0)
    for k, d in enumerate(DOSES):
        start = now[d.shelf]
        shelf = f"{namespace}/{d.shelf}"
        goal = _uuid(k + 1)
        t_dis, g_dis = discharge_curve(d, rng)
        t = start
        for phase in SHELF_PHASES:
            if phase == "discharging":
                samples = [(t + ti, gi) for ti, gi in zip(t_dis, g_dis)]
                expected[d.dose_id] = None if d.switch_s() is None else t - start + d.switch_s()
            else:
                samples = [(t, 0.0 if phase in ("moving", "checking tag", "extending") else d.target_g)]
            for ts, gs in samples:
                if feedback:
                    bag.put(f"{shelf}/dispense_from_gallipot/_action/feedback", fb_type,
                            DispenseFromGallipot.Impl.FeedbackMessage(
                                goal_id=goal, feedback=DispenseFromGallipot.Feedback(
                                    phase=SHELF_PHASES.index(phase), phase_name=phase, grams=gs,
                                    target_g=d.target_g)), ts)
                if weights:
                    reading = WeightReading(grams=gs, raw_counts=int(gs * 1000), stable=phase != "discharging")
                    reading.header.stamp = _time(ts)
                    reading.header.frame_id = f"{d.shelf}_spoon"
                    bag.put(f"{shelf}/weight", "dispense_msgs/msg/WeightReading", reading, ts)
            t = samples[-1][0] + PHASE_S.get(phase, 0.0)
            if phase == "returning" and feedback:
                for j, position in enumerate((100.0, 200.0, 300.0)):
                    bag.put(f"{namespace}/lift/bring_bowl_to_shelf/_action/feedback",
                            "dispense_msgs/action/BringBowlToShelf_FeedbackMessage",
                            BringBowlToShelf.Impl.FeedbackMessage(
                                goal_id=_uuid(100 + k), feedback=BringBowlToShelf.Feedback(
                                    position_mm=position, target_mm=300.0)), t - 1.0 + 0.3 * j)
        if feedback:
            status = GoalStatus(goal_info=GoalInfo(goal_id=goal), status=GoalStatus.STATUS_SUCCEEDED)
            bag.put(f"{shelf}/dispense_from_gallipot/_action/status", "action_msgs/msg/GoalStatusArray",
                    GoalStatusArray(status_list=[status]), t)
        true_g = float(g_dis[-5:].mean()) + 0.02
        measured = float(g_dis[-1])
        _record(bag, d.dose_id, d.medicine, d.target_g, measured, TOLERANCE_G["shelf"], shelf,
                start, t, records)
        if truth:
            bag.put("/sim/ground_truth", "dispense_msgs/msg/SimTruth",
                    SimTruth(dose_id=d.dose_id, device=shelf, destination="bowl", true_g=true_g), t)
            bag.put("/sim/ground_truth", "dispense_msgs/msg/SimTruth",  # spilled: not in the dose
                    SimTruth(dose_id=d.dose_id, device=shelf, destination="spill", true_g=0.5), t)
        now[d.shelf] = t + 1.0
    _herb_packet(bag, rng, feedback, weights, records, truth)
    if records:
        bag.put("/prescription_status", "dispense_msgs/msg/PrescriptionStatus",
                PrescriptionStatus(prescription_id="RX-1", state=PrescriptionStatus.DONE, done=4, total=4), 200.0)
    if calibration:
        for msg in calibration_messages(rng):
            bag.put("/claw_cell/calibration", "dispense_msgs/msg/ClawCalibration", msg, 1.0)
    bag.w.close()
    return expected


def _record(bag, dose_id, medicine, target, measured, tolerance, device, start, end, records, grasps=0):
    if not records:
        return
    bag.put("/dose_records", "dispense_msgs/msg/DoseRecord", DoseRecord(
        dose_id=dose_id, prescription_id="RX-1", medicine=medicine, device=device, target_g=target,
        measured_g=measured, tolerance_g=tolerance, within_tolerance=abs(measured - target) <= tolerance,
        grasps=grasps, device_time_s=end - start, start=_time(start), end=_time(end)), end)


def _herb_packet(bag, rng, feedback, weights, records, truth):
    start, t, grams, grasps = 5.0, 5.0, 0.0, 0
    goal = _uuid(50)
    for phase in HERB_PHASES:
        if phase == "grasping":
            grasps += 1
        if phase == "weighing":
            grams = HERB_TARGET_G + float(rng.normal(0.0, 0.5))
        if feedback:
            bag.put("/claw_cell/fill_packet_with_herb/_action/feedback",
                    "dispense_msgs/action/FillPacketWithHerb_FeedbackMessage",
                    FillPacketWithHerb.Impl.FeedbackMessage(goal_id=goal, feedback=FillPacketWithHerb.Feedback(
                        phase=HERB_PHASES.index(phase), phase_name=phase, grasps=grasps, grams=grams,
                        target_g=HERB_TARGET_G)), t)
        if weights:
            reading = WeightReading(grams=grams, stable=True)
            reading.header.stamp = _time(t)
            bag.put("/claw_cell/weight", "dispense_msgs/msg/WeightReading", reading, t)
        t += 4.0
    _record(bag, "RX-1/3/0/0", "Radix Glehniae", HERB_TARGET_G, grams, TOLERANCE_G["claw_cell"], "/claw_cell",
            start, t, records, grasps)
    if truth:
        bag.put("/sim/ground_truth", "dispense_msgs/msg/SimTruth",
                SimTruth(dose_id="RX-1/3/0/0", device="/claw_cell", destination="packet:0", true_g=grams), t)


def calibration_messages(rng: np.random.Generator) -> list[ClawCalibration]:
    """Least squares and interpolation fitted to a noisy linear herb (grams = 0.12 w - 1)."""
    widths = [w for w in cal.PAPER_WIDTHS_MM for _ in range(2)]
    samples = [cal.GraspSample(w, 0.12 * w - 1.0 + float(rng.normal(0.0, 0.4))) for w in widths]
    out = []
    for model in (cal.LinearInterpolation().fit(samples), cal.LeastSquares().fit(samples)):
        params = model.params()
        out.append(ClawCalibration(
            herb="radix_glehniae", method=model.method,
            coefficients=[params["a"], params["b"]] if "a" in params else [], r_squared=0.9,
            samples=len(samples), widths_mm=[s.width_mm for s in samples], grams=[s.grams for s in samples],
            params_json=json.dumps(model.to_dict())))
    return out
