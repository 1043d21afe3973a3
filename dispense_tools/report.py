"""An HTML report of a run, from its bag: what was dispensed, how well, and how the time went.

    dispense report BAG -o OUT.html [--calibration CAL.json]

Writes OUT.html and its plots as PNG files in OUT_files/ beside it (matplotlib, Agg backend):
  - the dose table (medicine, target, measured, true, error, within tolerance, device, times);
  - weighing error per target and per medicine against the tolerance, as powder paper Fig. 32
    (mean and max absolute error per target weight), against the simulation's ground truth
    (/sim/ground_truth) when the bag has it for every dose, else against the load cells;
  - weight against time for each dose, from the weight telemetry and the action feedback, with
    the target and the coarse/fine switch: the controller's own last switch as the dose record
    carries it (`fine_from_s`), or, for records made before it did, the point where the weight
    curve's feed rate drops (`detect_switch`);
  - the claw calibration fits, as herb paper Fig. 11 (grams against claw width, the fitted
    relation of each method), from ClawCalibration messages in the bag or a calibration JSON
    (`dispense calibrate --json`);
  - a timeline of the shelves, the lift and the claw cell from their action feedback phases.
A plot whose data is not in the bag is skipped, and the HTML says why.

Times: the bag's log times are the recorder's clock; the devices stamp their weight readings with
the cell's clock (simulated time when the cell is simulated). Plots use the cell's clock, mapped
from log times through the weight readings, when the bag has stamped readings.
"""
from __future__ import annotations

import html
import json
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from dispense_tools.bag import BagReader  # noqa: E402
from dispense_tools.progress import about_a_copy, device_of, reason_text, state_name  # noqa: E402

# The switch is where the reading's rate falls below this share of the rate before it.
# assumption: the coarse/fine controller's fine feed is about 10x slower than its coarse feed
# (sim: 0.48 against 0.04 g/s), while the paper's constant-speed feed slows by less than 2x as a
# gallipot empties (sim: 0.3 to 0.2 g/s), so 0.35 separates the two with margin.
SWITCH_RATE_RATIO = 0.35
# assumption: both feeds of a coarse/fine dose last at least a fifth of the discharge, while the
# motionless settling after the stop (0.5-0.7 s in the sim) is far shorter than that.
MIN_SEGMENT_SHARE = 0.2
# The discharge starts where the reading has risen by this share of its total rise: the powder
# takes a moment to reach the spoon, and that flat start is no feed rate.
RISE_SHARE = 0.05
MIN_SWITCH_SAMPLES = 10
# assumption: within 1.5 s either side of the switch each feed is close to a straight line (the
# sim's coarse feed drifts from about 0.6 to 0.45 g/s over a 5 g dose).
REFINE_S = 1.5
MAX_DOSE_PLOTS = 48  # assumption: a report stays readable; later doses are listed, not plotted
DPI = 90
# The papers' mean absolute errors, printed beside ours per kind of device.
PAPER_MEAN_ERROR = {
    "shelf": "powder paper §3.1: 0.17 g, the mean of six targets' mean absolute errors",
    "claw_cell": "herb paper Table 4, method 3: 0.84 g average error",
}

DELIVERED = re.compile(r"^(bowl|packet(:.*)?)$")  # SimTruth destinations that reach the patient
FEEDBACK_TOPIC = re.compile(r"^/(?P<device>.+)/(?P<action>[^/]+)/_action/feedback$")
STATUS_TOPIC = re.compile(r"^/(?P<device>.+)/(?P<action>[^/]+)/_action/status$")
GOAL_ENDED = {4, 5, 6}  # action_msgs/msg/GoalStatus SUCCEEDED, CANCELED, ABORTED


def _ns(msg_time) -> int:
    return msg_time.sec * 1_000_000_000 + msg_time.nanosec


