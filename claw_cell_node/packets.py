"""One herb into one packet, as the claw cell node's action fill_packet_with_herb serves it. Pure:
no ROS; the node adapts goals, results and its calibration services to it.

On a herb's first packet (or another drawer than the one open): check the pan is empty, read the
drawer's tag, open the drawer. Then the retrieval loop (claw_cell_node.retrieval) fills the
packet. On the herb's last packet: put back what the claw still holds, close the drawer, and
store the herb's refined calibration. Every packet's result names the tag of its drawer.

After any failure or a cancel: put back what the claw holds, close the drawer and weigh the pan.
A herb whose next packet does not come (the rest were cancelled, or failed before they were
sent, or the master stopped) is put away the same way between goals (`put_away`), so that its
drawer does not stand open, and its refined calibration is stored as after a last packet.
Herbs weighed onto the pan stay there, as a shelf keeps in its spoon the powder of a dose that
failed: poured, they would make a short packet look like a dispensed one. A drawer run empty
mid-packet ends the same way (EMPTY). The result counts those grams and the grasps made, and
says where the herbs are; a pan (or claw) left holding herbs is kept in `stranded` until it is
seen empty again (`recheck`), and the cell serves no packet meanwhile.

A dose id already answered is answered again, never dispensed twice; one the journal says was
started before the node restarted is refused as of unknown outcome.
"""
import dataclasses
import threading
import time
from typing import Callable

from claw_cell_node import calibration
from claw_cell_node.cell import OUR_MOTION, PAPER_MOTION, DriverClawCell, Locate
from claw_cell_node.retrieval import OURS, PAPER, Grasp, HerbResult, fill_packet, prefetch
from dispense_common import errors
from dispense_common.errors import DeviceError, FirmwareError
from dispense_common.journal import is_dose_id
from master_node.formulary import DEFAULT_PACKETS

# The action's result codes beyond the controller's (dispense_msgs/action/FillPacketWithHerb).
DEVICE_FAULT, INVALID_GOAL, VISION_FAILED, OUTCOME_UNKNOWN = 50, 53, 54, 55
# Its feedback phases that this module reports.
PHASE_OPENING_DRAWER, PHASE_CHECKING_TAG, PHASE_GRASPING, PHASE_WEIGHING, PHASE_CORRECTING, PHASE_POURING, \
    PHASE_CLOSING_DRAWER = 0, 1, 3, 4, 5, 6, 8
STEP_PHASES = {"grasp": PHASE_GRASPING, "weighed": PHASE_WEIGHING, "remove": PHASE_CORRECTING}  # retrieval's
# assumption: the pan's reading drifts well under half a gram between packets (TAL220 + HX711),
# so more than that is herb a failed packet left behind.
PAN_EMPTY_G = 0.5


@dataclasses.dataclass(frozen=True)
class PacketRequest:
    dose_id: str
    herb: str  # the medicine's name, for messages
    herb_code: str
    drawer: str
    expected_tag: str
    target_g: float
    threshold_g: float
    packet_index: int
    first_packet: bool
    last_packet: bool
    method: str  # claw calibration: one of calibration.METHODS


@dataclasses.dataclass
class PacketOutcome:
    error_code: int = 0
    error_msg: str = ""
    measured_g: float = 0.0
    grasps: int = 0
    device_time_s: float = 0.0
    container_tag: str = ""
    poured: bool = False  # the packet holds what was weighed for it


@dataclasses.dataclass
class _Herb:
    herb: str  # its name, for messages
    drawer: str
    tag: str  # the drawer's tag, read as it opened
    cell: DriverClawCell
    result: HerbResult
    code: str  # the herb's code, for its calibration
    model: calibration.WidthModel | None = None  # ours, as its last packet refined it: stored once it is put away
    carried: bool = False  # the claw holds what it took back from the last pan
    prefetched: Grasp | None = None  # the claw holds the next packet's first portion


