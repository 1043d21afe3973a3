"""Fault scenarios on the powder cell in one process (see rig.py).

Each scenario starts a fresh cell, injects one kind of fault, runs one prescription through
the master's dispatcher and the shelf sequences, and judges the outcome against the
simulation's ground truth. The fault tests assert on them and bench.reliability tabulates
them. `audit` counts what must never happen whatever the fault: a planned dose without a
record, a dose recorded or poured twice, a dose recorded within tolerance that was not, and
powder in the bowl that no record owns.
"""
import dataclasses
import pathlib
import time
from typing import Callable

from dispense_common import errors
from dispense_common.ledger import OUTCOME_FAILED
from master_node.dispatcher import DONE, FAILED
from shelf_weigher_node.sequence import (DEVICE_FAULT, OUTCOME_UNKNOWN, PHASE_DISCHARGING, PHASE_MOVING,
                                         PHASE_POURING, PHASE_RETRACTING)
from tests.unit.reliability.rig import Killed, PowderRig, granules

PID = "RX-FAULT"
# Three 2.4 g doses (0.8 g per dose x 3, within the usual granule doses): two from shelf 1
# (slots 1 and 2), one from shelf 2.
ANGELICA, LILYTURF, WOLFBERRY = "Chinese Angelica", "Dwarf Lilyturf Tuber", "Barbary Wolfberry"
ORDER = granules(PID, [(ANGELICA, 0.8), (LILYTURF, 0.8), (WOLFBERRY, 0.8)], doses=3)
# Failed doses whose record says the bowl may hold them: the device died not knowing, or the
# load cell was found drifting after the pour.
ADMITS_BOWL = (errors.DISCONNECTED, errors.LOADCELL_FAULT)
BOWL_EPS_G = 0.01  # below the load cell's 0.01 g resolution (powder paper §2.2.2): nothing


@dataclasses.dataclass
class Audit:
    planned: int = 0
    records_lost: int = 0  # planned doses without a record
    duplicated_doses: int = 0  # doses recorded twice, or poured into the bowl twice
    overdoses_passed: int = 0  # recorded within tolerance, but the bowl got above target + tolerance
    misdoses_passed: int = 0  # recorded within tolerance, but the bowl got outside target ± tolerance
    stray_g: float = 0.0  # grams in the bowl under doses recorded as not dispensed


def audit(rig: PowderRig, pid: str) -> Audit:
    out = Audit()
    bowl = rig.bowl()
    records = {r.dose_id: r for r in rig.ledger.records(pid)}
    published: dict[str, int] = {}
    for r in rig.records:
        published[r.dose_id] = published.get(r.dose_id, 0) + 1
    pours: dict[str, int] = {}
    for entry in rig.deliveries:
        if entry["destination"] == "bowl":
            pours[entry["dose"]] = pours.get(entry["dose"], 0) + 1
    for dose in rig.ledger.doses(pid):
        dose_id = dose["dose_id"]
        out.planned += 1
        record = records.get(dose_id)
        out.duplicated_doses += published.get(dose_id, 0) > 1 or pours.get(dose_id, 0) > 1
        if record is None:
            out.records_lost += 1
            continue
        true_g = bowl.get(dose_id, 0.0)
        if record.within_tolerance:
            out.overdoses_passed += true_g > record.target_g + record.tolerance_g + 1e-9
            out.misdoses_passed += abs(true_g - record.target_g) > record.tolerance_g + 1e-9
        elif (record.outcome == OUTCOME_FAILED and record.error_code not in ADMITS_BOWL
              and true_g > BOWL_EPS_G):
            out.stray_g += true_g
    return out


@dataclasses.dataclass
class Outcome:
    kind: str
    expected: str
    observed: str
    passed: bool
    audit: Audit
    sim_s: float
    wall_s: float
    rig: PowderRig | None = None  # kept open only when asked, for a test to look further


def codes(rig: PowderRig, pid: str = PID) -> dict[str, int]:
    """Error code (0: none) of each item's first dose, by the medicine's English name."""
    out = {}
    for r in rig.ledger.records(pid):
        out.setdefault(r.medicine.split(" ", 1)[1], r.error_code)
    return out


