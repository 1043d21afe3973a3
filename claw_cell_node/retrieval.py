"""The weigh-and-correct retrieval loop of herb paper Fig. 5, as pure logic over a small
driver-like interface (`ClawCell`).

For each packet: e = W_r - W_t on the pan. Within the threshold: pour into the packet. Too
light: grasp again with the width the model gives for the missing grams. Too heavy: the claw
takes back from the pan a quantity proportional to the excess, and carries it to the next
packet's pan (after the last packet it goes back to the drawer). A "grasp" below is one claw
cycle, from the drawer or from the pan.

`PAPER` is the loop as the paper runs it (+-2 g). `OURS` keeps the same decisions and the same
claw mechanism but (a) updates the width model after every grasp from the pan readings, (b)
accepts at +-0.8 g, and pours a light packet rather than grasp when even the narrowest opening
is expected to overshoot by more than the packet is short, (c) lets the pan settle while the arm
travels back over the drawer (`weigh(park_over=...)`), and (d) pours while the arm fetches the
next portion or closes the drawer (`pour(wait=False)`): once a packet's pour has begun, the claw
grasps the next packet's first portion (`prefetch`), which that packet then weighs first. (c)
and (d) only overlap the pan with the arm: the claw still opens over an idle, level pan (the
firmware enforces it). How the host moves the platform and where it grasps (blended paths, scan
height, which ROI) belong to the `ClawCell` implementation.
"""
import contextlib
from dataclasses import dataclass, field
from typing import Callable, Protocol

from claw_cell_node.calibration import W_MIN_MM, GraspSample, WidthModel
from dispense_common import errors
from dispense_common.errors import DeviceError, FirmwareError


@dataclass
class Scan:
    """What the camera found for one grasp: target in the drawer frame and its features."""

    x: float
    y: float
    fill: float
    bed_mm: float


class ClawCell(Protocol):
    def now(self) -> float: ...
    def open_drawer(self, drawer: str) -> None: ...
    def close_drawer(self, drawer: str) -> None: ...
    def scan(self, drawer: str, width_mm: float) -> Scan: ...
    def grasp(self, drawer: str, scan: Scan, width_mm: float) -> None: ...
    def place(self) -> None: ...
    def weigh(self, park_over: str | None = None) -> float: ...
    def remove(self, grams: float) -> bool: ...
    def pour(self, packet: int, dose: str, wait: bool = True) -> None: ...
    def return_to(self, drawer: str) -> None: ...
    def settle_all(self) -> None: ...


@dataclass(frozen=True)
class Strategy:
    threshold_g: float = 2.0  # herb paper §3.2: +-2 g
    remove_gain: float = 1.0  # share of the excess the claw is asked to take back (Fig. 5: proportional)
    learn: bool = False  # update the width model from every grasp
    overlap: bool = False  # settle while parking over the drawer, pour while fetching
    # Pour a light packet when even the narrowest grasp is expected to overshoot the missing grams
    # by more than it is short (needs a model that predicts grams, as ours does).
    skip_futile: bool = False
    max_cycles: int = 8  # per packet, then the packet is poured as it is and flagged


PAPER = Strategy()
# +-0.8 g: the threshold at which ours kept every herb's average error under 0.5 g with the
# fewest grasps on dispensing seeds apart from the benchmark's (201-206: 0.7 / 0.8 / 1.0 g gave
# 0.39 / 0.42 / 0.55 g worst herb at 1.91 / 1.82 / 1.58 grasps per packet).
OURS = Strategy(threshold_g=0.8, learn=True, overlap=True, skip_futile=True)
# A drawer running out says so (the controller's EMPTY) only once its last piece is gone; before
# that each grasp brings up a few stray pieces. SCANT_GRASPS grasps in a row that each bring up
# less than SCANT_SHARE of the grams they were sized for end the packet as EMPTY, rather than
# pour it short or empty after max_cycles as if it were dispensed. On the full drawers of
# bench/herb.py (1332 grasps, every side and threshold) 8 grasps brought less than a quarter and
# never two in a row; a drawer holding 3.5 g ends its first packet at the third grasp. A drawer
# dug into craters where the camera keeps sending the claw yields as little, and is no more
# serviceable: the message says so too.
SCANT_SHARE = 0.25
SCANT_GRASPS = 3