class PacketFiller:
    """The claw cell's packets over its driver. `model_for(herb_code, method)` gives the herb's
    width model (raising DeviceError when it has none), `store_model(herb_code, model)` keeps a
    refined one; `journal` is the node's dose journal; `log(level, text)` its logger."""

    def __init__(self, driver, locate: Locate, slots: dict, journal, model_for: Callable,
                 store_model: Callable, log: Callable[[str, str], None], holders: int = DEFAULT_PACKETS):
        self.driver = driver
        self.locate = locate
        self.slots = slots
        self.holders = holders  # packet holders on the turntable: packets 0 .. holders - 1
        self.journal = journal
        self.model_for = model_for
        self.store_model = store_model
        self.log = log
        self.herb: _Herb | None = None  # the herb in progress, its drawer open
        # What a failure left where it must not stay ("pan", "claw"): reason -> what to do about it.
        self.stranded: dict[str, str] = {}
        self._finished: dict[str, PacketOutcome] = {}
        self._filling = False
        self._last_end = time.monotonic()

    def idle_s(self) -> float:
        """Wall seconds since the last packet's goal ended; 0 while one is being filled."""
        return 0.0 if self._filling else time.monotonic() - self._last_end

    def fill(self, req: PacketRequest, cancel: threading.Event,
             feedback: Callable[..., None] = lambda phase, grasps=0, grams=0.0: None) -> PacketOutcome:
        self._filling = True
        try:
            return self._fill(req, cancel, feedback)
        finally:
            self._last_end = time.monotonic()
            self._filling = False

    def _fill(self, req: PacketRequest, cancel: threading.Event, feedback: Callable[..., None]) -> PacketOutcome:
        if req.dose_id in self._finished:  # a resent goal: answer, never dispense twice
            return self._finished[req.dose_id]
        if req.dose_id in self.journal:
            return PacketOutcome(error_code=OUTCOME_UNKNOWN, error_msg=(
                f"{req.dose_id} was started before the claw cell's node restarted; whether it "
                "reached the packet is unknown, so it is not dispensed again: check the packet"))
        start_t = self._status_t()
        out = PacketOutcome()
        try:
            # A threshold as large as the target would pass an empty packet as within it.
            if req.method not in calibration.METHODS or req.drawer not in self.slots \
                    or not 0 < req.threshold_g < req.target_g or not is_dose_id(req.dose_id) \
                    or not 0 <= req.packet_index < self.holders:
                raise DeviceError(INVALID_GOAL, f"goal {req.dose_id!r} for {req.drawer!r} packet {req.packet_index} "
                                                f"(method {req.method!r}, {req.target_g} g within {req.threshold_g} g) "
                                                f"is not one this cell can serve (packets 0 to {self.holders - 1})")
            if self.herb is not None and (req.first_packet or self.herb.drawer != req.drawer):
                # The last herb's last packet never came here (it failed before it was sent): put it
                # away before another drawer opens, and serve only if the claw let go of its pieces.
                self.put_away()
            if self.stranded:
                raise DeviceError(DEVICE_FAULT, "not dispensed: " + "; ".join(self.stranded.values()))
            model = self.model_for(req.herb_code, req.method)
            self.journal.start(req.dose_id)
            ours = req.method == "ours"
            strategy = OURS if ours else PAPER
            # The goal's threshold is what the pharmacy accepts; ours aims tighter inside it.
            strategy = dataclasses.replace(strategy, threshold_g=min(req.threshold_g, strategy.threshold_g)
                                           if ours else req.threshold_g)
            if self.herb is None:
                self._check_pan_empty(req)
                feedback(PHASE_CHECKING_TAG)
                tag = self.driver.read_tag(req.drawer)
                out.container_tag = tag
                if req.expected_tag and tag != req.expected_tag:
                    raise DeviceError(errors.TAG_MISMATCH, f"{req.drawer}: expected drawer tag "
                                                           f"{req.expected_tag!r} ({req.herb}), found {tag!r}")
                # One cell adapter per herb: it remembers where the claw has closed in this drawer.
                cell = DriverClawCell(self.driver, self.locate, self.slots, OUR_MOTION if ours else PAPER_MOTION)
                self.herb = _Herb(req.herb, req.drawer, tag, cell, HerbResult(req.drawer), req.herb_code)
                feedback(PHASE_OPENING_DRAWER)
                cell.cancel = cancel
                cell.open_drawer(req.drawer)
            herb = self.herb
            out.container_tag = herb.tag
            cell, cell.cancel = herb.cell, cancel
            herb.model = model if ours else None
            prefetched, herb.prefetched = herb.prefetched, None
            packet, herb.carried = fill_packet(
                cell, herb.drawer, req.target_g, req.packet_index, model, strategy, req.dose_id, herb.carried,
                herb.result, on_step=lambda step, r: feedback(STEP_PHASES[step], r.grasps, r.reading_g),
                prefetched=prefetched)
            try:  # while the pan pours: the next packet's first portion, or the drawer put away
                if req.last_packet:
                    cell.leave_drawer(herb.drawer, put_back=herb.carried)
                elif not herb.carried:
                    herb.prefetched = self._prefetch(herb, req, model, strategy)
            finally:
                # The pour first: once it has ended the packet holds what was weighed, whatever the
                # arm beside it (a park, the next portion's grasp, the drawer's close) fails with.
                cell.settle("pan")
                out.poured = True
                out.measured_g = packet.reading_g
                out.grasps = packet.grasps
            feedback(PHASE_POURING, packet.grasps, packet.reading_g)
            if req.last_packet:
                feedback(PHASE_CLOSING_DRAWER, packet.grasps, packet.reading_g)
            cell.settle_all()
            if req.last_packet:
                self.herb = None
                self._store(herb)
        except (DeviceError, FirmwareError) as exc:
            out.error_code = exc.code if exc.code < DEVICE_FAULT or exc.code in (VISION_FAILED, INVALID_GOAL) \
                else DEVICE_FAULT
            out.error_msg = f"claw cell, {req.herb} packet {req.packet_index}: {exc}"
            self._after_failure(req, out)
        except Exception as exc:  # a defect of ours, not the device's: still make it safe and answer
            out.error_code = DEVICE_FAULT
            out.error_msg = f"claw cell, {req.herb} packet {req.packet_index}: internal error {exc!r}"
            self.log("error", out.error_msg)
            self._after_failure(req, out)
        out.device_time_s = max(0.0, self._status_t() - start_t)
        self._finished[req.dose_id] = out
        return out

    def _prefetch(self, herb: _Herb, req: PacketRequest, model, strategy) -> Grasp | None:
        """The next packet's first portion, grasped while this packet pours (its packets of one
        herb have one target). A grasp that fails is the next packet's to meet again and report:
        this packet is poured whatever the arm does."""
        try:
            return prefetch(herb.cell, herb.drawer, req.target_g, model, strategy, herb.result)
        except (DeviceError, FirmwareError) as exc:
            self.log("warning", f"{req.herb}: the next packet's portion, grasped while packet "
                                f"{req.packet_index} pours, failed: {exc}")
            return None

    def _check_pan_empty(self, req: PacketRequest) -> None:
        # What a failed packet left on the pan must not go into another herb's packet, nor a test
        # weight a scale check left there.
        left = self.driver.weigh().grams
        if left > PAN_EMPTY_G:
            what = f"{left:.1f} g before a packet (herbs an earlier failure left, or a scale check's test weight)"
            self.stranded["pan"] = pan_text(what)
            raise DeviceError(DEVICE_FAULT, f"the pan holds {what}; empty it before dispensing {req.herb}")

    def recheck(self) -> dict[str, str]:
        """Between goals: which of the `stranded` conditions are mended now (reason: how that was
        seen); they are dropped from it. Raises DeviceError when the controller cannot tell."""
        mended = {}
        if "pan" in self.stranded:
            grams = self.driver.weigh().grams
            if grams <= PAN_EMPTY_G:
                mended["pan"] = f"claw cell: the pan weighs {grams:.1f} g, empty again"
        if "claw" in self.stranded and self.driver.status().holding == 0:
            mended["claw"] = "claw cell: the claw holds no herbs again"
        for reason in mended:
            del self.stranded[reason]
        return mended

    def _after_failure(self, req: PacketRequest, out: PacketOutcome) -> None:
        """Make the cell safe, then say what the packet weighed and where it is."""
        herb = self.herb
        packet = herb.result.packets[-1] if herb is not None and herb.result.packets else None
        if packet is not None and packet.packet != req.packet_index:
            packet = None  # this packet's loop never began
        self._make_safe(req.dose_id)
        try:
            holding = self._claw_left_holding(req.herb, req.drawer)
        except DeviceError:
            holding = 0  # the controller does not answer: the packet's own error says so
        if holding:
            out.error_msg += f"; the claw still holds {holding} pieces of {req.herb}"
        if packet is None:
            return
        out.grasps = packet.grasps
        if not out.poured:
            try:
                grams = self.driver.weigh().grams
            except DeviceError as exc:
                grams = packet.reading_g  # its last reading: nothing has left the pan since
                out.error_msg += f"; the pan could not be weighed again ({exc})"
            # Herbs weighed onto the pan and gone from it went into the packet: only its pour empties
            # the pan (a removal takes back the excess alone), even when the failure came before
            # the pour's end was seen (a status read while it poured).
            if packet.reading_g > PAN_EMPTY_G >= grams:
                out.poured, out.measured_g = True, packet.reading_g
        if out.poured:
            out.error_msg += f"; packet {req.packet_index} holds the {out.measured_g:.1f} g weighed for it"
            return
        # Before this packet has weighed herbs onto the pan, a reading within the empty pan's band is
        # the load cell's noise, not grams of the packet.
        if grams > PAN_EMPTY_G or packet.reading_g > 0:
            out.measured_g = max(grams, 0.0)
        if grams > PAN_EMPTY_G:
            out.error_msg += (f"; {grams:.1f} g of {req.herb} weighed for it are on the pan, not in packet "
                              f"{req.packet_index}: take them off the pan by hand")
            self.stranded["pan"] = pan_text(f"{grams:.1f} g of {req.herb} that {req.dose_id} did not pour")

    def put_away(self) -> str:
        """Between goals, when the herb in progress is to get no more packets: put back what the
        claw holds and close its drawer. Returns that drawer, "" if none was open. Raises
        DeviceError when the controller cannot tell what the claw still holds."""
        if self.herb is None:
            return ""
        herb = self.herb
        self._make_safe(f"the last packet from {herb.drawer}")
        self._claw_left_holding(herb.herb, herb.drawer)
        # Its packets were dispensed as any other's: what they taught the model is kept.
        self._store(herb)
        return herb.drawer

    def _store(self, herb: _Herb) -> None:
        if herb.model is not None:
            self.store_model(herb.code, herb.model)

    def _claw_left_holding(self, herb: str, drawer: str) -> int:
        """Pieces the claw still holds once it has tried to put them back; any stop the cell."""
        holding = self.driver.status().holding
        if holding:
            self.stranded["claw"] = (f"claw cell: the claw holds {holding} pieces of {herb} it could not put "
                                     f"back into {drawer}: take them out of the claw; the cell serves again "
                                     "once it holds none")
        return holding

    def _status_t(self) -> float:
        try:
            return self.driver.status().t
        except DeviceError:
            return 0.0

    def _make_safe(self, after: str) -> None:
        """Put back what the claw holds and close the drawer (`after`: what ended, for the log)."""
        if self.herb is None:
            return
        drawer = self.herb.drawer
        try:
            for exc in self.herb.cell.wait_idle():
                if not isinstance(exc, (DeviceError, FirmwareError)):
                    raise exc
                self.log("warning", f"after {after}, a command still running ended: {exc}")
            for step in (lambda: self.driver.return_to_drawer(drawer), lambda: self.driver.close_drawer(drawer)):
                try:
                    step()
                except DeviceError as exc:
                    self.log("error", f"making the claw cell safe after {after}: {exc}")
        finally:
            self.herb = None  # the drawer is closed, or as safe as the controller let it be


def pan_text(what: str) -> str:
    return (f"claw cell: the pan holds {what}: take it off the pan by hand; the cell serves again once "
            "the pan weighs empty")


def vision_error(drawer: str, reason: str, no_herb_in_view: bool = False) -> DeviceError:
    """The error of a grasp point the vision could not give (`reason`: its answer's message). A
    camera that sees no herb at all in the open drawer (`no_herb_in_view`) means the drawer has
    run empty, whatever the book says: EMPTY, on which the master takes the drawer's stock to
    zero."""
    if no_herb_in_view:
        return DeviceError(errors.EMPTY, f"{drawer} looks empty to the camera ({reason}); if herbs are still "
                                         "in it, check the herb's HSV range in the vision's drawer file, "
                                         "then record what it holds with dispense count-stock")
    return DeviceError(VISION_FAILED, f"vision: {reason}")