CODE_NAMES = {v: k for k, v in vars(errors).items() if k.isupper() and isinstance(v, int)}
CODE_NAMES[DEVICE_FAULT] = "SPOON_NOT_EMPTY"  # the only DEVICE_FAULT these scenarios can raise
CODE_NAMES[OUTCOME_UNKNOWN] = "OUTCOME_UNKNOWN"


def _describe(rig: PowderRig, pid: str) -> str:
    final = rig.final(pid)
    state = {DONE: "DONE", FAILED: "FAILED"}.get(final.state, str(final.state)) if final else "unfinished"
    return f"{state}: " + ", ".join(f"{m.split()[0].lower()} {CODE_NAMES[c]}" for m, c in codes(rig, pid).items())


def _at(dose_prefix: str, point, action: Callable, min_g: float = 0.0):
    """A hook that runs action() once, at `point` of the first dose whose id starts with
    dose_prefix, once the spoon holds min_g; its `fired` says whether it has."""
    def hook(dose_id, where, grams):
        if not hook.fired and dose_id.startswith(dose_prefix) and where == point and grams >= min_g:
            hook.fired = True
            action()
    hook.fired = False
    return hook


def _raise_killed():
    raise Killed()


ANGELICA_DOSE = f"{PID}/0/"  # the first item's doses (shelf 1, slot 1)


# -- the scenarios: each injects its fault, runs, and says whether the outcome is the expected one
def _baseline(rig):
    rig.run()
    return codes(rig) == {ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}


def _stall_transient(rig):
    rig.inject("shelf_1", "stall", moves=1)
    rig.run()
    retried = rig.outcomes[f"{ANGELICA_DOSE}0/0"].retries == 1
    return retried and codes(rig) == {ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}


def _stall_persistent(rig):
    rig.inject("shelf_1", "stall", extra_load_n=20.0, moves=1000)  # slows the move, not the home
    rig.run()
    return codes(rig) == {ANGELICA: errors.STALL, LILYTURF: errors.STALL, WOLFBERRY: 0}


def _jam(rig):
    """A carriage that cannot move at all, so it cannot leave the home switch either: after
    the first stall every home reads as a home switch stuck closed."""
    rig.inject("shelf_1", "stall", extra_load_n=200.0, moves=1000)
    rig.run()
    return codes(rig) == {ANGELICA: errors.STALL, LILYTURF: errors.LIMIT_SWITCH_FAULT, WOLFBERRY: 0}


def _switch_stuck_closed(rig):
    rig.inject("shelf_1", "switch_stuck_on", switch=3)
    rig.run()
    return codes(rig) == {ANGELICA: errors.LIMIT_SWITCH_FAULT, LILYTURF: errors.LIMIT_SWITCH_FAULT,
                          WOLFBERRY: 0}


def _switch_stuck_open(rig):
    rig.inject("shelf_1", "switch_stuck_off", switch=1)
    rig.run()
    return codes(rig) == {ANGELICA: errors.STALL, LILYTURF: 0, WOLFBERRY: 0}


def _loadcell_spike(rig):
    hook = rig.hook = _at(ANGELICA_DOSE, PHASE_DISCHARGING,
                          lambda: rig.inject("shelf_1", "loadcell_spike", grams=5.0, samples=3), min_g=1.0)
    rig.run()
    # The glitch reached the readings mid-discharge, and the dose still ended within tolerance.
    reached = hook.fired and rig.call(lambda: rig.firmwares["shelf_1"].cell.spike_pending) == 0
    return reached and codes(rig) == {ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}


def _loadcell_drift(rig):
    rig.hook = _at(ANGELICA_DOSE, PHASE_DISCHARGING,
                   lambda: rig.inject("shelf_1", "loadcell_drift", g_per_s=-0.02), min_g=0.2)
    rig.run()
    return codes(rig) == {ANGELICA: errors.LOADCELL_FAULT, LILYTURF: DEVICE_FAULT, WOLFBERRY: 0}


def _empty(rig):
    rig.inject("shelf_1", "empty", slot=1)
    rig.run()
    final = rig.final(PID)
    return (codes(rig) == {ANGELICA: errors.EMPTY, LILYTURF: 0, WOLFBERRY: 0}
            and rig.formulary.stock("shelf_1/slot_1") == 0 and ANGELICA in final.item)