def kind_of(device: str) -> str:
    """Devices of one kind share plots, whichever cell they are in: 'shelf_1', 'powder_2/shelf_2'
    -> 'shelf'; 'herb_2/claw_cell' -> 'claw_cell'."""
    return re.sub(r"_\d+$", "", device.rpartition("/")[2])


# ---------------------------------------------------------------------------------------------
# Coarse/fine switch

@dataclass(frozen=True)
class Switch:
    t: float  # seconds, on the time axis given
    coarse_g_per_s: float
    fine_g_per_s: float


def _line_sse(t: np.ndarray, g: np.ndarray) -> tuple[float, float]:
    """Slope and squared residual of the least-squares line through the points."""
    slope, intercept = np.polyfit(t, g, 1)
    return float(slope), float(((g - (slope * t + intercept)) ** 2).sum())


def _best_break(t: np.ndarray, g: np.ndarray, min_s: float) -> tuple[int, float, float] | None:
    """(index, slope before, slope after) of the best two-line fit whose lines span min_s each."""
    best = None
    for k in range(2, len(t) - 2):
        if t[k] - t[0] < min_s or t[-1] - t[k] < min_s:
            continue
        s1, e1 = _line_sse(t[:k + 1], g[:k + 1])
        s2, e2 = _line_sse(t[k:], g[k:])
        if best is None or e1 + e2 < best[0]:
            best = (e1 + e2, k, s1, s2)
    return None if best is None else best[1:]


def recorded_switch(t, grams, t_switch: float) -> Switch:
    """The switch the controller recorded, at t_switch on the time axis given; the feed rates
    are the lines through the readings within REFINE_S either side (nan with too few)."""
    t, g = np.asarray(t, float), np.asarray(grams, float)

    def slope(mask):
        return _line_sse(t[mask], g[mask])[0] if mask.sum() >= 3 else float("nan")
    return Switch(t_switch, slope((t >= t_switch - REFINE_S) & (t <= t_switch)),
                  slope((t >= t_switch) & (t <= t_switch + REFINE_S)))


def detect_switch(t, grams) -> Switch | None:
    """The coarse-to-fine switch of one discharge, or None when there is none (a constant-speed
    feed) or too few samples to tell. The best two-line fit of the rising reading says whether
    the feed rate drops (the second line much flatter than the first) and the two rates; the
    break is then placed by the same fit on the samples within REFINE_S of it, since over the
    whole dose the coarse feed is not quite a straight line."""
    t, g = np.asarray(t, float), np.asarray(grams, float)
    if len(t) < MIN_SWITCH_SAMPLES or g.max() <= g[0]:
        return None
    start = int(np.argmax(g > g[0] + RISE_SHARE * (g.max() - g[0])))
    t, g = t[start:], g[start:]
    found = _best_break(t, g, MIN_SEGMENT_SHARE * (t[-1] - t[0]))
    if found is None:
        return None
    k, coarse, fine = found
    if coarse <= 0 or fine >= SWITCH_RATE_RATIO * coarse:
        return None
    near = np.abs(t - t[k]) <= REFINE_S
    local = _best_break(t[near], g[near], 0.0)
    return Switch(float(t[near][local[0]] if local else t[k]), coarse, fine)


# ---------------------------------------------------------------------------------------------
# Reading the bag

class CellClock:
    """Maps recorder log times to the cell's clock through (log time, header stamp) pairs of the
    weight readings; the identity when the bag has no stamped readings."""

    def __init__(self, pairs: list[tuple[int, int]]):
        pairs = sorted(p for p in pairs if p[1] > 0)
        self.log = np.array([p[0] for p in pairs], float)
        self.stamp = np.array([p[1] for p in pairs], float)
        self.mapped = len(pairs) >= 2 and self.log[-1] > self.log[0]
        self.label = "cell clock" if self.mapped else "recorder clock"
        self._rate = (self.stamp[-1] - self.stamp[0]) / (self.log[-1] - self.log[0]) if self.mapped else 1.0

    def ns(self, log_ns) -> np.ndarray:
        """Cell-clock nanoseconds of log times (extrapolated at the mean rate outside the pairs)."""
        x = np.asarray(log_ns, float)
        if not self.mapped:
            return x
        inside = np.interp(x, self.log, self.stamp)
        before = self.stamp[0] + (x - self.log[0]) * self._rate
        after = self.stamp[-1] + (x - self.log[-1]) * self._rate
        return np.where(x < self.log[0], before, np.where(x > self.log[-1], after, inside))