@dataclass
class Grasp:
    """A portion in the claw, grasped at `scan` with `width_mm` for `missing_g`; `held` False when
    the claw came up empty (the firmware's GRASP_FAILED), which is a grasp all the same."""

    scan: Scan
    width_mm: float
    missing_g: float
    held: bool = True


@dataclass
class PacketResult:
    packet: int
    target_g: float
    reading_g: float  # pan reading when poured
    grasps: int  # claw cycles from the drawer
    removals: int  # claw cycles from the pan
    started: float
    finished: float  # 0 while the packet is being filled
    within: bool  # the reading was inside the threshold when poured

    @property
    def cycles(self) -> int:
        return self.grasps + self.removals


@dataclass
class HerbResult:
    drawer: str
    packets: list[PacketResult] = field(default_factory=list)
    samples: list[GraspSample] = field(default_factory=list)
    started: float = 0.0
    finished: float = 0.0


def dispense_herb(cell: ClawCell, drawer: str, target_g: float, packets: list[int], model: WidthModel,
                  strategy: Strategy = PAPER, dose: str = "") -> HerbResult:
    """Open the drawer, fill every packet with `target_g` of its herb, put back what the claw still
    holds, close the drawer."""
    out = HerbResult(drawer, started=cell.now())
    cell.open_drawer(drawer)
    try:
        carried = False  # the claw holds herbs taken back from the previous pan
        ahead = None  # the claw holds the next packet's first portion
        for n, packet in enumerate(packets):
            _, carried = fill_packet(cell, drawer, target_g, packet, model, strategy, dose, carried, out,
                                     prefetched=ahead)
            if n == len(packets) - 1:
                break
            ahead = prefetch(cell, drawer, target_g, model, strategy, out) if not carried else None
            # A packet ends once its pour has, as the claw cell node's goal does (its result says
            # the packet holds the herbs): beyond the prefetched grasp, the next waits for it.
            cell.settle_all()
        # The last packet's excess goes home and the drawer closes while the pan pours.
        if carried:
            cell.return_to(drawer)
    except BaseException:
        # A drawer left open blocks the arm; the packet's failure, not the close's, is the news.
        with contextlib.suppress(Exception):
            cell.close_drawer(drawer)
        raise
    cell.close_drawer(drawer)
    cell.settle_all()
    out.finished = cell.now()
    return out