def _empty_leaves_powder(rig):
    rig.inject("shelf_1", "empty", slot=1, grams_left=1.0)
    rig.run()
    return codes(rig) == {ANGELICA: errors.EMPTY, LILYTURF: DEVICE_FAULT, WOLFBERRY: 0}


def _misplaced(rig):
    rig.inject("shelf_1", "misplaced", a=1, b=2)
    rig.run()
    first = rig.ledger.records(PID)[0]
    named = "GP-S1-1" in first.error_text and "GP-S1-2" in first.error_text
    return named and first.container_tag == "GP-S1-2" and codes(rig) == {
        ANGELICA: errors.TAG_MISMATCH, LILYTURF: errors.TAG_MISMATCH, WOLFBERRY: 0}


def _tag_unreadable(rig):
    rig.inject("shelf_1", "tag_unreadable", slot=1)
    rig.run()
    return codes(rig) == {ANGELICA: errors.TAG_UNREADABLE, LILYTURF: 0, WOLFBERRY: 0}


def _node_killed_discharging(rig):
    rig.hook = _at(ANGELICA_DOSE, PHASE_DISCHARGING, _raise_killed, min_g=1.0)
    rig.run()
    return codes(rig) == {ANGELICA: errors.DISCONNECTED, LILYTURF: DEVICE_FAULT, WOLFBERRY: 0}


def _node_killed_waiting_for_pour(rig):
    rig.hook = _at(ANGELICA_DOSE, PHASE_POURING, _raise_killed)
    rig.run()
    return codes(rig) == {ANGELICA: errors.DISCONNECTED, LILYTURF: DEVICE_FAULT, WOLFBERRY: 0}


def _node_killed_after_pour(rig):
    rig.hook = _at(ANGELICA_DOSE, "released", _raise_killed)
    rig.run()
    in_bowl = rig.bowl().get(f"{ANGELICA_DOSE}0/0", 0.0) > 1.0
    return in_bowl and codes(rig) == {ANGELICA: errors.DISCONNECTED, LILYTURF: 0, WOLFBERRY: 0}


def _cancelled(rig, point, min_g=0.0):
    """The first dose is cancelled at `point`: it ends CANCELLED with the platform in and the
    guide back in front of the lift, and none of it in the bowl; powder weighed before the cancel
    stays in the spoon, is named in the record, and keeps the shelf from the next dose."""
    hook = rig.hook = _at(ANGELICA_DOSE, point, lambda: rig.cancel.set(), min_g=min_g)
    rig.run()
    fw = rig.firmwares["shelf_1"]
    safe = rig.call(lambda: not fw.platform_extended() and fw.slot() == 0)
    first = rig.ledger.records(PID)[0]
    if min_g > 0:
        return (safe and hook.fired and "left in the spoon" in first.error_text
                and codes(rig) == {ANGELICA: errors.CANCELLED, LILYTURF: DEVICE_FAULT, WOLFBERRY: 0})
    return safe and hook.fired and codes(rig) == {ANGELICA: errors.CANCELLED, LILYTURF: 0, WOLFBERRY: 0}


def _defect_after_discharge(rig):
    """A fault in the host's own code (not the device's) once the spoon is full: the dose still
    ends as a failure that says so, with the mechanism made safe, not as an empty success."""
    def defect():
        raise RuntimeError("a defect")
    rig.hook = _at(ANGELICA_DOSE, PHASE_RETRACTING, defect)
    rig.run()
    fw = rig.firmwares["shelf_1"]
    safe = rig.call(lambda: not fw.platform_extended() and fw.slot() == 0)
    first = rig.ledger.records(PID)[0]
    return safe and "internal error" in first.error_text and codes(rig) == {
        ANGELICA: DEVICE_FAULT, LILYTURF: DEVICE_FAULT, WOLFBERRY: 0}


def _master_killed_mid_dose(rig):
    rig.step()  # one dose recorded; the other shelf's is in flight when the master dies
    resumed = rig.restart_master(finish_in_flight=True)
    rig.run()
    return resumed == 2 and codes(rig) == {ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}


def _stall_while_homing(rig):
    """An obstruction as the shelf node starts: its homing stalls once, is retried, and the
    shelf serves the order."""
    rig.inject("shelf_1", "stall", moves=1)
    rig.restart_shelf(1)
    rig.run()
    homed_again = any("homing failed" in text for _, text in rig.log.lines)
    return homed_again and codes(rig) == {ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}