@dataclass
class Goal:
    """One action goal as its feedback shows it."""

    device: str
    action: str
    uuid: str
    target: float | None = None
    samples: list[tuple[int, float]] = field(default_factory=list)  # (log ns, grams)
    phases: list[tuple[int, str]] = field(default_factory=list)  # (log ns, phase) at each change
    first_ns: int = 0
    last_ns: int = 0
    end_ns: int | None = None  # log time its status first said it ended

    @property
    def stop_ns(self) -> int:
        return self.end_ns if self.end_ns is not None else self.last_ns


@dataclass
class Dose:
    record: object  # dispense_msgs/msg/DoseRecord
    true_g: float | None = None
    goal: Goal | None = None


@dataclass
class Run:
    topics: dict[str, int]
    doses: list[Dose]
    goals: list[Goal]
    weights: dict[str, list[tuple[int, float]]]  # device -> (log ns, grams)
    calibrations: list[dict]
    statuses: dict[str, object]  # prescription id -> its last PrescriptionStatus
    clock: CellClock


def _feedback_values(feedback) -> tuple[str, float | None, float | None]:
    """(phase, amount, target) of any of the cell's action feedbacks."""
    if hasattr(feedback, "phase_name"):
        return feedback.phase_name or str(feedback.phase), feedback.grams, feedback.target_g
    return "moving", None, None  # the lift's feedback is a position, not a phase


def _calibration_dict(msg) -> dict:
    return {"herb": msg.herb, "method": msg.method, "coefficients": list(msg.coefficients),
            "r_squared": msg.r_squared, "samples": msg.samples, "widths_mm": list(msg.widths_mm),
            "grams": list(msg.grams), "params_json": msg.params_json}


def load_run(bag_path) -> Run:
    reader = BagReader(bag_path)
    records: dict[str, object] = {}
    truth: dict[str, float] = defaultdict(float)
    goals: dict[tuple[str, str], Goal] = {}
    weights: dict[str, list] = defaultdict(list)
    stamp_pairs = []
    calibrations: dict[tuple[str, str], dict] = {}
    statuses: dict[str, object] = {}
    undecodable = set()
    for m in reader.messages(deserialize=True):
        msg = m.message
        if msg is None:
            if m.type.startswith("dispense_msgs/"):
                undecodable.add(m.type)
            continue
        if m.type == "dispense_msgs/msg/DoseRecord":
            records[msg.dose_id] = msg  # a latched record seen again replaces itself
        elif m.type == "dispense_msgs/msg/SimTruth":
            if msg.dose_id and DELIVERED.match(msg.destination):
                truth[msg.dose_id] += msg.true_g
        elif m.type == "dispense_msgs/msg/WeightReading":
            weights[m.topic.rsplit("/", 1)[0].strip("/")].append((m.log_time_ns, msg.grams))
            stamp_pairs.append((m.log_time_ns, _ns(msg.header.stamp)))
        elif m.type == "dispense_msgs/msg/PrescriptionStatus":
            if not about_a_copy(msg) or msg.prescription_id not in statuses:
                statuses[msg.prescription_id] = msg
        elif m.type == "dispense_msgs/msg/ClawCalibration":
            calibrations[(msg.herb, msg.method)] = _calibration_dict(msg)
        elif (fb := FEEDBACK_TOPIC.match(m.topic)) and m.type.endswith("_FeedbackMessage"):
            uuid = bytes(msg.goal_id.uuid).hex()
            goal = goals.get((fb["device"], uuid))
            if goal is None:
                goal = goals[(fb["device"], uuid)] = Goal(fb["device"], fb["action"], uuid,
                                                          first_ns=m.log_time_ns)
            phase, amount, target = _feedback_values(msg.feedback)
            goal.last_ns = m.log_time_ns
            if target is not None:
                goal.target = target
            if amount is not None:
                goal.samples.append((m.log_time_ns, amount))
            if not goal.phases or goal.phases[-1][1] != phase:
                goal.phases.append((m.log_time_ns, phase))
        elif (st := STATUS_TOPIC.match(m.topic)) and m.type == "action_msgs/msg/GoalStatusArray":
            for s in msg.status_list:
                goal = goals.get((st["device"], bytes(s.goal_info.goal_id.uuid).hex()))
                if goal is not None and goal.end_ns is None and s.status in GOAL_ENDED:
                    goal.end_ns = m.log_time_ns
    if undecodable:
        raise ValueError(f"cannot decode {', '.join(sorted(undecodable))}: dispense_msgs is not "
                         "importable (source install/setup.bash)")
    ordered = sorted(goals.values(), key=lambda g: g.first_ns)
    doses = [Dose(r, truth.get(r.dose_id)) for r in records.values()]
    _match_goals(doses, ordered)
    return Run(reader.message_counts, doses, ordered, dict(weights), list(calibrations.values()),
               statuses, CellClock(stamp_pairs))


