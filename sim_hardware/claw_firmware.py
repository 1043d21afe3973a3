"""Firmware model of the herb-claw cell (herb paper §2.1-2.2, Figs. 1-3, 5): XYZ platform, 3-DOF
arm with the claw, cabinet drawers, weighing pan on a TAL220 5 kg cell with an HX711, and a
turntable of packets under the pan.

Two motion groups run independently: the arm group (platform, joints, claw, drawers: MOVE,
JOINTS, HOME, OPEN, CLOSE, GRASP, PLACE, REMOVE, RETURN) and the pan group (WEIGH, POUR,
TARE). A long command of a busy group is refused with BUSY. Each long command is a generator
that yields the seconds its next step takes; the firmware advances it on its own clock.

Time model. Each move is a trapezoidal profile per axis from the speeds and accelerations below.
`path=seq` (the default) moves one axis after another with a settling dwell after each, as the
paper's point-to-point controller does; `path=blend` moves all axes of a segment at once and
dwells once, leaving the drawer vertically before travelling. The speeds are assumptions chosen
so that the paper's own sequence (dispense_tools/sim_claw_cell.py) takes about 20 s per grasp
cycle and about 53 s per herb for the drawer and travel (herb paper Table 4, seeds README:
time ~ 317 s + 19.6 s x grasps over 30 herb-packets).
"""
import math
from dataclasses import dataclass, field

import numpy as np

from dispense_common import errors
from dispense_common.errors import FirmwareError
from dispense_common.protocol import Event
from sim_hardware.herbs import (CLAW_MAX_W_MM, CLAW_MIN_W_MM, DRAWER_DEPTH_MM, DRAWER_L_MM, DRAWER_W_MM, HERBS,
                                YI_GUAN_JIAN, Drawer, Portion)
from sim_hardware.loadcell import STANDARD_G, TAL220_5KG, LoadCell
from sim_hardware.stepper import arg_float
from sim_hardware.telemetry import TelemetryRate
from vision_node import kinematics as kin

FW_VERSION = "1.0.0"

COUNTS_PER_MM = {"X": 10000 / 10.0, "Y": 10000 / 10.0, "Z": 10000 / 5.0}  # §2.1: 10 000/rev, leads 10, 10, 5 mm
# Speeds and accelerations: calibrated so that the paper's point-to-point sequence takes about
# 19.6 s per grasp cycle and the drawer, travel and pouring about 53 s per herb (herb paper Table 4
# through the seeds README fit). 300 mm/s on the 10 mm leads and 150 mm/s on the 5 mm lead are
# 1800 rpm, inside the EzM-56L-A's 3000 rpm; the accelerations stay gentle because the paper
# reports the frame shaking (§3.2).
AXIS_SPEED = {"X": 300.0, "Y": 300.0, "Z": 150.0}  # mm/s
AXIS_ACCEL = {"X": 750.0, "Y": 750.0, "Z": 450.0}  # mm/s^2
SETTLE_S = 0.4  # assumption: dwell for the frame to stop shaking after a move (§3.2 "shaking")
# MX-106 / RX-64 at a profile velocity of 180 deg/s, under the MX-106's 270 deg/s no-load speed
# (ROBOTIS e-manual: 45 rpm at 12 V); calibrated with the axis speeds above.
JOINT_SPEED = 180.0  # deg/s
JOINT_ACCEL = 360.0  # deg/s^2: calibrated with the speed, 180 deg/s reached in 0.5 s
CLAW_SPEED = 80.0  # mm/s of opening: RX-64 on the jaw linkage (assumption)
DRAWER_PULL_SPEED = 30.0  # mm/s: pulled gently so the herbs do not slide (calibrated with the above)
HOOK_MM = 25.0  # assumption: depth the claw tips drop behind the drawer handle
CLEARANCE_MM = 20.0  # assumption: tips above a drawer rim or the pan when travelling
WALL_MARGIN_MM = 15.0  # assumption: a drawer's wall and the jaws' own half-breadth around its inner outline
PAN_DROP_MM = 30.0  # assumption: tips above the pan rim when the claw opens
PAN_SCOOP_MM = 25.0  # assumption: tips dig this far below the pan rim to take herbs back
SCOOP_MM_PER_G = 5.0  # assumption: the jaws open this much wider per gram to be taken back from the pan
JAM_GIVE_MM = 10.0  # assumption: how far the claw pulls on a jammed drawer before it gives up
TURNTABLE_HOLDERS = 8  # assumption: eight packet holders on the turntable (master_node/data/herb_cell.yaml)
TURNTABLE_DEG_PER_PACKET = 360.0 / TURNTABLE_HOLDERS
TURNTABLE_SPEED = 90.0  # deg/s (assumption)
POUR_TILT_S = 1.5  # assumption: pan tilt servo, each way (calibrated with the above)
POUR_DWELL_S = 1.5  # assumption: herbs sliding off the tilted pan (calibrated with the above)
WEIGH_WINDOW = 5  # stable = this many consecutive samples ...
WEIGH_BAND_G = 0.2  # ... within this span (two display steps of the 0.1 g reading)
# assumption: a pan that has not settled in 15 s is shaken or touched, and the controller says so
# rather than wait on (after a drop the 6 Hz pan settles within two seconds in the herb benchmark)
WEIGH_TIMEOUT_S = 15.0
REMOVE_SPREAD = 0.3  # assumption: lognormal spread of how much of the pan one scoop takes
HOME_SPEED = 50.0  # mm/s towards the switches (assumption)
ARM_HOME_XYZ = (0.0, 0.0, kin.PLATFORM_MAX_MM[2])


