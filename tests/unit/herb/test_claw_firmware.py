"""ClawFirmware commands, errors, faults and time model."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from dispense_common import errors
from dispense_common.errors import FirmwareError
from sim_hardware.claw_firmware import (POUR_DWELL_S, POUR_TILT_S, TURNTABLE_HOLDERS, TURNTABLE_SPEED,
                                        ClawFirmware, default_drawers)
from master_node.formulary import DEFAULT_PACKETS, cell_packets
from vision_node import kinematics as kin

DT = 0.05


class Host:
    def __init__(self, seed=1, drawers=None):
        self.fw = ClawFirmware(drawers if drawers is not None else default_drawers(), seed=seed)
        self.req = 0
        self.other = []

    def start(self, name, **args):
        self.req += 1
        self.fw.handle(self.req, name, {k: str(v) for k, v in args.items()})
        return self.req

    def wait(self, req, limit_s=120.0, dt=DT):
        end = self.fw.sim_time + limit_s
        while self.fw.sim_time < end:
            for ev in self.fw.tick(dt):
                if ev.req_id == req and ev.kind in ("done", "error"):
                    return ev
                self.other.append(ev)
        raise AssertionError("command did not finish")

    def run(self, name, **args):
        ev = self.wait(self.start(name, **args))
        if ev.kind == "error":
            raise FirmwareError(int(ev.fields["code"]), ev.fields["text"])
        return ev.fields


def total_g(fw):
    """Herbs anywhere in the cell: drawers, claw, pan, packets and the floor."""
    w = fw.world
    return (sum(d.physics.grams for d in w.at_slot.values()) + (w.held.grams if w.held else 0.0)
            + (w.pan.grams if w.pan else 0.0) + sum(p.grams for ps in w.packets.values() for p in ps)
            + sum(p.grams for p in w.floor))


@pytest.fixture
def host():
    h = Host()
    h.run("HOME")
    return h


def test_id_and_status():
    h = Host()
    assert h.fw.handle(1, "ID", {})["device"] == "claw_cell"
    st = h.fw.handle(2, "STATUS", {})
    assert st["state"] == "idle" and st["homed"] == "0" and st["open"] == "-"


def test_motion_needs_home_and_valid_arguments():
    h = Host()
    with pytest.raises(FirmwareError) as e:
        h.start("MOVE", x=10, y=10, z=10)
    assert e.value.code == errors.NOT_HOMED
    h.run("HOME")
    with pytest.raises(FirmwareError) as e:
        h.start("MOVE", x=600, y=10, z=10)
    assert e.value.code == errors.OUT_OF_RANGE
    with pytest.raises(FirmwareError) as e:
        h.start("MOVE", x="left", y=10, z=10)
    assert e.value.code == errors.BAD_ARGUMENT
    with pytest.raises(FirmwareError) as e:
        h.start("FLY")
    assert e.value.code == errors.UNKNOWN_COMMAND


def test_busy_and_estop(host):
    req = host.start("MOVE", x=400, y=400, z=100)
    with pytest.raises(FirmwareError) as e:
        host.start("JOINTS", j1=0, j2=0, j3=0)
    assert e.value.code == errors.BUSY
    host.fw.tick(0.1)
    host.fw.handle(99, "ESTOP", {})
    ev = next(ev for ev in host.fw.tick(DT) if ev.req_id == req)
    assert ev.kind == "error" and ev.fields["code"] == str(errors.ESTOP)
    with pytest.raises(FirmwareError) as e:
        host.start("MOVE", x=10, y=10, z=10)
    assert e.value.code == errors.ESTOP
    host.fw.handle(100, "RESET", {})
    host.run("MOVE", x=10, y=10, z=10)


def test_blended_move_is_faster_than_point_to_point(host):
    t0 = host.fw.sim_time
    host.run("MOVE", x=300, y=300, z=200)
    seq = host.fw.sim_time - t0
    host.run("MOVE", x=0, y=0, z=400)
    t0 = host.fw.sim_time
    host.run("MOVE", x=300, y=300, z=200, path="blend")
    assert host.fw.sim_time - t0 < 0.6 * seq


def test_open_grasp_place_weigh_pour_truth(host):
    host.run("OPEN", drawer="d0")
    assert host.fw.handle(0, "STATUS", {})["open"] == "d0"
    held = int(host.run("GRASP", drawer="d0", x=70, y=85, width=60)["held"])
    assert held > 0
    true_g = host.fw.world.held.grams
    host.run("PLACE")
    grams = float(host.run("WEIGH")["grams"])
    assert grams == pytest.approx(host.fw.world.pan.grams, abs=0.3)  # what reached the pan
    host.run("POUR", packet=2, dose="lilyturf-1")
    truth = host.fw.truth()
    (t,) = [t for t in truth if t["destination"] == "packet:2"]
    dropped = sum(t["true_g"] for t in truth if t["destination"] == "floor")
    assert t["dose"] == "lilyturf-1"
    assert t["true_g"] + dropped == pytest.approx(true_g, abs=1e-3)
    assert host.fw.truth() == []  # truth() clears


def test_remove_takes_back_and_return_puts_in_drawer(host):
    host.run("OPEN", drawer="d2")
    host.run("GRASP", drawer="d2", x=70, y=85, width=90)
    host.run("PLACE")
    before = float(host.run("WEIGH")["grams"])
    assert int(host.run("REMOVE", grams=before / 2)["held"]) > 0
    after = float(host.run("WEIGH")["grams"])
    assert 0.2 * before < before - after < 0.9 * before
    with pytest.raises(FirmwareError) as e:
        host.start("GRASP", drawer="d2", x=70, y=85, width=50)  # the claw is full
    assert e.value.code == errors.BAD_ARGUMENT
    stock = host.fw.world.at_slot[2].physics.grams
    held = host.fw.world.held.grams
    host.run("RETURN", drawer="d2")
    dest = [t for t in host.fw.truth() if t["destination"] == "drawer:d2"]
    assert dest and host.fw.world.at_slot[2].physics.grams == pytest.approx(stock + dest[0]["true_g"])
    assert dest[0]["true_g"] <= held + 5e-5  # the ground truth is recorded to 4 decimals


def test_remove_after_a_pour_finds_the_pan_empty(host):
    host.run("OPEN", drawer="d0")
    host.run("GRASP", drawer="d0", x=70, y=85, width=60)
    host.run("PLACE")
    start = total_g(host.fw)
    pour = host.start("POUR", packet=0)
    remove = host.start("REMOVE", grams=3)  # the arm waits over the pan while it pours
    assert host.wait(pour).kind == "done"
    ev = host.wait(remove)
    assert ev.kind == "done" and ev.fields["held"] == "0"
    assert host.fw.world.held is None
    assert total_g(host.fw) == pytest.approx(start)
    assert abs(float(host.run("WEIGH")["grams"])) < 0.3


def test_estop_after_the_jaws_close_leaves_the_herbs_in_the_claw(host):
    host.run("OPEN", drawer="d0")
    start = total_g(host.fw)
    drawer = host.fw.world.at_slot[0].physics
    stock = drawer.grams
    req = host.start("GRASP", drawer="d0", x=70, y=85, width=60)
    while drawer.grams == stock:
        host.fw.tick(DT)
    host.fw.handle(99, "ESTOP", {})
    assert [ev.kind for ev in host.fw.tick(DT) if ev.req_id == req] == ["error"]
    assert host.fw.world.held.grams == pytest.approx(stock - drawer.grams)
    assert int(host.fw.handle(100, "STATUS", {})["holding"]) > 0
    assert total_g(host.fw) == pytest.approx(start)


def test_estop_during_remove_leaves_the_scoop_in_the_claw(host):
    host.run("OPEN", drawer="d0")
    host.run("GRASP", drawer="d0", x=70, y=85, width=60)
    host.run("PLACE")
    start = total_g(host.fw)
    on_pan = host.fw.world.pan.grams
    req = host.start("REMOVE", grams=3)
    while host.fw.world.pan.grams == on_pan:
        host.fw.tick(DT)
    host.fw.handle(99, "ESTOP", {})
    assert [ev.kind for ev in host.fw.tick(DT) if ev.req_id == req] == ["error"]
    assert host.fw.world.held.grams == pytest.approx(on_pan - host.fw.world.pan.grams)
    assert total_g(host.fw) == pytest.approx(start)


def test_grasp_errors(host):
    with pytest.raises(FirmwareError) as e:
        host.start("GRASP", drawer="d0", x=70, y=85, width=60)
    assert e.value.code == errors.BAD_ARGUMENT  # drawer closed
    host.run("OPEN", drawer="d0")
    host.fw.inject("empty", drawer="d0")
    with pytest.raises(FirmwareError) as e:
        host.run("GRASP", drawer="d0", x=70, y=85, width=60)
    assert e.value.code == errors.EMPTY
    with pytest.raises(FirmwareError) as e:
        host.start("OPEN", drawer="d1")
    assert e.value.code == errors.BAD_ARGUMENT  # another drawer is open


def test_grasp_failed_when_nothing_is_caught():
    drawers = default_drawers()
    h = Host(drawers=drawers)
    h.run("HOME")
    h.run("OPEN", drawer="d0")
    d = h.fw.world.at_slot[0].physics
    d.pieces = d.pieces.take(d.pieces.x > 120)  # herbs only along the far wall
    d._surface = None
    with pytest.raises(FirmwareError) as e:
        h.run("GRASP", drawer="d0", x=20, y=85, width=30)
    assert e.value.code == errors.GRASP_FAILED


def test_drawer_jammed_then_opens(host):
    host.fw.inject("drawer_jammed", drawer="d3")
    with pytest.raises(FirmwareError) as e:
        host.run("OPEN", drawer="d3")
    assert e.value.code == errors.DRAWER_JAMMED
    assert host.fw.handle(0, "STATUS", {})["open"] == "-"
    host.run("OPEN", drawer="d3")
    host.run("CLOSE", drawer="d3")
    assert host.fw.handle(0, "STATUS", {})["open"] == "-"


def test_tags_unreadable_and_misplaced(host):
    assert host.fw.handle(1, "TAG", {"drawer": "d1"})["tag"] == "TAG-radix_glehniae"
    host.fw.inject("tag_unreadable", drawer="d1")
    with pytest.raises(FirmwareError) as e:
        host.fw.handle(2, "TAG", {"drawer": "d1"})
    assert e.value.code == errors.TAG_UNREADABLE
    assert host.fw.handle(3, "TAG", {"drawer": "d1"})["tag"] == "TAG-radix_glehniae"
    host.fw.inject("misplaced", drawer="d1", **{"with": "d4"})
    assert host.fw.handle(4, "TAG", {"drawer": "d1"})["tag"] == "TAG-dried_rehmannia_root"
    host.run("OPEN", drawer="d1")
    host.run("GRASP", drawer="d1", x=70, y=85, width=60)
    assert host.fw.world.held.herb == "dried_rehmannia_root"


def test_loadcell_faults_and_tare(host):
    host.run("TARE")
    assert abs(float(host.run("WEIGH")["grams"])) < 0.15
    host.fw.inject("loadcell_drift", g_per_s=0.5)
    host.run("MOVE", x=100, y=100, z=300)
    host.run("MOVE", x=400, y=400, z=300)
    assert float(host.run("WEIGH")["grams"]) > 0.5
    host.run("TARE")
    host.fw.inject("loadcell_drift", g_per_s=0.0)
    host.fw.inject("loadcell_spike", grams=500.0, samples=3)
    t0 = host.fw.sim_time
    assert abs(float(host.run("WEIGH")["grams"])) < 0.3  # the spike is outwaited, not reported
    assert host.fw.sim_time - t0 > 0.5


def test_pan_job_time_does_not_depend_on_the_arm_with_coarse_ticks():
    def pour_s(with_arm):
        h = Host()
        h.run("HOME")
        t0 = h.fw.sim_time
        req = h.start("POUR", packet=0)
        if with_arm:
            h.start("JOINTS", j1=10, j2=20, j3=30)  # its steps end inside the ticks
        return float(h.wait(req, dt=0.25).fields["t"]) - t0
    assert pour_s(with_arm=True) == pytest.approx(pour_s(with_arm=False), abs=1e-3)


def test_telemetry(host):
    host.fw.handle(1, "TELEM", {"hz": "5"})
    evs = host.fw.tick(1.0)
    w = [e for e in evs if e.name == "W"]
    ax = [e for e in evs if e.name == "AX"]
    assert len(w) == 5 and {"grams", "counts", "stable", "t"} <= set(w[0].fields)
    assert {e.fields["axis"] for e in ax} == {"X", "Y", "Z"}
    assert ax[0].fields["steps"] == str(int(round(float(ax[0].fields["mm"]) * 1000)))
    host.fw.handle(2, "TELEM", {"hz": "0"})
    assert host.fw.tick(1.0) == []


def test_telemetry_at_rest_comes_at_the_idle_rate(host):
    assert host.fw.handle(1, "TELEM", {"hz": "5", "idle_hz": "0.5"}) == {"hz": "5", "idle_hz": "0.5"}
    assert len([e for e in host.fw.tick(4.0) if e.name == "W"]) == 2
    host.fw.handle(2, "WEIGH", {})
    assert len([e for e in host.fw.tick(0.4) if e.name == "W"]) == 2, "the pan at work is reported at hz"


def test_same_commands_same_grams():
    def once():
        h = Host(seed=7)
        h.run("HOME")
        h.run("OPEN", drawer="d5")
        h.run("GRASP", drawer="d5", x=50, y=70, width=45)
        return h.fw.world.held.grams, h.fw.sim_time
    assert once() == once()


def test_world_exposes_the_open_drawer_for_the_camera(host):
    assert host.fw.world.open_scene() == (None, None)
    host.run("OPEN", drawer="d4")
    slot, drawer = host.fw.world.open_scene()
    assert slot.index == 4 and drawer.herb.key == "dried_rehmannia_root"
    np.testing.assert_allclose(host.fw.world.joints, kin.GRASP_JOINTS)


def test_a_blended_move_out_of_an_open_drawer_comes_down_only_once_clear_of_it(host):
    """The arm waits above the next grasp's point while the pan settles (claw_cell_node.cell.
    park_point); a REMOVE from there must not come down towards the pan while the tips are still
    over the drawer, or they would meet its front wall."""
    from claw_cell_node.cell import TRAVEL_Z, park_point
    from claw_cell_node.retrieval import Scan
    slot = kin.DrawerSlot(3)  # top row: its rim is the highest
    lo = slot.origin()[:2]
    hi = lo + np.array(kin.DRAWER_INNER)

    def over_drawer(platform):
        tip = np.asarray(platform, float)[:2] + kin.claw_tip(*kin.GRASP_JOINTS)[:2]
        return bool(np.all(lo <= tip) and np.all(tip <= hi))
    segments = []
    segment = host.fw._segment

    def recorded(target, *args, **kwargs):
        start = host.fw.world.platform.copy()
        segments.append((start, np.asarray(target, float), over_drawer(start), over_drawer(target)))
        return segment(target, *args, **kwargs)
    host.fw._segment = recorded
    host.run("OPEN", drawer="d3", path="blend")
    host.run("GRASP", drawer="d3", x=70, y=85, width=60, path="blend")
    host.run("PLACE", path="blend")
    park = park_point(slot, Scan(70.0, 85.0, 0.5, 25.0), [0.0, 0.0, TRAVEL_Z], TRAVEL_Z)
    host.run("MOVE", x=park[0], y=park[1], z=park[2], path="blend")
    del segments[:]
    host.run("REMOVE", grams=1.0, path="blend")
    leaving = [(a, b) for a, b, over_a, over_b in segments if over_a and not over_b]
    assert leaving and all(b[2] >= a[2] - 1e-6 for a, b in leaving), "came down while over the drawer"
    assert segments[-2][1][2] < TRAVEL_Z, "the scoop goes down into the pan after all"


def test_a_person_empties_the_pan_and_the_claw_by_hand(host):
    host.run("OPEN", drawer="d0")
    host.run("GRASP", drawer="d0", x=70, y=85, width=60)
    host.run("PLACE")
    host.run("GRASP", drawer="d0", x=40, y=60, width=40)
    on_pan, in_claw = host.fw.world.pan.grams, host.fw.world.held.grams
    host.fw.truth()
    host.fw.inject("pan_emptied")
    host.fw.inject("claw_emptied")
    assert float(host.run("WEIGH")["grams"]) == pytest.approx(0.0, abs=0.1)
    assert host.fw.handle(0, "STATUS", {})["holding"] == "0"
    assert [(t["destination"], t["true_g"]) for t in host.fw.truth()] == [
        ("by hand", pytest.approx(on_pan, abs=1e-3)), ("by hand", pytest.approx(in_claw, abs=1e-3))]


def test_span_sets_the_pan_to_read_a_test_weight_and_refuses_an_empty_pan():
    h = Host()
    h.run("TARE")
    with pytest.raises(FirmwareError) as refused:
        h.run("SPAN", ref=500)
    assert refused.value.code == errors.OUT_OF_RANGE and "for a 500 g test weight: not adjusted" in refused.value.text
    h.fw.inject("loadcell_span", fraction=0.03)
    h.run("TARE")
    h.fw.inject("test_weight", grams=500.0)
    assert float(h.run("WEIGH")["grams"]) == pytest.approx(515.0, abs=0.3)
    done = h.run("SPAN", ref=500)
    assert float(done["grams"]) == 500.0 and float(done["was"]) == pytest.approx(515.0, abs=0.3)
    assert float(h.run("WEIGH")["grams"]) == pytest.approx(500.0, abs=0.2)


def test_the_example_cell_fills_as_many_packets_as_the_simulated_turntable_holds():
    herb_cell = Path(__file__).parents[3] / "master_node" / "data" / "herb_cell.yaml"
    assert cell_packets(yaml.safe_load(herb_cell.read_text()), herb_cell.name) == TURNTABLE_HOLDERS == DEFAULT_PACKETS


def test_a_pour_turns_the_packets_holder_under_the_pan_the_shorter_way_round():
    h = Host()
    h.run("HOME")
    per_holder = 360.0 / TURNTABLE_HOLDERS / TURNTABLE_SPEED
    taken = []
    for packet in (0, 1, 4, 0, 7):  # from the last herb's packet 4 back to the next herb's first
        t0 = h.fw.sim_time
        h.run("POUR", packet=packet)
        taken.append(round((h.fw.sim_time - t0 - 2 * POUR_TILT_S - POUR_DWELL_S) / per_holder))
    assert taken == [0, 1, 3, 4, 1]
    with pytest.raises(FirmwareError) as info:
        h.run("POUR", packet=TURNTABLE_HOLDERS)
    assert info.value.code == errors.OUT_OF_RANGE