def _match_goals(doses: list[Dose], goals: list[Goal]) -> None:
    """Pair each dose record with its goal's feedback. Feedback names no dose, but a device runs
    one goal at a time and the master records its doses in the order they end, so the n-th
    record of a device belongs to its n-th goal with the same target."""
    free: dict[str, list[Goal]] = defaultdict(list)
    for g in goals:
        free[g.device].append(g)
    for d in doses:
        candidates = free[device_of(d.record.device)]
        for g in candidates:
            if g.target is not None and abs(g.target - d.record.target_g) < 1e-6:
                d.goal = g
                candidates.remove(g)
                break


# ---------------------------------------------------------------------------------------------
# Plots

def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _dose_error(d: Dose, use_truth: bool) -> float:
    r = d.record
    return (d.true_g if use_truth else r.measured_g) - r.target_g


def plot_errors(doses: list[Dose], use_truth: bool, title: str, path: Path) -> Path:
    """Powder paper Fig. 32 for one kind of device: mean and max absolute error per target weight,
    and per medicine, with the tolerance."""
    source = "true" if use_truth else "measured"
    by_target, by_medicine = defaultdict(list), defaultdict(list)
    tolerance_at, tolerance_of = defaultdict(list), defaultdict(list)
    for d in doses:
        e = abs(_dose_error(d, use_truth))
        by_target[round(d.record.target_g, 3)].append(e)
        tolerance_at[round(d.record.target_g, 3)].append(d.record.tolerance_g)
        by_medicine[d.record.medicine].append(e)
        tolerance_of[d.record.medicine].append(d.record.tolerance_g)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    targets = sorted(by_target)
    a.plot(targets, [max(by_target[t]) for t in targets], "r-o", label="max error")
    a.plot(targets, [np.mean(by_target[t]) for t in targets], "b-o", label="mean absolute error")
    a.plot(targets, [min(tolerance_at[t]) for t in targets], "k--", label="tolerance")
    a.set_ylim(bottom=0)
    a.set_xlabel("target (g)")
    a.set_ylabel(f"|{source} − target| (g)")
    a.set_title(f"{title}: error per target")
    a.legend()
    medicines = sorted(by_medicine)
    x = np.arange(len(medicines))
    b.bar(x, [np.mean(by_medicine[m]) for m in medicines], color="tab:blue", label="mean absolute error")
    b.plot(x, [max(by_medicine[m]) for m in medicines], "r_", markersize=18, mew=2, label="max error")
    b.plot(x, [min(tolerance_of[m]) for m in medicines], "k_", markersize=24, mew=1, label="tolerance")
    b.set_xticks(x, medicines, rotation=30, ha="right", fontsize=8)
    b.set_ylabel(f"|{source} − target| (g)")
    b.set_title(f"{title}: error per medicine")
    b.legend(fontsize=8)
    return _save(fig, path)