def fill_packet(cell: ClawCell, drawer: str, target_g: float, packet: int, model: WidthModel,
                strategy: Strategy, dose: str, carried: bool, out: HerbResult,
                on_step: Callable[[str, PacketResult], None] = lambda step, result: None,
                prefetched: Grasp | None = None) -> tuple[PacketResult, bool]:
    """Fill one packet from the open drawer. `carried`: the claw holds what it took back from the
    previous packet's pan, which goes onto this pan first; `prefetched`: the claw holds this
    packet's first portion (`prefetch`), weighed as its first grasp. With `strategy.overlap` the
    pour is still running on return (`ClawCell.settle_all` waits for it). Returns the packet's
    result and whether the claw holds herbs taken back from its pan, for the next packet's pan or,
    after the last, the drawer (`ClawCell.return_to`). The result is appended to `out.packets`
    before the first step and kept current, so after a failure it says the grasps made and the
    last pan reading. A drawer that runs dry raises DeviceError EMPTY (see SCANT_GRASPS). For
    progress reports, `on_step(step, result)` is called before each grasp ("grasp") and removal
    ("remove") and after each weighing ("weighed")."""
    if carried and prefetched is not None:
        raise ValueError("the claw cannot carry herbs back from a pan and hold a new portion at once")
    result = PacketResult(packet, target_g, 0.0, 0, 0, cell.now(), 0.0, False)
    out.packets.append(result)
    if carried:
        cell.place()
        result.reading_g = cell.weigh(park_over=drawer if strategy.overlap else None)
        on_step("weighed", result)
        carried = False
    holding = False  # the claw holds what it took back from this packet's pan
    scant, scant_g = 0, 0.0  # grasps in a row that brought up next to nothing, and their grams
    while True:
        error = result.reading_g - target_g
        result.within = abs(error) <= strategy.threshold_g
        if result.within or result.cycles >= strategy.max_cycles or \
                (strategy.skip_futile and error < 0 and _smallest_grasp_g(model) - (-error) > -error):
            if prefetched is not None:  # a packet that needs no grasp: the portion goes home
                cell.return_to(drawer)
                result.grasps += 1
            break
        if holding:  # the claw must be empty to grasp or scoop again: the excess goes home
            cell.return_to(drawer)
            holding = False
        if error < 0:
            on_step("grasp", result)
            before = result.reading_g
            grasp = prefetched if prefetched is not None else _grasp(cell, drawer, -error, model, strategy, out)
            prefetched = None
            result.reading_g = _weigh(cell, drawer, grasp, before, model, strategy, out)
            result.grasps += 1
            on_step("weighed", result)
            gain = result.reading_g - before
            scant, scant_g = (scant + 1, scant_g + gain) if gain < SCANT_SHARE * -error else (0, 0.0)
            if scant >= SCANT_GRASPS:
                raise DeviceError(errors.EMPTY, f"{drawer} yields next to nothing: {scant} grasps in a row brought "
                                                f"up {scant_g:.1f} g between them; it is empty or nearly so (or its "
                                                "herbs lie heaped out of the claw's reach: rake it level, then record "
                                                "what it holds with dispense count-stock)")
        else:
            # Whether the claw holds herbs is the controller's word, not the pan's drop: a
            # fragment the scale's 0.1 g step hides is still in the jaws.
            on_step("remove", result)
            holding = cell.remove(strategy.remove_gain * error)
            result.reading_g = cell.weigh()
            result.removals += 1
            on_step("weighed", result)
    cell.pour(packet, dose, wait=not strategy.overlap)
    result.finished = cell.now()
    return result, holding


def prefetch(cell: ClawCell, drawer: str, target_g: float, model: WidthModel, strategy: Strategy,
             out: HerbResult) -> Grasp | None:
    """With `strategy.overlap`, once a packet's pour has begun and the claw is empty: grasp the
    next packet's first portion (for `target_g`) while the pan pours, for `fill_packet(prefetched=)`.
    None without the overlap. A drawer left before that packet comes takes the portion back
    (`ClawCell.return_to`)."""
    if not strategy.overlap:
        return None
    return _grasp(cell, drawer, target_g, model, strategy, out)


def _grasp(cell, drawer, missing_g, model, strategy, out) -> Grasp:
    """Scan and grasp for `missing_g`."""
    scan = cell.scan(drawer, model.width_for(missing_g))
    features = {"fill": scan.fill, "bed_mm": scan.bed_mm, "x_mm": scan.x, "y_mm": scan.y}
    width = model.width_for(missing_g, features)
    try:
        cell.grasp(drawer, scan, width)
    except (FirmwareError, DeviceError) as exc:  # the firmware in process, or a driver over serial
        if exc.code != errors.GRASP_FAILED:
            raise
        _learn(model, GraspSample(width, 0.0, missing_g, scan.fill, scan.bed_mm), strategy, out)
        return Grasp(scan, width, missing_g, held=False)
    return Grasp(scan, width, missing_g)


def _weigh(cell, drawer, grasp: Grasp, reading, model, strategy, out) -> float:
    """Place the grasped portion on the pan and weigh it. Returns the new reading."""
    if not grasp.held:
        return reading
    cell.place()
    new = cell.weigh(park_over=drawer if strategy.overlap else None)
    _learn(model, GraspSample(grasp.width_mm, new - reading, grasp.missing_g, grasp.scan.fill, grasp.scan.bed_mm),
           strategy, out)
    return new


def _smallest_grasp_g(model: WidthModel) -> float:
    """Grams the model expects from the narrowest opening (0 if it cannot say)."""
    predict = getattr(model, "predict", None)
    return float(predict(W_MIN_MM)) if predict is not None else 0.0


def _learn(model: WidthModel, sample: GraspSample, strategy: Strategy, out: HerbResult) -> None:
    out.samples.append(sample)
    if strategy.learn:
        model.update(sample)