def trapezoid_time(distance: float, speed: float, accel: float) -> float:
    """Duration of a rest-to-rest trapezoidal (or triangular) move."""
    d = abs(distance)
    if d < 1e-9:
        return 0.0
    if d >= speed * speed / accel:
        return d / speed + speed / accel
    return 2.0 * math.sqrt(d / accel)


@dataclass
class DrawerState:
    id: str
    herb: str
    tag: str
    slot: int
    physics: Drawer
    is_open: bool = False
    jams: int = 0  # injected: this many OPENs fail
    unreadable: int = 0  # injected: this many TAG reads fail


@dataclass
class ClawWorld:
    """Physical state the camera and tests look at."""

    platform: np.ndarray = field(default_factory=lambda: np.array(ARM_HOME_XYZ))
    joints: np.ndarray = field(default_factory=lambda: np.array(kin.GRASP_JOINTS))
    claw_width: float = CLAW_MIN_W_MM
    held: Portion | None = None
    pan: Portion | None = None
    packets: dict = field(default_factory=dict)  # packet index -> list of Portions
    turntable: int = 0  # the packet holder under the pan
    # PLACEs made, and the grams the last put on the pan: simulation truth for the benchmark,
    # which scores grasps on what reached the pan, not on the pan's reading
    placed: tuple[int, float] = (0, 0.0)
    floor: list = field(default_factory=list)  # pieces dropped on the way
    at_slot: dict = field(default_factory=dict)  # slot index -> DrawerState physically there

    def open_scene(self):
        """(slot, Drawer) of the open drawer, or (None, None)."""
        for slot, d in self.at_slot.items():
            if d.is_open:
                return kin.DrawerSlot(slot), d.physics
        return None, None


def default_drawers(stock_depth_mm: float = 30.0) -> list[dict]:
    """Yi Guan Jian's six herbs, one drawer each, filled to about `stock_depth_mm`."""
    out = []
    for i, (key, _, _) in enumerate(YI_GUAN_JIAN):
        stock = HERBS[key].bulk_g_cm3 * DRAWER_W_MM * DRAWER_L_MM * stock_depth_mm / 1000
        out.append({"id": f"d{i}", "herb": key, "tag": f"TAG-{key}", "stock": round(stock, 1), "slot": i})
    return out


def _f(value: float, digits: int = 2) -> str:
    return f"{value:.{digits}f}"


class _Job:
    """A long command in progress."""

    def __init__(self, req_id, name, gen):
        self.req_id, self.name, self.gen = req_id, name, gen
        self.wait = 0.0  # seconds left before the generator resumes