def dose_curve(run: Run, d: Dose) -> tuple[np.ndarray, np.ndarray, str]:
    """(seconds since the goal's first feedback, grams, source) of one dose's weight curve: the
    device's weight telemetry during its goal, else the feedback's own readings."""
    g = d.goal
    readings = [(t, w) for t, w in run.weights.get(g.device, ()) if g.first_ns <= t <= g.stop_ns]
    source = "weight telemetry"
    if len(readings) < 2:
        readings, source = g.samples, "action feedback"
    log = np.array([t for t, _ in readings], float)
    t0 = run.clock.ns([g.first_ns])[0]
    return (run.clock.ns(log) - t0) / 1e9, np.array([w for _, w in readings], float), source


def _phase_spans(goal: Goal, clock: CellClock, origin_ns: float) -> list[tuple[str, float, float]]:
    """(phase, start s, end s) of each phase of a goal, relative to origin_ns on the cell clock."""
    times = clock.ns([t for t, _ in goal.phases] + [goal.stop_ns])
    return [(name, (times[i] - origin_ns) / 1e9, (times[i + 1] - origin_ns) / 1e9)
            for i, (_, name) in enumerate(goal.phases)]


def plot_dose(run: Run, d: Dose, path: Path) -> tuple[Path, Switch | None, str]:
    r, g = d.record, d.goal
    t, grams, source = dose_curve(run, d)
    t0 = run.clock.ns([g.first_ns])[0]
    spans = _phase_spans(g, run.clock, t0)
    discharge = [(a, b) for name, a, b in spans if name == "discharging"]
    switch = None
    if discharge:
        inside = (t >= discharge[0][0]) & (t <= discharge[-1][1])
        fine_from_s = getattr(r, "fine_from_s", 0.0)  # absent from records of older bags
        switch = (recorded_switch(t[inside], grams[inside], discharge[0][0] + fine_from_s) if fine_from_s > 0
                  else detect_switch(t[inside], grams[inside]))
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for a, b in discharge:
        ax.axvspan(a, b, color="0.92", zorder=0)
    ax.plot(t, grams, "-", color="tab:blue", lw=1.2, label=f"reading ({source})")
    fb = np.array(g.samples, float)
    if len(fb) and source != "action feedback":
        ax.plot((run.clock.ns(fb[:, 0]) - t0) / 1e9, fb[:, 1], ".", color="tab:orange", ms=3,
                label="action feedback")
    ax.axhline(r.target_g, color="k", ls="--", lw=1, label=f"target {r.target_g:.2f} g")
    ax.axhspan(r.target_g - r.tolerance_g, r.target_g + r.tolerance_g, color="tab:green", alpha=0.12,
               label=f"tolerance ±{r.tolerance_g:.2f} g")
    if switch:
        ax.axvline(switch.t, color="tab:red", lw=1)
        ax.annotate(f"coarse→fine {switch.t:.1f} s\n{switch.coarse_g_per_s:.2f}→{switch.fine_g_per_s:.3f} g/s",
                    (switch.t, r.target_g * 0.5), color="tab:red", fontsize=8, xytext=(4, 0),
                    textcoords="offset points")
    ax.set_xlabel(f"time since goal start ({run.clock.label}, s)")
    ax.set_ylabel("grams on the load cell")
    ax.set_title(f"{r.dose_id}: {r.medicine} on {device_of(r.device)}", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, path), switch, source