def _master_and_shelf_killed_together(rig):
    """Both die mid-discharge. The restarted master sends the dose again; the restarted shelf
    node has no memory of it but its journal says it had started it, so it refuses."""
    rig.hook = _at(ANGELICA_DOSE, PHASE_DISCHARGING, _raise_killed, min_g=1.0)
    goal = next(g for g in rig.sent if g.dose_id.startswith(ANGELICA_DOSE))
    rig.sent.remove(goal)
    try:
        rig.execute(goal)
    except Killed:
        pass
    rig.hook = None
    rig.restart_shelf(goal.shelf)
    resumed = rig.restart_master(finish_in_flight=False)
    rig.run()
    return resumed >= 1 and codes(rig) == {ANGELICA: OUTCOME_UNKNOWN, LILYTURF: DEVICE_FAULT, WOLFBERRY: 0}


def _master_killed_before_sending(rig):
    resumed = rig.restart_master(finish_in_flight=False)  # the goals never reached a device
    rig.run()
    return resumed == 3 and codes(rig) == {ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}


def _master_killed_after_last_record(rig):
    """Dies between writing the last record to the ledger and publishing it: the order's final
    status must still come, from the restarted master."""
    recorded = rig.dispatcher.publish_record

    def dies_on_the_last(record):
        recorded(record)
        if len(rig.records) == 3:
            raise Killed()
    rig.dispatcher.publish_record = dies_on_the_last
    try:
        rig.run()
    except Killed:
        pass
    rig.restart_master()
    return rig.final(PID) is not None and codes(rig) == {ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}


def _master_killed_after_a_failure(rig):
    """A dose fails, then the master dies: the resumed order must still end FAILED."""
    rig.inject("shelf_1", "tag_unreadable", slot=1)
    rig.step()  # the angelica dose fails (shelf 1 is served first)
    rig.restart_master()
    rig.run()
    final = rig.final(PID)
    return final.state == FAILED and ANGELICA in final.item and codes(rig) == {
        ANGELICA: errors.TAG_UNREADABLE, LILYTURF: 0, WOLFBERRY: 0}


def _link_corrupt(rig):
    for direction in ("out", "in"):
        rig.host.corrupt("shelf_1", frames=3, direction=direction)
    rig.run()
    stats = rig.link_stats(1)
    return stats["retransmits"] + stats["bad_frames"] > 0 and codes(rig) == {
        ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}


def _link_drop(rig, match: bytes, counter: str):
    """Shelf 1's next frame holding `match` is lost on the wire. A lost ACK: the host sends the
    command again (the controller answers a repeated seq without running it twice). A lost DONE:
    the gap in the controller's frame numbers makes the host ask RESULT, which sends it again."""
    rig.host.drop("shelf_1", frames=1, match=match)
    rig.run()
    return rig.link_stats(1).get(counter, 0) >= 1 and codes(rig) == {ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}


def _link_disconnect(rig, down_s):
    rig.hook = _at(ANGELICA_DOSE, PHASE_DISCHARGING, lambda: rig.host.disconnect("shelf_1", down_s=down_s),
                   min_g=0.5)
    rig.run()
    if down_s < rig.reconnect_timeout_s:
        return rig.link_stats(1)["reconnects"] == 1 and codes(rig) == {ANGELICA: 0, LILYTURF: 0, WOLFBERRY: 0}
    # Longer than the driver waits (2 s of silence, then 1 s for the port): the dose fails, and
    # the powder it weighed stays in the spoon.
    return codes(rig) == {ANGELICA: errors.DISCONNECTED, LILYTURF: DEVICE_FAULT, WOLFBERRY: 0}


@dataclasses.dataclass(frozen=True)
class Scenario:
    kind: str
    expected: str
    run: Callable
    serial: bool = False