class ClawFirmware:
    device_kind = "claw_cell"

    def __init__(self, drawers: list[dict] | None = None, seed: int = 0, unevenness: float = 0.3):
        physics_seed, cell_seed = np.random.SeedSequence(seed).spawn(2)
        self.rng = np.random.default_rng(physics_seed)  # consumed by commands only
        self.cell = LoadCell(TAL220_5KG, np.random.default_rng(cell_seed))
        self.world = ClawWorld()
        self._config: dict[str, int] = {}  # drawer id -> slot the host believes it is in
        for cfg in drawers if drawers is not None else default_drawers():
            herb = HERBS[cfg["herb"]]
            slot = int(cfg.get("slot", len(self._config)))
            if slot in self.world.at_slot or not 0 <= slot < kin.N_SLOTS:
                raise ValueError(f"drawer {cfg['id']}: slot {slot} taken or outside the cabinet")
            self._config[cfg["id"]] = slot
            self.world.at_slot[slot] = DrawerState(cfg["id"], herb.key, cfg.get("tag", cfg["id"]), slot,
                                                   Drawer(herb, float(cfg["stock"]), self.rng, unevenness))
        self._t = 0.0
        self._cell_t = 0.0
        self._jobs: dict[str, _Job | None] = {"arm": None, "pan": None}
        self._estop = False
        self._homed = False
        self._telem_rate = TelemetryRate(0.0)
        self._telem_next = 0.0
        self._truth: list[dict] = []
        self._events: list[Event] = []
        self._last_weigh: tuple[float, bool] = (0.0, False)

    # ---- firmware API --------------------------------------------------------------------
    @property
    def sim_time(self) -> float:
        return self._t

    def truth(self) -> list[dict]:
        out, self._truth = self._truth, []
        return out

    def drawer(self, drawer_id: str) -> Drawer:
        """The pieces in a drawer, as the simulation holds them: simulation truth, for benchmarks
        that measure against it; nothing the cell's own software may read."""
        return self._physical(drawer_id).physics

    def handle(self, req_id: int, name: str, args: dict[str, str]) -> dict[str, str]:
        immediate = {"ID": self._id, "STATUS": self._status, "ESTOP": self._cmd_estop, "RESET": self._reset,
                     "TAG": self._tag, "TELEM": self._telem}
        if name in immediate:
            return immediate[name](args)
        long_commands = {
            "HOME": ("arm", self._home), "MOVE": ("arm", self._move_cmd), "JOINTS": ("arm", self._joints_cmd),
            "OPEN": ("arm", self._open), "CLOSE": ("arm", self._close), "GRASP": ("arm", self._grasp),
            "PLACE": ("arm", self._place), "REMOVE": ("arm", self._remove), "RETURN": ("arm", self._return),
            "WEIGH": ("pan", self._weigh), "POUR": ("pan", self._pour), "TARE": ("pan", self._tare),
            "SPAN": ("pan", self._span),
        }
        if name not in long_commands:
            raise FirmwareError(errors.UNKNOWN_COMMAND, f"unknown command {name}")
        if self._estop:
            raise FirmwareError(errors.ESTOP)
        group, start = long_commands[name]
        if self._jobs[group] is not None:
            raise FirmwareError(errors.BUSY, f"{group} busy with {self._jobs[group].name}")
        if group == "arm" and name != "HOME" and not self._homed:
            raise FirmwareError(errors.NOT_HOMED)
        gen = start(args)  # validates arguments and raises before anything moves
        self._jobs[group] = _Job(req_id, name, gen)
        return {}

    def tick(self, dt: float) -> list[Event]:
        t_start, t_end = self._t, self._t + dt
        for group in ("arm", "pan"):
            # The groups run side by side: each starts where the tick starts, not where the
            # other group's last step ended.
            self._t = t_start
            self._advance(group, t_end)
        self._t = t_end
        self._cell_to(t_end)
        if self._telem_rate.hz > 0:
            busy = any(job is not None for job in self._jobs.values())
            while self._telem_next <= self._t + 1e-9:
                if self._telem_rate.due(self._telem_next, busy):
                    self._emit_telemetry(self._telem_next)
                self._telem_next += 1.0 / self._telem_rate.hz
        out, self._events = self._events, []
        return out

    def inject(self, kind: str, **params) -> None:
        if kind == "drawer_jammed":
            self._physical(params["drawer"]).jams += int(params.get("count", 1))
        elif kind == "tag_unreadable":
            self._physical(params["drawer"]).unreadable += int(params.get("count", 1))
        elif kind == "misplaced":
            # The drawers the host calls `drawer` and `with` swap places in the cabinet.
            a, b = self._config[params["drawer"]], self._config[params["with"]]
            da, db = self.world.at_slot[a], self.world.at_slot[b]
            self.world.at_slot[a], self.world.at_slot[b] = db, da
            da.slot, db.slot = b, a
        elif kind == "loadcell_spike":
            self.cell.inject_spike(float(params.get("grams", 50.0)), int(params.get("samples", 1)))
        elif kind == "loadcell_drift":
            self.cell.inject_drift(float(params.get("g_per_s", 0.05)))
        elif kind == "empty":
            self._physical(params["drawer"]).physics.empty()
        elif kind == "tip_back":
            # An operator tips a packet's herbs back into their drawer (calibration runs).
            d = self._physical(params["drawer"])
            for portion in self.world.packets.pop(int(params["packet"]), []):
                d.physics.put_back(portion, DRAWER_W_MM / 2, DRAWER_L_MM / 2, spread_mm=40.0)
        elif kind == "level":
            self._physical(params["drawer"]).physics.level()
        elif kind == "loadcell_span":
            self._cell_to(self._t)
            self.cell.inject_span(float(params.get("fraction", 0.01)))
        elif kind == "test_weight":  # not a fault: a person puts a test weight on the pan (< 0: takes it off)
            self._cell_to(self._t)
            self.cell.add_mass(float(params["grams"]))
        elif kind == "pan_emptied":  # not a fault: a person takes the herbs off the pan by hand
            pan, self.world.pan = self.world.pan, None
            if pan is not None and len(pan):
                self._cell_to(self._t)
                self.cell.add_mass(-pan.grams)
                self._by_hand(pan)
            self._last_weigh = (self._last_weigh[0], False)
        elif kind == "claw_emptied":  # a person takes the herbs out of the claw
            held, self.world.held = self.world.held, None
            if held is not None and len(held):
                self._by_hand(held)
        else:
            raise ValueError(f"unknown injection {kind}")

    def _by_hand(self, portion: Portion) -> None:
        self._truth.append({"dose": "", "destination": "by hand", "true_g": round(portion.grams, 4),
                            "herb": portion.herb, "t": round(self._t, 3)})

    # ---- scheduling ----------------------------------------------------------------------
    def _advance(self, group: str, t_end: float) -> None:
        job = self._jobs[group]
        now = self._t
        while job is not None:
            if now + job.wait > t_end + 1e-12:
                job.wait -= t_end - now
                return
            now += job.wait
            self._t = now  # steps and their events carry their own completion time
            try:
                job.wait = float(next(job.gen))
            except StopIteration as stop:
                self._events.append(Event("done", job.name, {**(stop.value or {}), "t": _f(now, 3)}, job.req_id))
                self._jobs[group] = job = None
            except FirmwareError as exc:
                self._events.append(Event("error", job.name, {"code": str(exc.code), "text": exc.text,
                                                             "t": _f(now, 3)}, job.req_id))
                self._jobs[group] = job = None

    def _cell_to(self, t: float) -> None:
        if t > self._cell_t:
            self.cell.step(t - self._cell_t)
            self._cell_t = t

    # ---- immediate commands ----------------------------------------------------------------
    def _id(self, args):
        return {"device": self.device_kind, "fw": FW_VERSION, "proto": "1", "drawers": str(len(self._config))}

    def _status(self, args):
        w = self.world
        busy = any(j is not None for j in self._jobs.values())
        open_ids = [d.id for d in w.at_slot.values() if d.is_open]
        return {
            "state": "estop" if self._estop else ("busy" if busy else "idle"),
            "arm": self._jobs["arm"].name if self._jobs["arm"] else "idle",
            "pan": self._jobs["pan"].name if self._jobs["pan"] else "idle",
            "homed": "1" if self._homed else "0",
            "x": _f(w.platform[0]), "y": _f(w.platform[1]), "z": _f(w.platform[2]),
            "j1": _f(w.joints[0]), "j2": _f(w.joints[1]), "j3": _f(w.joints[2]),
            "width": _f(w.claw_width, 1), "holding": str(len(w.held) if w.held else 0),
            "open": open_ids[0] if open_ids else "-", "t": _f(self._t, 3),
        }

    def _cmd_estop(self, args):
        self._estop = True
        for group, job in self._jobs.items():
            if job is not None:
                job.gen.close()
                self._events.append(Event("error", job.name, {"code": str(errors.ESTOP),
                                                             "text": errors.ERROR_TEXT[errors.ESTOP],
                                                             "t": _f(self._t, 3)}, job.req_id))
                self._jobs[group] = None
        return {}

    def _reset(self, args):
        self._estop = False
        return {}

    def _tag(self, args):
        d = self._drawer_arg(args)
        if d.unreadable > 0:
            d.unreadable -= 1
            raise FirmwareError(errors.TAG_UNREADABLE)
        return {"tag": d.tag}

    def _telem(self, args):
        hz = arg_float(args, "hz", lo=0.0, hi=100.0)
        idle_hz = arg_float(args, "idle_hz", default=hz, lo=0.0, hi=100.0)
        self._telem_next = self._t + (1.0 / hz if hz > 0 else 0.0)
        return self._telem_rate.set(hz, idle_hz)

    def _emit_telemetry(self, t: float) -> None:
        counts, grams = self.cell.sample()
        stable = self._jobs["pan"] is None and self._last_weigh[1]
        self._events.append(Event("telemetry", "W", {"grams": _f(grams), "counts": str(counts),
                                                     "stable": "1" if stable else "0", "t": _f(t, 3)}))
        moving = self._jobs["arm"] is not None
        limits = {"X": 0.0, "Y": 0.0, "Z": kin.PLATFORM_MAX_MM[2]}
        for i, axis in enumerate("XYZ"):
            mm = float(self.world.platform[i])
            self._events.append(Event("telemetry", "AX", {
                "axis": axis, "steps": str(int(round(mm * COUNTS_PER_MM[axis]))), "mm": _f(mm),
                "moving": "1" if moving else "0", "lim": "1" if abs(mm - limits[axis]) < 0.01 else "0"}))

    def _physical(self, drawer_id: str) -> DrawerState:
        return self.world.at_slot[self._config[drawer_id]]

    def _drawer_arg(self, args) -> DrawerState:
        drawer_id = args.get("drawer")
        if drawer_id not in self._config:
            raise FirmwareError(errors.BAD_ARGUMENT, f"unknown drawer {drawer_id!r}")
        return self._physical(drawer_id)

    @staticmethod
    def _blend(args) -> bool:
        path = args.get("path", "seq")
        if path not in ("seq", "blend"):
            raise FirmwareError(errors.BAD_ARGUMENT, f"path={path!r}: seq or blend")
        return path == "blend"

    # ---- motion primitives (generators yielding seconds) ------------------------------------
    @staticmethod
    def _travel_z() -> float:
        """Carriage height that keeps the claw tips (pointing down, the lowest posture) clear of
        every drawer rim and the pan."""
        top = max(kin.DRAWER_ROWS_FLOOR_Z) + DRAWER_DEPTH_MM + CLEARANCE_MM
        return float(min(kin.PLATFORM_MAX_MM[2], top - kin.claw_tip(*kin.GRASP_JOINTS)[2]))

    def _segment(self, target, joints=None, blend=False, claw=None):
        """Move the carriage to `target` (and the joints to `joints`) as one segment. Blended,
        the claw opens or closes to `claw` on the way (its servo is independent of the axes);
        point to point the caller moves the claw before or after, as the paper's sequence does."""
        w = self.world
        target = np.asarray(target, float)
        if np.any(target < -1e-6) or np.any(target > np.array(kin.PLATFORM_MAX_MM) + 1e-6):
            raise FirmwareError(errors.OUT_OF_RANGE, f"platform target {np.round(target, 1)} outside the stroke")
        delta = target - w.platform
        times = {a: trapezoid_time(delta[i], AXIS_SPEED[a], AXIS_ACCEL[a]) for i, a in enumerate("XYZ")}
        t_joints = 0.0
        if joints is not None:
            t_joints = max(trapezoid_time(d, JOINT_SPEED, JOINT_ACCEL) for d in np.asarray(joints) - w.joints)
        if blend:
            t_claw = abs(claw - w.claw_width) / CLAW_SPEED if claw is not None else 0.0
            total = max(*times.values(), t_joints)
            if total > 0:
                yield max(total + SETTLE_S, t_claw)
            elif t_claw > 0:
                yield t_claw
            if claw is not None:
                w.claw_width = claw
        else:
            order = ["Z"] if delta[2] > 0 else []
            order += ["X", "Y"] + (["Z"] if delta[2] < 0 else [])
            for axis in order:
                if times[axis] > 0:
                    yield times[axis] + SETTLE_S
            if t_joints > 0:
                yield t_joints
        w.platform = target
        if joints is not None:
            w.joints = np.asarray(joints, float)

    def _path(self, target, joints=None, blend=False, claw=None):
        """From wherever the carriage is: up to the travel height if lower, turn the joints,
        cross, then down to `target`. Blending turns, crosses and descends in one segment, the
        claw moving to `claw` meanwhile; the climb out of a drawer always comes first."""
        w = self.world
        target = np.asarray(target, float)
        z_travel = self._travel_z()
        if w.platform[2] < z_travel - 1e-6:
            yield from self._segment((w.platform[0], w.platform[1], z_travel), None, blend)
        if blend:
            if target[2] < w.platform[2] and self._over_open_drawer(w.platform) \
                    and not self._over_open_drawer(target):
                # Out of an open drawer's outline at this height first: coming down on the way,
                # the tips would meet its wall.
                yield from self._segment((target[0], target[1], w.platform[2]), joints, True)
                joints = None
            yield from self._segment(target, joints, True, claw)
            return
        if joints is not None:
            yield from self._segment(w.platform, joints)
        yield from self._segment((target[0], target[1], w.platform[2]))
        yield from self._segment(target)

    def _over_open_drawer(self, platform) -> bool:
        """The claw tips (in the grasp posture) are over an open drawer, walls included."""
        tip = np.asarray(platform, float) + kin.claw_tip(*kin.GRASP_JOINTS)
        for d in self.world.at_slot.values():
            if d.is_open:
                lo = kin.DrawerSlot(d.slot).origin() - WALL_MARGIN_MM
                hi = lo + np.array([*kin.DRAWER_INNER, 0.0]) + 2 * WALL_MARGIN_MM
                if lo[0] <= tip[0] <= hi[0] and lo[1] <= tip[1] <= hi[1]:
                    return True
        return False

    def _claw_to(self, width: float):
        t = abs(width - self.world.claw_width) / CLAW_SPEED
        self.world.claw_width = width
        if t > 0:
            yield t

    def _tip_platform(self, tip_world) -> np.ndarray:
        return kin.platform_for_tip(tip_world, kin.GRASP_JOINTS)

    # ---- arm commands ------------------------------------------------------------------------
    def _home(self, args):
        def run():
            w = self.world
            dist = np.abs(np.array(ARM_HOME_XYZ) - w.platform) if self._homed else np.array(kin.PLATFORM_MAX_MM)
            for axis in (2, 0, 1):  # Z up first, then X, then Y, each to its switch
                if dist[axis] > 0:
                    yield dist[axis] / HOME_SPEED + SETTLE_S
            w.platform = np.array(ARM_HOME_XYZ)
            yield from self._segment(w.platform, kin.GRASP_JOINTS)
            self._homed = True
            return {}
        return run()

    def _move_cmd(self, args):
        target = np.array([arg_float(args, k, lo=0.0, hi=m) for k, m in zip("xyz", kin.PLATFORM_MAX_MM)])
        joints = None
        if all(k in args for k in ("j1", "j2", "j3")):
            joints = np.array([arg_float(args, k, lo=-180.0, hi=180.0) for k in ("j1", "j2", "j3")])
        blend = self._blend(args)

        def run():
            yield from self._segment(target, joints, blend)
            return {}
        return run()

    def _joints_cmd(self, args):
        joints = np.array([arg_float(args, k, lo=-180.0, hi=180.0) for k in ("j1", "j2", "j3")])

        def run():
            yield from self._segment(self.world.platform, joints)
            return {}
        return run()

    def _open(self, args):
        d = self._drawer_arg(args)
        blend = self._blend(args)
        other = [o.id for o in self.world.at_slot.values() if o.is_open and o is not d]
        if other:
            raise FirmwareError(errors.BAD_ARGUMENT, f"drawer {other[0]} is open; close it first")
        return self._drawer_motion(d, opening=True, blend=blend)

    def _close(self, args):
        return self._drawer_motion(self._drawer_arg(args), opening=False, blend=self._blend(args))

    def _drawer_motion(self, d: DrawerState, opening: bool, blend: bool):
        slot = kin.DrawerSlot(d.slot)

        def run():
            if d.is_open == opening:
                return {}
            handle = slot.handle(open_=not opening)
            hooked = self._tip_platform(handle)
            above = hooked + np.array([0.0, 0.0, HOOK_MM])
            if not blend:
                yield from self._claw_to(CLAW_MIN_W_MM)
            yield from self._path(above, kin.GRASP_JOINTS, blend, claw=CLAW_MIN_W_MM)
            yield from self._segment(hooked)
            if opening and d.jams > 0:
                d.jams -= 1
                yield JAM_GIVE_MM / DRAWER_PULL_SPEED + SETTLE_S  # pulls, the drawer does not give
                raise FirmwareError(errors.DRAWER_JAMMED)
            pull = -kin.DRAWER_PULL_MM if opening else kin.DRAWER_PULL_MM
            yield trapezoid_time(pull, DRAWER_PULL_SPEED, AXIS_ACCEL["Y"]) + SETTLE_S
            self.world.platform = hooked + np.array([0.0, pull, 0.0])
            d.is_open = opening
            yield from self._segment(self.world.platform + np.array([0.0, 0.0, HOOK_MM]))
            return {}
        return run()

    def _grasp(self, args):
        d = self._drawer_arg(args)
        x = arg_float(args, "x", lo=0.0, hi=DRAWER_W_MM)
        y = arg_float(args, "y", lo=0.0, hi=DRAWER_L_MM)
        width = arg_float(args, "width", lo=CLAW_MIN_W_MM, hi=CLAW_MAX_W_MM)
        blend = self._blend(args)
        if not d.is_open:
            raise FirmwareError(errors.BAD_ARGUMENT, f"drawer {d.id} is closed")
        if self.world.held is not None and len(self.world.held):
            raise FirmwareError(errors.BAD_ARGUMENT, "the claw already holds herbs")
        slot = kin.DrawerSlot(d.slot)

        def run():
            drawer = d.physics
            if not len(drawer.pieces):
                raise FirmwareError(errors.EMPTY, f"drawer {d.id} is empty")
            contact = float(drawer.surface_at(x, y))
            tip = slot.to_world((x, y, contact))
            above = self._tip_platform(tip + np.array([0.0, 0.0, DRAWER_DEPTH_MM - contact + CLEARANCE_MM]))
            # Blended, the jaws open as the claw comes down, and are open when the tips meet the bed;
            # from right above the point (parked there while the pan settled) it comes straight down.
            overhead = blend and np.allclose(self.world.platform[:2], above[:2], atol=1.0) \
                and self.world.platform[2] >= above[2] and np.allclose(self.world.joints, kin.GRASP_JOINTS)
            if not overhead:
                yield from self._path(above, kin.GRASP_JOINTS, blend)
            if not blend:
                yield from self._claw_to(width)
            yield from self._segment(self._tip_platform(tip - np.array([0.0, 0.0, drawer.herb.sink_mm])),
                                     blend=blend, claw=width)
            result = drawer.grasp(x, y, width)
            # In the jaws from here on, so an ESTOP on the way up leaves them in the claw.
            self.world.held = result.portion if len(result.portion) else None
            yield from self._claw_to(CLAW_MIN_W_MM)
            # Blended, straight up to the travel height: the next move need not climb first.
            yield from self._segment(above if not blend else (*above[:2], max(above[2], self._travel_z())))
            if not len(result.portion):
                raise FirmwareError(errors.GRASP_FAILED)
            return {"held": str(len(result.portion)), "x": _f(result.x, 1), "y": _f(result.y, 1),
                    "width": _f(result.width, 1)}
        return run()

    def _drop_on_the_way(self, portion: Portion) -> Portion:
        """Pieces that fall from the claw while it travels go to the floor (ground truth)."""
        herb = HERBS[portion.herb]
        falls = self.rng.random(len(portion)) < herb.drop_p
        if falls.any():
            fallen, portion = portion.split(falls)
            self.world.floor.append(fallen)
            self._truth.append({"dose": "", "destination": "floor", "true_g": round(fallen.grams, 4),
                                "herb": fallen.herb, "t": round(self._t, 3)})
        return portion

    def _wait_pan_free(self):
        while self._jobs["pan"] is not None:
            yield 0.05

    def _place(self, args):
        blend = self._blend(args)
        if self.world.held is None or not len(self.world.held):
            raise FirmwareError(errors.BAD_ARGUMENT, "the claw holds nothing")

        def run():
            drop = self._tip_platform(np.array(kin.PAN_XYZ) + np.array([0.0, 0.0, PAN_DROP_MM]))
            yield from self._path(drop, kin.GRASP_JOINTS, blend)
            yield from self._wait_pan_free()  # the claw opens only over a level, idle pan
            if self.world.pan is not None and len(self.world.pan) and self.world.pan.herb != self.world.held.herb:
                # A real controller would drop it; the model keeps one herb per portion, so it
                # says so instead (the node checks the pan before each new herb).
                raise FirmwareError(errors.INTERNAL, f"the model cannot put {self.world.held.herb} on a pan "
                                                     f"holding {self.world.pan.herb}")
            portion = self._drop_on_the_way(self.world.held)
            self.world.held = None
            self.world.placed = (self.world.placed[0] + 1, portion.grams)
            self._cell_to(self._t)
            impact = math.sqrt(2 * STANDARD_G * PAN_DROP_MM / 1000)
            self.cell.add_mass(portion.grams, impact_m_s=impact)
            self.world.pan = portion if self.world.pan is None else self.world.pan.join(portion)
            self._last_weigh = (self._last_weigh[0], False)
            yield from self._claw_to(CLAW_MAX_W_MM / 2)
            if not blend:  # blended, the claw closes or opens on the next move
                yield from self._claw_to(CLAW_MIN_W_MM)
            return {}
        return run()

    def _remove(self, args):
        grams = arg_float(args, "grams", lo=0.0, hi=5000.0)
        blend = self._blend(args)
        if self.world.held is not None and len(self.world.held):
            raise FirmwareError(errors.BAD_ARGUMENT, "the claw already holds herbs")

        def run():
            scoop = self._tip_platform(np.array(kin.PAN_XYZ) - np.array([0.0, 0.0, PAN_SCOOP_MM]))
            above = self._tip_platform(np.array(kin.PAN_XYZ) + np.array([0.0, 0.0, PAN_DROP_MM]))
            width = float(np.clip(CLAW_MIN_W_MM + SCOOP_MM_PER_G * grams, CLAW_MIN_W_MM, CLAW_MAX_W_MM))
            yield from self._path(above, kin.GRASP_JOINTS, blend, claw=width)
            yield from self._wait_pan_free()
            if not blend:
                yield from self._claw_to(width)
            yield from self._segment(scoop)
            pan = self.world.pan  # read at the scoop: a POUR may have emptied the pan while the arm came
            taken = Portion(pan.herb) if pan is not None else None
            if pan is not None and len(pan) and grams > 0:
                # One scoop takes about the asked share of the heap, piece by piece.
                share = min(1.0, grams / max(pan.grams, 1e-9)) * self.rng.lognormal(0.0, REMOVE_SPREAD)
                taken, rest = pan.split(self.rng.random(len(pan)) < min(share, 1.0))
                self._cell_to(self._t)
                self.cell.add_mass(-taken.grams)
                self.world.pan = rest
            # In the claw from here on, so an ESTOP on the way up leaves them there.
            self.world.held = taken if taken is not None and len(taken) else None
            self._last_weigh = (self._last_weigh[0], False)
            yield from self._claw_to(CLAW_MIN_W_MM)
            yield from self._segment(above)
            return {"held": str(len(taken) if taken is not None else 0)}
        return run()

    def _return(self, args):
        d = self._drawer_arg(args)
        blend = self._blend(args)
        if not d.is_open:
            raise FirmwareError(errors.BAD_ARGUMENT, f"drawer {d.id} is closed")
        slot = kin.DrawerSlot(d.slot)

        def run():
            held = self.world.held
            if held is None or not len(held):
                return {}
            x, y = DRAWER_W_MM / 2, DRAWER_L_MM / 2
            above = self._tip_platform(slot.to_world((x, y, DRAWER_DEPTH_MM + CLEARANCE_MM)))
            yield from self._path(above, kin.GRASP_JOINTS, blend)
            held = self._drop_on_the_way(held)
            if held.herb == d.herb:
                d.physics.put_back(held, x, y)
                destination = f"drawer:{d.id}"
            else:  # into the wrong drawer: the herb is lost to it
                destination = f"wrong_drawer:{d.id}"
            self._truth.append({"dose": "", "destination": destination, "true_g": round(held.grams, 4),
                                "herb": held.herb, "t": round(self._t, 3)})
            self.world.held = None
            yield from self._claw_to(CLAW_MAX_W_MM / 2)
            if not blend:
                yield from self._claw_to(CLAW_MIN_W_MM)
            return {}
        return run()

    # ---- pan commands ----------------------------------------------------------------------
    def _settled(self):
        """Sample the HX711 until WEIGH_WINDOW consecutive readings lie within WEIGH_BAND_G.
        Returns (mean grams, mean counts)."""
        self._cell_to(self._t)
        self.cell.restart_conversions()
        window: list[tuple[int, float]] = []
        t0 = self._t
        while True:
            yield self.cell.period
            self._cell_to(self._t)
            counts, grams = self.cell.sample()
            if abs(counts) >= 2 ** 23 - 1:
                raise FirmwareError(errors.LOADCELL_FAULT, "HX711 output saturated")
            window = (window + [(counts, grams)])[-WEIGH_WINDOW:]
            g = [s[1] for s in window]
            if len(window) == WEIGH_WINDOW and max(g) - min(g) <= WEIGH_BAND_G + 1e-9:
                return float(np.mean(g)), float(np.mean([s[0] for s in window]))
            if self._t - t0 > WEIGH_TIMEOUT_S:
                raise FirmwareError(errors.UNSTABLE_READING)

    def _weigh(self, args):
        def run():
            grams, _ = yield from self._settled()
            self._last_weigh = (grams, True)
            return {"grams": _f(grams), "stable": "1"}
        return run()

    def _tare(self, args):
        def run():
            _, counts = yield from self._settled()
            self.cell.tare(counts)
            self._last_weigh = (0.0, True)
            return {}
        return run()

    def _span(self, args):
        reference = arg_float(args, "ref", lo=1.0, hi=self.cell.params.capacity_g)

        def run():
            grams, _ = yield from self._settled()
            self.cell.adjust_span(grams, reference)
            self._last_weigh = (reference, True)
            return {"grams": _f(reference), "stable": "1", "was": _f(grams)}
        return run()

    def _pour(self, args):
        packet = int(arg_float(args, "packet", lo=0, hi=TURNTABLE_HOLDERS - 1))
        dose = args.get("dose", "")

        def run():
            # The packet's holder under the pan, the shorter way round (from the last herb's last
            # packet back to the next herb's first, several holders).
            turn = (packet - self.world.turntable) % TURNTABLE_HOLDERS
            holders = min(turn, TURNTABLE_HOLDERS - turn)
            if holders:
                yield holders * TURNTABLE_DEG_PER_PACKET / TURNTABLE_SPEED
            self.world.turntable = packet
            yield POUR_TILT_S + POUR_DWELL_S
            pan = self.world.pan
            self.world.pan = None
            self._cell_to(self._t)
            if pan is not None and len(pan):
                self.cell.add_mass(-pan.grams)
                self.world.packets.setdefault(packet, []).append(pan)
            self._truth.append({"dose": dose, "destination": f"packet:{packet}",
                                "true_g": round(pan.grams if pan is not None else 0.0, 4),
                                "herb": pan.herb if pan is not None else "", "t": round(self._t, 3)})
            self._last_weigh = (0.0, False)
            yield POUR_TILT_S
            return {}
        return run()