def plot_timeline(run: Run, path: Path) -> Path:
    """Gantt of every goal's phases, one row per device."""
    origin = run.clock.ns([run.goals[0].first_ns])[0]
    devices = sorted({g.device for g in run.goals})
    names = sorted({name for g in run.goals for _, name in g.phases})
    colours = {n: plt.cm.tab20(i % 20) for i, n in enumerate(names)}
    fig, ax = plt.subplots(figsize=(11, 1.8 + 0.5 * len(devices) + 0.25 * (len(names) // 5)))
    for row, dev in enumerate(devices):
        for g in (g for g in run.goals if g.device == dev):
            for name, a, b in _phase_spans(g, run.clock, origin):
                ax.broken_barh([(a, max(b - a, 1e-3))], (row - 0.35, 0.7), color=colours[name])
    ax.set_yticks(range(len(devices)), devices)
    ax.invert_yaxis()
    ax.set_xlabel(f"time since the first goal ({run.clock.label}, s)")
    ax.legend(handles=[Patch(color=colours[n], label=n) for n in names],
              fontsize=7, ncol=min(len(names), 5), loc="upper center", bbox_to_anchor=(0.5, -0.18))
    ax.set_title("device timeline from action feedback phases")
    return _save(fig, path)


def _relation(cal: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """(widths, grams) of a method's fitted relation: the stored model when params_json holds
    one (claw_cell_node.calibration.model_from_dict), else eq. 2's coefficients w = a g + b."""
    from claw_cell_node.calibration import model_from_dict

    grams = np.asarray(cal.get("grams") or [], float)
    targets = [r[2] for r in cal.get("results", []) if len(r) > 2]
    top = max([*grams, *targets, 1.0])
    axis = np.linspace(0.0, top * 1.15, 60)
    try:
        model = model_from_dict(json.loads(cal.get("params_json") or "null"))
        return np.array([model.width_for(g) for g in axis]), axis
    except (TypeError, KeyError, ValueError, AttributeError):
        pass
    coefficients = cal.get("coefficients") or []
    if len(coefficients) == 2:
        a, b = coefficients
        return a * axis + b, axis
    return None


def plot_calibration(herb: str, cals: list[dict], path: Path) -> Path:
    """Herb paper Fig. 11 for one herb: a panel per method, grams against claw width; the line is
    the method's relation, circles the grasps it was fitted to, asterisks its retrieval results."""
    fig, axes = plt.subplots(1, len(cals), figsize=(3.6 * len(cals), 3.4), squeeze=False)
    for ax, cal in zip(axes[0], cals):
        ax.plot(cal.get("widths_mm") or [], cal.get("grams") or [], "o", mfc="none", color="tab:blue",
                label="fit data")
        results = np.asarray(cal.get("results") or [], float)
        if len(results):
            ax.plot(results[:, 0], results[:, 1], "*", color="tab:red", label="retrieval results")
        relation = _relation(cal)
        if relation is not None:
            ax.plot(*relation, "-", color="k", lw=1, label="fitted relation")
        r2 = cal.get("r_squared")
        ax.set_title(f"{cal['method']}" + (f"  R²={r2:.3f}" if r2 is not None else ""), fontsize=9)
        ax.set_xlabel("claw width (mm)")
        ax.set_ylabel("grams")
        ax.set_xlim(0, 140)
        ax.legend(fontsize=7)
    fig.suptitle(f"claw calibration: {herb}", fontsize=10)
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------
# HTML

_STYLE = """body{font-family:sans-serif;margin:2em;max-width:80em}table{border-collapse:collapse}
td,th{border:1px solid #bbb;padding:2px 6px;font-size:90%}td.num{text-align:right}
.skipped{color:#a60}.bad{color:#b00;font-weight:bold}img{max-width:100%}"""


def _table(header: list[str], rows: list[list], numeric: set[int] = frozenset()) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td class='num'>{c}</td>" if i in numeric else f"<td>{c}</td>"
                         for i, c in enumerate(row)) + "</tr>"
        for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _img(path: Path, out_html: Path, alt: str) -> str:
    rel = path.relative_to(out_html.parent).as_posix()
    return f"<p><img src='{html.escape(rel)}' alt='{html.escape(alt)}'></p>"


def _skipped(reason: str) -> str:
    return f"<p class='skipped'>Skipped: {html.escape(reason)}</p>"


def _g(value: float | None) -> str:
    return "" if value is None else f"{value:.2f}"


def _dose_table(run: Run, origin_s: float) -> str:
    rows = []
    for d in run.doses:
        r = d.record
        reference = d.true_g if d.true_g is not None else r.measured_g
        err = reference - r.target_g
        within = "yes" if r.within_tolerance else "<span class='bad'>NO</span>"
        true_within = "" if d.true_g is None else ("yes" if abs(err) <= r.tolerance_g + 1e-9
                                                    else "<span class='bad'>NO</span>")
        rows.append([html.escape(r.dose_id), html.escape(r.medicine), _g(r.target_g), _g(r.measured_g),
                     _g(d.true_g), f"{err:+.2f}", _g(r.tolerance_g), within, true_within,
                     html.escape(device_of(r.device)), f"{_ns(r.start) / 1e9 - origin_s:.1f}",
                     f"{r.device_time_s:.1f}", str(r.grasps) if r.grasps else "",
                     html.escape(r.error_text or ("OK" if r.outcome == 0 else str(r.outcome)))])
    return _table(["dose", "medicine", "target g", "measured g", "true g", "error g", "tolerance g",
                   "within (measured)", "within (true)", "device", "start (cell clock, s)",
                   "device time (s)", "grasps", "outcome"], rows, {2, 3, 4, 5, 6, 10, 11, 12})


def _load_calibration_json(path) -> list[dict]:
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, list) or not all(isinstance(c, dict) and "herb" in c and "method" in c
                                             for c in data):
        raise ValueError(f"{path}: must be a list of calibrations with herb, method, widths_mm, grams")
    return data


def make_report(bag_path, out_html, calibration_json=None) -> list[Path]:
    """Write the report of a bag to out_html (PNGs in <out>_files/); returns the PNG paths."""
    out_html = Path(out_html)
    run = load_run(bag_path)
    calibrations = run.calibrations + (_load_calibration_json(calibration_json) if calibration_json else [])
    files = out_html.parent / f"{out_html.stem}_files"
    files.mkdir(parents=True, exist_ok=True)
    pngs: list[Path] = []
    parts = [f"<h1>Dispensing report</h1><p>Bag <code>{html.escape(str(bag_path))}</code>; plot times on "
             f"the {run.clock.label}"
             + (" (the devices' stamps: simulated time on a simulated cell)" if run.clock.mapped else
                " (the bag has no stamped weight readings)") + ".</p>"]
    parts.append("<h2>Topics</h2>" + _table(["topic", "messages"],
                                            [[html.escape(t), str(n)] for t, n in sorted(run.topics.items())],
                                            {1}))
    if run.statuses:
        parts.append("<h2>Prescriptions</h2>" + _table(
            ["prescription", "last state", "doses", "reason"],
            [[html.escape(pid), state_name(s.state),
              f"{s.done}/{s.total}", html.escape(reason_text(s))]
             for pid, s in run.statuses.items()]))

    parts.append("<h2>Doses</h2>")
    finished = [d for d in run.doses if d.record.outcome in (0, 1)]  # OK or out of tolerance
    if run.doses:
        origin = min(_ns(d.record.start) for d in run.doses) / 1e9
        parts.append(_dose_table(run, origin))
    else:
        parts.append(_skipped("the bag has no dose records (/dose_records)"))

    parts.append("<h2>Weighing error (powder paper Fig. 32)</h2>")
    with_truth = [d for d in finished if d.true_g is not None]
    use_truth = bool(finished) and len(with_truth) == len(finished)
    if finished:
        parts.append(f"<p>Error against the <b>{'true' if use_truth else 'measured'}</b> grams: "
                     + ("the simulation's ground truth for every dose." if use_truth else
                        f"ground truth for {len(with_truth)} of {len(finished)} doses, so the load "
                        "cells' readings are used.") + "</p>")
        for kind in sorted({kind_of(device_of(d.record.device)) for d in finished}):
            group = [d for d in finished if kind_of(device_of(d.record.device)) == kind]
            path = plot_errors(group, use_truth, kind, files / f"errors_{kind}.png")
            pngs.append(path)
            mean = np.mean([abs(_dose_error(d, use_truth)) for d in group])
            paper = PAPER_MEAN_ERROR.get(kind)
            parts.append(f"<p>{html.escape(kind)}: {len(group)} doses, mean absolute error "
                         f"{mean:.3f} g" + (f" ({html.escape(paper)})" if paper else "") + ".</p>"
                         + _img(path, out_html, f"errors {kind}"))
    else:
        parts.append(_skipped("no finished doses in the bag"))

    parts.append("<h2>Weight against time</h2>")
    plotted = [d for d in run.doses if d.goal is not None]
    if not run.doses:
        parts.append(_skipped("the bag has no dose records"))
    elif not plotted:
        parts.append(_skipped("no action feedback in the bag matches a dose (record the "
                              "*/_action/feedback topics)"))
    else:
        parts.append("<p>The coarse/fine switch is the one the dose record gives (fine_from_s); a record "
                     "without it has it detected from the weight curve, where the feed rate drops (grey: "
                     "the discharging phase).</p>")
        for i, d in enumerate(plotted[:MAX_DOSE_PLOTS]):
            path, switch, source = plot_dose(run, d, files / f"dose_{i:03d}.png")
            pngs.append(path)
            note = (f"switch at {switch.t:.1f} s" if switch else "no coarse/fine switch found")
            parts.append(f"<p>{html.escape(d.record.dose_id)} ({source}; {note})</p>"
                         + _img(path, out_html, d.record.dose_id))
        if len(plotted) > MAX_DOSE_PLOTS:
            parts.append(f"<p>{len(plotted) - MAX_DOSE_PLOTS} further doses are in the table, not plotted.</p>")
        unmatched = [d.record.dose_id for d in run.doses if d.goal is None]
        if unmatched:
            parts.append(f"<p class='skipped'>No feedback for {len(unmatched)} dose(s): "
                         f"{html.escape(', '.join(unmatched[:10]))}</p>")

    parts.append("<h2>Timeline</h2>")
    if run.goals:
        path = plot_timeline(run, files / "timeline.png")
        pngs.append(path)
        parts.append(_img(path, out_html, "timeline"))
    else:
        parts.append(_skipped("the bag has no action feedback (*/_action/feedback)"))

    parts.append("<h2>Claw calibration (herb paper Fig. 11)</h2>")
    if calibrations:
        by_herb = defaultdict(list)
        for cal in calibrations:
            by_herb[cal["herb"]].append(cal)
        for i, (herb, cals) in enumerate(sorted(by_herb.items())):
            path = plot_calibration(herb, cals, files / f"calibration_{i:02d}.png")
            pngs.append(path)
            parts.append(_img(path, out_html, f"calibration {herb}"))
    else:
        parts.append(_skipped("no ClawCalibration messages in the bag and no calibration JSON given"))

    out_html.write_text("<!DOCTYPE html><html><head><meta charset='utf-8'><title>Dispensing report"
                        f"</title><style>{_STYLE}</style></head><body>{''.join(parts)}</body></html>\n",
                        encoding="utf-8")
    return pngs