SCENARIOS = [
    Scenario("none", "every dose within tolerance", _baseline),
    Scenario("stall, transient", "homed and retried; dose within tolerance", _stall_transient),
    Scenario("stall, persistent", "STALL after one home and retry; item FAILED", _stall_persistent),
    Scenario("jam", "STALL (homing fails too); shelf's items FAILED", _jam),
    Scenario("limit switch stuck closed", "LIMIT_SWITCH_FAULT before moving; shelf's items FAILED",
             _switch_stuck_closed),
    Scenario("limit switch stuck open", "STALL at that gallipot only", _switch_stuck_open),
    Scenario("load-cell spike mid-dose", "stable-reading gate: within tolerance", _loadcell_spike),
    Scenario("load-cell drift mid-dose", "LOADCELL_FAULT after the pour; shelf refuses more", _loadcell_drift),
    Scenario("empty gallipot", "EMPTY; stock 0; FAILED naming the item", _empty),
    Scenario("empty gallipot, powder left in spoon", "EMPTY; next dose refused, nothing stray",
             _empty_leaves_powder),
    Scenario("misplaced gallipot", "TAG_MISMATCH naming both tags", _misplaced),
    Scenario("unreadable tag", "TAG_UNREADABLE; item FAILED", _tag_unreadable),
    Scenario("shelf node killed mid-discharge", "dose FAILED (outcome unknown); spoon refused",
             _node_killed_discharging),
    Scenario("shelf node killed waiting for the bowl", "dose FAILED (outcome unknown); spoon refused",
             _node_killed_waiting_for_pour),
    Scenario("shelf node killed after pouring", "dose FAILED (outcome unknown), in the bowl once",
             _node_killed_after_pour),
    Scenario("cancelled moving to the gallipot", "CANCELLED; platform in, guide at the lift",
             lambda rig: _cancelled(rig, PHASE_MOVING)),
    Scenario("cancelled mid-discharge", "CANCELLED; safe; powder named and left in the spoon",
             lambda rig: _cancelled(rig, PHASE_DISCHARGING, min_g=0.5)),
    Scenario("host defect after the discharge", "DEVICE_FAULT naming the internal error; safe",
             _defect_after_discharge),
    Scenario("master killed mid-dose", "resumed; each dose once; DONE", _master_killed_mid_dose),
    Scenario("stall while homing at start-up", "homed again; every dose within tolerance", _stall_while_homing),
    Scenario("master and shelf node killed together mid-discharge",
             "dose FAILED (outcome unknown, from the shelf's journal); not dispensed again",
             _master_and_shelf_killed_together),
    Scenario("master killed before sending", "resumed; each dose once; DONE", _master_killed_before_sending),
    Scenario("master killed after the last record", "final status after restart",
             _master_killed_after_last_record),
    Scenario("master killed after a failed dose", "resumed order still FAILED", _master_killed_after_a_failure),
    Scenario("serial: corrupted frames", "checksum NAK, retried; within tolerance", _link_corrupt, serial=True),
    Scenario("serial: dropped ACK", "command sent again, run once; within tolerance",
             lambda rig: _link_drop(rig, b" ACK ", "retransmits"), serial=True),
    Scenario("serial: dropped DONE", "RESULT asked, completion sent again; within tolerance",
             lambda rig: _link_drop(rig, b" DONE ", "result_queries"), serial=True),
    Scenario("serial: disconnect mid-dose", "reconnected; dose delivered once",
             lambda rig: _link_disconnect(rig, down_s=0.3), serial=True),
    Scenario("serial: disconnect beyond the timeout", "DISCONNECTED; nothing twice; spoon refused",
             lambda rig: _link_disconnect(rig, down_s=5.0), serial=True),
]
BY_KIND = {s.kind: s for s in SCENARIOS}


def run(scenario: Scenario, state_dir: pathlib.Path, seed: int = 7, keep: bool = False) -> Outcome:
    """Run one scenario on a fresh cell; `keep` leaves its rig open in the outcome."""
    wall0 = time.perf_counter()
    rig = PowderRig(state_dir, seed=seed, serial=scenario.serial, reconnect_timeout_s=1.0)
    try:
        rig.submit(ORDER)
        ok = scenario.run(rig)
        result = audit(rig, PID)
        clean = (result.records_lost == 0 and result.duplicated_doses == 0
                 and result.overdoses_passed == 0 and result.misdoses_passed == 0 and result.stray_g == 0)
        return Outcome(scenario.kind, scenario.expected, _describe(rig, PID), bool(ok) and clean, result,
                       rig.sim_s, time.perf_counter() - wall0, rig if keep else None)
    finally:
        if not keep:
            rig.close()
