"""Performance and scale of the cell's ROS 2 graph: latency, speed-up, scale and resource use.

    python -m bench.performance [--smoke] [--rate 60] [--keep]

Every cell runs as the launcher starts it, each node its own process on its own ROS domain
(localhost discovery), on simulated hardware. Two instruments are swapped in (bench.perf_graph):
the simulated hardware logs every frame on the controllers' links with CLOCK_MONOTONIC, which
all processes share, and the recorder logs when each dose record is on disk; in the latency run
the master and shelves also log when their callbacks run, to split the latency into hops.

1. Latency. Prescriptions of one small granule dose each go to the powder cell, one at a time
   (the one bowl serves one prescription at a time), to the shelves in turn, each sent when the
   cell is idle. From a prescription's publish to the first CMD
   frame reaching its shelf's controller; from the end of a dose's device work (its last frame
   from the controller, the reply to the spoon check after the pour) to its DoseRecord in a
   subscriber and on disk. Beside them the floor: a bare rclpy ping-pong between two processes
   with the intake QoS, measured in the same run. A shelf's first dose and one in FULL_EVERY
   after it is a whole spoonful (about 130 simulated s: the platform's strokes alone take
   4 x 25 s, powder paper §4); the others are stopped by the cell itself at the gallipot check
   (a swap of two gallipots is injected), about 5 simulated s. Up to the first command both
   kinds take the same path, and both end in an action result and a DoseRecord; the table
   shows them apart.
2. Speed-up. The demo's prescriptions (dispense_tools.demo: Yi Guan Jian as granules and as
   five raw-herb packets), signed, with every node a separate process (the granule order alone
   on the powder cell if the herb order does not finish, which the output then says):
   simulated seconds over wall seconds. Then a small prescription at rate 1 and at the high
   rate with the same seed: every dose's load-cell and true grams, compared (they can differ by
   a few hundredths of a gram: docs/architecture.md, Determinism).
3. Scale. Powder cells of 1, 2, 5, 10 and 20 shelves (bench.perf_cells; the shelves composed in
   one process, bench.perf_shelves) with one lift and one master, one prescription of
   SCALE_ITEMS one-dose items at a time (one bowl holds one prescription): prescriptions per
   simulated hour, the master's CPU time per prescription, idle CPU per simulated second and
   memory per process.
   Then a pharmacy: PHARMACY_CELLS powder cells of PHARMACY_SHELVES shelves and
   PHARMACY_HERB_CELLS herb cells on one domain under one master (each cell's lift, claw cell
   and vision its own process, every shelf composed in one process), PHARMACY_ORDERS
   prescriptions sent at once, a share PHARMACY_HERB_SHARE of them one-packet raw-herb orders;
   once a third of a kind are done the last cell of that kind is taken offline (the master's
   offline_cells parameter). Prescriptions per simulated hour, the master's CPU time per
   prescription, memory per process, how many moved, all finished, per cell.
4. Resource use: CPU and resident memory of every process of the demo's cell, idle and under
   the demo's load (/proc/<pid>/stat and status).

Simulated seconds (sim s) are the simulation's clock; wall seconds (wall s) are elapsed time on
this machine, which other work shares: the 1-minute load average is reported with each figure.
"""
import argparse
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time

from bench import perf_cells
from bench.common import print_table, write_results
from bench.perf_compare import SMALL_DOSE_G, SMALL_ITEMS, run_small
from bench.perf_graph import python_module, running
from bench.perf_stats import FrameIndex, cpu_percent, read_disk_log, read_frame_log, sample_process, summary_ms
from bench.perf_trace import read_trace
from dispense_tools.launcher import ROOT, load_cell
from tests.ros_graph import graph_env, running as running_process, set_string_parameter

# assumption: the demo's default rate (dispense_tools/demo.py); higher rates mostly starve the
# two cores with /clock traffic (see docs/performance.md) rather than finishing sooner.
HIGH_RATE = 60.0
SEED = 7  # the example cell's seed (config/example_cell.yaml)
# By shelf, slot 1's medicine (perf_compare.SMALL_ITEMS: the shortest move). Slot 2 holds the
# medicine whose gallipot is swapped with slot 3's by the injected fault.
FULL_DOSE = dict(enumerate(SMALL_ITEMS, start=1))
STOPPED_DOSE = {1: "MAIDONG", 2: "GOUQIZI"}
SWAPPED_SLOTS = {"a": 2, "b": 3}
# assumption: a shelf's first dose and one in 50 after it is whole (4 of 200): enough to show the
# whole-dose path beside the stopped one, since each whole dose costs ~130 sim s against ~5.
FULL_EVERY = 50
TARGET_RATIO = 10.0  # the brief: p99 <= 10 x the floor
TARGET_SPEEDUP = 30.0  # the brief
SCALE_SHELVES = (1, 2, 5, 10, 20)
SCALE_ITEMS = 4  # assumption: a small formula; with 4 shelves or more, 4 shelves weigh at once
SCALE_RATE = 30.0  # assumption: 21 firmware models tick at 80 Hz each; higher rates only lag
# The brief's example pharmacy has 4 powder cells of 5 shelves and 500 prescriptions. At the
# ~130 sim s a one-dose prescription takes and the ~13x that 20 composed shelves reach on these
# two cores (scale.n20.sim_per_wall), that is some 20 wall minutes: so 4 cells of 2 shelves
# and 60 prescriptions, which keep the benchmark inside its 15 minutes. Beside them the brief's 2
# herb cells; one prescription in five is raw herbs (one herb, one packet: about as long on a claw
# as a one-dose granule order on a shelf), taken from the powder ones so that the run's
# simulated and wall time stay about what 60 powder prescriptions took.
PHARMACY_CELLS, PHARMACY_SHELVES, PHARMACY_ORDERS = 4, 2, 60
PHARMACY_HERB_CELLS, PHARMACY_HERB_SHARE = 2, 0.2
IDLE_S = 3.0  # wall seconds an idle cell is sampled
DEMO_TIMEOUT_S = 300.0  # wall s; the demo is ~1600 sim s with the raw herbs, at 5-30 sim s per wall s
STALL_TIMEOUT_S = 60.0  # wall s; a whole dose takes ~130 sim s, 5-25 wall s on a loaded machine


def load_avg() -> float:
    return round(os.getloadavg()[0], 2)


def sample_all(procs) -> dict:
    now = time.monotonic()
    return {label: sample_process(proc.pid, now) for label, proc in procs}


# -- 0. the floor -------------------------------------------------------------------------------

def floor(count: int, log: pathlib.Path, pong_executor: str = "single") -> dict:
    """One-way and round-trip times of a bare rclpy ping-pong between two fresh processes
    (their stderr goes to `log`)."""
    env = graph_env()
    pong = python_module("bench.perf_ping", "pong", "--executor", pong_executor)
    # A ping waits up to 1 s for its answer; a slow pong (rclpy's MultiThreadedExecutor here, 10-30
    # of 500 unanswered within 1 s) would stretch the run past any fixed timeout, so ping stops
    # sending after 80 s: 20 s for discovery, 80 s of pings and its last second fit in 110 s.
    ping = python_module("bench.perf_ping", "ping", "--count", str(count), "--timeout", "20", "--budget-s", "80")
    load = load_avg()
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "ab") as errors, running_process(pong, env, lifetime_s=120, cwd=ROOT, stderr=errors):
        with running_process(ping, env, lifetime_s=120, cwd=ROOT, stdout=subprocess.PIPE, stderr=errors) as proc:
            out, _ = proc.communicate(timeout=110)
    data = json.loads(out)
    return {"one_way": summary_ms(data["one_way_ns"]), "rtt": summary_ms(data["rtt_ns"]),
            "lost": data["lost"], "sent": data["sent"], "load": load}


# -- 1. latency ---------------------------------------------------------------------------------

def latency_order(index: int, shelf: int, full: bool) -> dict:
    medicine = (FULL_DOSE if full else STOPPED_DOSE)[shelf]
    return {"id": f"LAT-{index:04d}", "prescriber": "Dr Lin", "source": "bench", "formula": "latency",
            "kind": "granules", "doses": 1, "notes": "",
            "items": [{"medicine": medicine, "amount": SMALL_DOSE_G, "unit": "g"}]}


def dose_of(order: dict) -> str:
    return f"{order['id']}/0/0/0"  # master_node.planning: <prescription>/<item>/<packet>/<part>


def latency(run_dir: pathlib.Path, rate: float, count: int, floor_idle_pings: int) -> dict:
    """`count` one-dose prescriptions, each sent to an idle cell; a shelf's first dose and every
    FULL_EVERY-th after it is a whole one. A shelf whose dose gets no record within
    STALL_TIMEOUT_S is stalled: the master keeps that dose in flight and sends that shelf
    nothing more, so the run goes on with the other shelf and reports the stall."""
    cell = load_cell(ROOT / "config" / "powder_only_cell.yaml")
    sent: dict[str, tuple[int, int, bool]] = {}  # prescription -> (publish ns, shelf, full)
    stalled: list[str] = []
    with running(cell, run_dir, rate, SEED, bag=True, trace=True) as (launcher, client):
        if not client.wait_ready([1, 2]):
            raise RuntimeError(f"the powder cell did not come up; see {run_dir / 'logs'}")
        for shelf in (1, 2):
            client.inject(f"shelf_{shelf}", "misplaced", SWAPPED_SLOTS)
        idle0 = sample_all(launcher.procs)
        idle_floor = floor(floor_idle_pings, run_dir / "ping.log")  # the cell is idle meanwhile
        idle1 = sample_all(launcher.procs)
        load_before = load_avg()
        live, doses = {1, 2}, {1: 0, 2: 0}
        outstanding: dict[int, tuple[dict, int]] = {}
        start_ns = time.monotonic_ns()
        while live and (len(sent) < count or outstanding):
            if not outstanding and len(sent) < count:
                shelf = min(live, key=lambda s: (doses[s], s))
                order = latency_order(len(sent), shelf, doses[shelf] % FULL_EVERY == 0)
                sent[order["id"]] = (client.publish(order), shelf, doses[shelf] % FULL_EVERY == 0)
                outstanding[shelf] = (order, sent[order["id"]][0])
                doses[shelf] += 1
            for shelf, (order, t) in list(outstanding.items()):
                if dose_of(order) in client.record_ns:
                    del outstanding[shelf]
                elif time.monotonic_ns() - t > STALL_TIMEOUT_S * 1e9:
                    stalled.append(order["id"])
                    live.discard(shelf)
                    del outstanding[shelf]
            dead = launcher.check()
            if dead:
                raise RuntimeError(f"process exited: {', '.join(dead)}; see {run_dir / 'logs'}")
            time.sleep(0.002)
        end_ns = time.monotonic_ns()
        time.sleep(1.0)  # the recorder's last fsync and the logs' last lines
        records, record_ns = dict(client.records), dict(client.record_ns)
    frames = FrameIndex(read_frame_log(run_dir / "frames.tsv"))
    wall = (end_ns - start_ns) / 1e9
    result = analyse_latency(sent, records, record_ns, frames, read_disk_log(run_dir / "disk.tsv"),
                             read_trace(run_dir / "trace.tsv"), start_ns)
    result.update({"wall_s": wall, "speed": (frames.sim_at(end_ns) - frames.sim_at(start_ns)) / wall,
                   "load_before": load_before, "load_after": load_avg(), "idle_floor": idle_floor,
                   "idle_cpu": {k: cpu_percent(idle0[k], idle1[k]) for k in idle0 if idle0[k] and idle1[k]},
                   "stalled": stalled, "dropped_goal_responses": dropped_goal_responses(run_dir / "logs")})
    return result


def dropped_goal_responses(log_dir: pathlib.Path) -> int:
    """Goal responses rclpy's ActionClient threw away (ros2/rclpy#1123); dispense_tools.action_client closes the race: the
    response was taken by another executor thread before send_goal_async had registered it."""
    return sum(path.read_text(errors="replace").count("Ignoring unexpected goal response")
               for path in log_dir.glob("*.log"))


def analyse_latency(sent, records, record_ns, frames: FrameIndex, disk, trace, start_ns: int) -> dict:
    first, first_full, first_stopped, bus, on_disk, device_sim = [], [], [], [], [], []
    hops: dict[str, list[int]] = {}
    first_names, idle_commands, disk_missing = set(), 0, 0
    last_record_ns = {1: start_ns, 2: start_ns}  # a shelf's previous dose ended here

    def hop(name, a, b):
        if a is not None and b is not None:
            hops.setdefault(name, []).append(b - a)

    for pid, (t, shelf, full) in sorted(sent.items(), key=lambda item: item[1][0]):
        dose, device = f"{pid}/0/0/0", f"shelf_{shelf}"
        idle_commands += len([e for e in frames.commands_between(last_record_ns[shelf], t) if e.device == device])
        cmd = frames.first_command_after(device, t)
        if cmd is not None:
            first_names.add(cmd.command)
            first.append(cmd.t_ns - t)
            (first_full if full else first_stopped).append(cmd.t_ns - t)
        if dose not in record_ns:  # stalled: its shelf got nothing after it
            continue
        done = last_record_ns[shelf] = record_ns[dose]
        end = frames.last_device_frame_before(device, done)
        if cmd is None or end is None or cmd.t_ns > done:
            raise RuntimeError(f"{pid}: no frames of {device} between its publish and its record")
        bus.append(done - end.t_ns)
        if dose in disk:
            on_disk.append(disk[dose] - end.t_ns)
        else:
            disk_missing += 1
        if full:
            device_sim.append(end.sim_s - cmd.sim_s)
        def mark(name, key=dose):
            return trace.get((name, key))
        hop("publish -> master intake callback", t, mark("master.intake", pid))
        # The goal is sent from inside the intake callback when the shelf's server is up.
        hop("master intake -> goal sent (validate, ledger, plan)", mark("master.intake", pid),
            mark("master.goal_sent"))
        hop("goal sent -> intake callback returns", mark("master.goal_sent"), mark("master.intake_end", pid))
        hop("goal sent -> shelf goal callback", mark("master.goal_sent"), mark("shelf.goal"))
        hop("shelf goal callback -> execute", mark("shelf.goal"), mark("shelf.execute"))
        hop("execute -> first CMD at the controller", mark("shelf.execute"), cmd.t_ns)
        hop("last device frame -> shelf execute returns", end.t_ns, mark("shelf.execute_end"))
        hop("execute returns -> master result callback", mark("shelf.execute_end"), mark("master.result"))
        hop("master result -> DoseRecord published", mark("master.result"), mark("master.record"))
        hop("DoseRecord published -> subscriber", mark("master.record"), done)
        hop("DoseRecord published -> on disk (fsync)", mark("master.record"), disk.get(dose))
    ok = sum(1 for pid in sent if f"{pid}/0/0/0" in records and records[f"{pid}/0/0/0"].error_code == 0)
    return {"first": summary_ms(first), "first_full": summary_ms(first_full),
            "first_stopped": summary_ms(first_stopped), "bus": summary_ms(bus), "disk": summary_ms(on_disk),
            "hops": {name: summary_ms(v) for name, v in hops.items()}, "first_commands": sorted(first_names),
            "idle_commands": idle_commands, "disk_missing": disk_missing, "doses_ok": ok,
            "device_sim_s": sum(device_sim) / len(device_sim) if device_sim else float("nan")}


# -- 2. the demo: speed-up and resource use -----------------------------------------------------

def idle_then_orders(launcher, client, orders: list, timeout_s: float):
    """Sample every process over IDLE_S of an idle cell, then publish the orders and wait for
    their final statuses: (idle sample before, after, first publish ns, last final status ns,
    prescription ids, all finished, labels of processes that exited)."""
    idle0 = sample_all(launcher.procs)
    time.sleep(IDLE_S)
    idle1 = sample_all(launcher.procs)
    t0 = time.monotonic_ns()
    for order in orders:
        client.publish(order)
    ids = [o["id"] for o in orders]
    finished = client.wait_final(ids, timeout_s, launcher)
    t1 = max(client.final_ns.values()) if client.final_ns else time.monotonic_ns()
    return idle0, idle1, t0, t1, ids, finished, launcher.check()


def demo(run_dir: pathlib.Path, rate: float, herb: bool, timeout_s: float) -> dict:
    from dispense_common.signing import ensure_dev_keys, load_private_key, signed
    from dispense_tools.demo import prescriptions
    keys = ensure_dev_keys(run_dir / "keys", "bench-dev")
    key = load_private_key(keys.private_key)
    wanted = prescriptions(time.strftime("%Y%m%d-%H%M%S"))
    if not herb:
        wanted = {"granules": wanted["granules"]}
    orders = [signed(d, key, keys.signer_id) for d in wanted.values()]
    cell = load_cell(ROOT / "config" / ("example_cell.yaml" if herb else "powder_only_cell.yaml"))
    master = {"require_signatures": True, "trusted_keys": str(keys.trusted)}
    operator = {"operator_key": key, "operator_id": keys.signer_id}
    with running(cell, run_dir, rate, SEED, master=master, bag=True, operator=operator) as (launcher, client):
        if not client.wait_ready([1, 2], herb_prefixes=[""] if herb else []):
            raise RuntimeError(f"the demo's cell did not come up; see {run_dir / 'logs'}")
        load_idle = load_avg()
        idle0, idle1, t0, t1, ids, finished, exited = idle_then_orders(launcher, client, orders, timeout_s)
        busy1 = sample_all(launcher.procs)
        time.sleep(1.0)  # the last ground truth trails the last record
        records, truth = dict(client.records), dict(client.truth)
        statuses = {p: client.statuses[p][-1].state for p in ids if client.statuses.get(p)}
    frames = FrameIndex(read_frame_log(run_dir / "frames.tsv"))
    sim_s, wall_s = frames.sim_at(t1) - frames.sim_at(t0), (t1 - t0) / 1e9
    delivered: dict[str, float] = {}  # dose -> true grams in the bowl or its packet (as the demo counts)
    for (dose, destination), grams in truth.items():
        if destination == "bowl" or destination.startswith("packet"):
            delivered[dose] = delivered.get(dose, 0.0) + grams
    within = sum(1 for r in records.values() if r.error_code == 0 and r.dose_id in delivered
                 and abs(delivered[r.dose_id] - r.target_g) <= r.tolerance_g + 1e-9)
    procs = {}
    for label in idle1:
        a, b, c = idle0[label], idle1[label], busy1[label]
        if a and b and c:
            procs[label] = {"idle_cpu_pct": cpu_percent(a, b), "load_cpu_pct": cpu_percent(b, c),
                            "idle_rss_mb": b.rss_mb, "load_rss_mb": c.rss_mb, "threads": c.threads}
    return {"finished": finished, "orders": len(orders), "statuses": statuses, "doses": len(records),
            "doses_within": within, "sim_s": sim_s, "wall_s": wall_s, "speedup": sim_s / wall_s,
            "procs": procs, "load_idle": load_idle, "load_after": load_avg(), "cell": cell["name"],
            "dropped_goal_responses": dropped_goal_responses(run_dir / "logs"), "exited": exited}


def compare(small_high: dict, small_ref: dict) -> dict:
    """Each dose's grams at the reference rate beside the high rate; NaN if a dose is missing."""
    rows = []
    for dose in sorted(set(small_high["doses"]) | set(small_ref["doses"])):
        a, b = small_ref["doses"].get(dose, {}), small_high["doses"].get(dose, {})
        for key in ("measured_g", "true_g"):
            x, y = a.get(key), b.get(key)
            rows.append([dose, key, x, y, abs(x - y) if x is not None and y is not None else float("nan")])
    diffs = [row[4] for row in rows]
    worst = max(diffs) if diffs and all(d == d for d in diffs) else float("nan")
    return {"rows": rows, "max_abs_diff_g": worst}


# -- 3. scale -----------------------------------------------------------------------------------

def scale(run_dir: pathlib.Path, shelves: int, count: int, items: int, rate: float, timeout_s: float) -> dict:
    cell_dir = run_dir / f"scale_{shelves}"
    made = perf_cells.write_scale_cell(cell_dir, shelves)
    cell = perf_cells.cell_file(cell_dir, made, shelves)
    orders = perf_cells.scale_orders(made["data_dir"], made["gallipots"], count, items, SMALL_DOSE_G,
                                     f"SCALE{shelves}")
    with running(cell, cell_dir, rate, SEED) as (launcher, client):
        launcher.spawn("shelves", python_module(
            "bench.perf_shelves", "--ports-file", str(cell_dir / "logs" / "ports.json"),
            "--shelves", json.dumps(perf_cells.shelf_specs(made)), "--state-dir", str(cell_dir / "state")))
        if not client.wait_ready(list(range(1, shelves + 1)), timeout_s=120):
            raise RuntimeError(f"the {shelves}-shelf cell did not come up; see {cell_dir / 'logs'}")
        idle0, idle1, t0, t1, ids, finished, exited = idle_then_orders(launcher, client, orders, timeout_s)
        after = sample_all(launcher.procs)
        states = [client.statuses[p][-1].state for p in ids if client.statuses.get(p)]
        # A clean bowl put on once the last one was taken away holds no prescription yet.
        bowls = len({b.bowl_id for b in client.bowls if b.prescription_id})
    frames = FrameIndex(read_frame_log(cell_dir / "frames.tsv"))
    sim_s, wall_s = frames.sim_at(t1) - frames.sim_at(t0), (t1 - t0) / 1e9
    # What a process spends while the cell is idle grows with simulated time (its telemetry,
    # /clock and the nodes' sim-time timers), so it is taken off per simulated second, not per
    # wall second.
    idle_sim_s = frames.sim_at(int(idle1["master"].wall_s * 1e9)) - frames.sim_at(int(idle0["master"].wall_s * 1e9))
    idle_ms_per_sim_s = {label: 1000.0 * (idle1[label].cpu_s - idle0[label].cpu_s) / idle_sim_s
                         for label in idle1 if idle0[label] and idle1[label]}
    master_cpu_ms = 1000.0 * (after["master"].cpu_s - idle1["master"].cpu_s)
    return {"shelves": shelves, "finished": finished, "done": sum(1 for s in states if s == 4),
            "prescriptions": count, "doses": count * items, "sim_s": sim_s, "wall_s": wall_s,
            "per_sim_hour": 3600.0 * count / sim_s if sim_s > 0 else float("nan"),
            "master_cpu_ms": master_cpu_ms / count,
            "idle_ms_per_sim_s": idle_ms_per_sim_s,
            "rss": {label: s.rss_mb for label, s in after.items() if s}, "bowls": bowls,
            "speed": sim_s / wall_s, "load": load_avg(),
            "dropped_goal_responses": dropped_goal_responses(cell_dir / "logs"), "exited": exited}


def pharmacy(run_dir: pathlib.Path, cells: int, shelves: int, count: int, herb_cells: int, herb_count: int,
             rate: float, timeout_s: float) -> dict:
    """`count` one-item granule and `herb_count` raw-herb prescriptions sent at once to `cells`
    powder and `herb_cells` herb cells; the last cell of each kind is taken offline once a third
    of its kind's prescriptions are done."""
    cell_dir = run_dir / "pharmacy"
    made = perf_cells.write_scale_cell(cell_dir, shelves, cells, herb_cells)
    cell = perf_cells.cell_file(cell_dir, made, shelves)
    powder = perf_cells.scale_orders(made["data_dir"], made["gallipots"], count, 1, SMALL_DOSE_G, "PHARMACY")
    herbs = perf_cells.herb_orders(herb_count, "PHARMACY-HERB")
    orders = powder + herbs
    ids, herb_ids = [o["id"] for o in orders], [o["id"] for o in herbs]
    # The last cell of each kind, with the prescriptions whose progress decides when it goes offline.
    last_cells = {f"powder_{cells}": [o["id"] for o in powder]}
    if herb_cells > 1:
        last_cells[f"herb_{herb_cells}"] = herb_ids
    with running(cell, cell_dir, rate, SEED) as (launcher, client):
        launcher.spawn("shelves", python_module(
            "bench.perf_shelves", "--ports-file", str(cell_dir / "logs" / "ports.json"),
            "--shelves", json.dumps(perf_cells.shelf_specs(made)), "--state-dir", str(cell_dir / "state")))
        if not client.wait_ready(list(range(1, shelves + 1)), timeout_s=120, prefixes=made["prefixes"],
                                 herb_prefixes=made["herb_prefixes"]):
            raise RuntimeError(f"the pharmacy did not come up; see {cell_dir / 'logs'}")
        before = sample_all(launcher.procs)
        t0 = time.monotonic_ns()
        for order in orders:
            client.publish(order)
        offline = take_offline_in_turn(client, last_cells, timeout_s)
        finished = client.wait_final(ids, timeout_s, launcher)
        t1 = max(client.final_ns.values()) if client.final_ns else time.monotonic_ns()
        herb_t1 = max((client.final_ns[p] for p in herb_ids if p in client.final_ns), default=t0)
        after = sample_all(launcher.procs)
        with client.lock:
            statuses = {p: list(client.statuses.get(p, [])) for p in ids}
        exited = launcher.check()
    frames = FrameIndex(read_frame_log(cell_dir / "frames.tsv"))
    sim_s, wall_s = frames.sim_at(t1) - frames.sim_at(t0), (t1 - t0) / 1e9
    finals = {p: s[-1] for p, s in statuses.items() if s}
    per_cell: dict[str, int] = {}
    for status in finals.values():
        per_cell[status.cell] = per_cell.get(status.cell, 0) + 1
    moved = {p for p, s in statuses.items() if any(x.code == "MOVED" for x in s)}
    return {"cells": cells, "shelves": shelves, "prescriptions": len(ids), "finished": finished,
            "done": sum(1 for s in finals.values() if s.state == 4), "moved": len(moved),
            "offline": ",".join(offline), "per_cell": per_cell,
            "herb_cells": herb_cells, "herb_prescriptions": len(herb_ids),
            "herb_done": sum(1 for p in herb_ids if p in finals and finals[p].state == 4),
            "herb_moved": len(moved & set(herb_ids)), "herb_sim_s": frames.sim_at(herb_t1) - frames.sim_at(t0),
            "sim_s": sim_s, "wall_s": wall_s, "speed": sim_s / wall_s,
            "per_sim_hour": 3600.0 * len(ids) / sim_s if sim_s > 0 else float("nan"),
            "master_cpu_ms": 1000.0 * (after["master"].cpu_s - before["master"].cpu_s) / len(ids),
            "rss": {label: s.rss_mb for label, s in after.items() if s}, "load": load_avg(),
            "exited": exited}


def take_offline_in_turn(client, last_cells: dict[str, list[str]], timeout_s: float) -> list[str]:
    """Take each cell offline (the master's offline_cells, which names them all) once a third of
    its prescriptions have their final status; the cells taken offline."""
    waiting, taken = dict(last_cells), []
    deadline = time.monotonic() + timeout_s
    while waiting and time.monotonic() < deadline:
        for cell, ids in list(waiting.items()):
            if sum(p in client.final_ns for p in ids) >= len(ids) // 3:
                del waiting[cell]
                if set_string_parameter(client, "/master", "offline_cells", ",".join(taken + [cell])):
                    taken.append(cell)
        time.sleep(0.1)
    return taken


# -- output -------------------------------------------------------------------------------------

def ms(x: float) -> str:
    return f"{x:.2f}"


def print_latency(lat: dict, floor0: dict, floor_multi: dict) -> None:
    rows = []
    for label, s in (("prescription -> first CMD (all)", lat["first"]),
                     ("  of which whole doses", lat["first_full"]),
                     ("  of which stopped at the gallipot check", lat["first_stopped"]),
                     ("dose end -> DoseRecord on the bus", lat["bus"]),
                     ("dose end -> DoseRecord on disk (fsync)", lat["disk"]),
                     ("floor: rclpy one-way hop, single-threaded", floor0["one_way"]),
                     ("floor: rclpy one-way hop, cell idle meanwhile", lat["idle_floor"]["one_way"]),
                     ("floor: one-way hop into a MultiThreadedExecutor", floor_multi["one_way"]),
                     ("floor: rclpy round trip, single-threaded", floor0["rtt"])):
        rows.append([label, s["n"], ms(s["p50_ms"]), ms(s["p99_ms"]), ms(s["max_ms"])])
    print_table("1. Latency, wall ms (the papers give no latency figures)",
                ["path", "n", "p50", "p99", "max"], rows)
    print(f"   floor pings unanswered within 1 s: single-threaded {floor0['lost']} of {floor0['sent']}, "
          f"MultiThreadedExecutor {floor_multi['lost']} of {floor_multi['sent']}")
    print_table("   where the time goes (per prescription or dose, wall ms)",
                ["hop", "n", "p50", "p99", "max"],
                [[name, s["n"], ms(s["p50_ms"]), ms(s["p99_ms"]), ms(s["max_ms"])] for name, s in lat["hops"].items()])


def report_pharmacy(ph: dict) -> dict:
    """Print the pharmacy run's tables; its figures (flat keys)."""
    rows = [[f"{ph['cells']} x {ph['shelves']} + {ph['herb_cells']} herb", f"{ph['done']}/{ph['prescriptions']}",
             ph["offline"] or "NOT TAKEN OFFLINE", ph["moved"],
             ", ".join(f"{c}: {n}" for c, n in sorted(ph["per_cell"].items())), f"{ph['sim_s']:.0f}",
             f"{ph['per_sim_hour']:.1f}", f"{ph['master_cpu_ms']:.1f}", f"{ph['rss'].get('master', float('nan')):.0f}",
             f"{ph['rss'].get('shelves', float('nan')):.0f}", f"{ph['wall_s']:.0f}", f"{ph['speed']:.1f}", ph["load"]]]
    print_table(f"3b. A pharmacy on one domain, one master (rate {SCALE_RATE:g}): one-item granule and one-herb "
                "raw-herb prescriptions sent at once; the last cell of each kind taken offline once a third of "
                "its kind are done",
                ["powder cells x shelves + herb cells", "done", "offline", "moved", "finished on", "sim s", "rx/sim h",
                 "master CPU ms/rx", "master MiB", "shelves MiB", "wall s", "sim/wall", "load"], rows)
    herb_cells = sorted(c for c in ph["per_cell"] if c.startswith("herb"))
    print_table("   its herb cells (one packet of one herb each)",
                ["herb cells", "done", "moved", "finished on", "sim s to the last herb prescription"],
                [[ph["herb_cells"], f"{ph['herb_done']}/{ph['herb_prescriptions']}", ph["herb_moved"],
                  ", ".join(f"{c}: {ph['per_cell'][c]}" for c in herb_cells), f"{ph['herb_sim_s']:.0f}"]])
    if not ph["finished"]:
        print(f"   pharmacy NOT FINISHED{'; exited: ' + ', '.join(ph['exited']) if ph['exited'] else ' within the timeout'}")
    figures = {"pharmacy.cells": ph["cells"], "pharmacy.shelves_per_cell": ph["shelves"],
               "pharmacy.prescriptions": ph["prescriptions"], "pharmacy.done": ph["done"],
               "pharmacy.finished": ph["finished"], "pharmacy.moved": ph["moved"],
               "pharmacy.offline_cells": ph["offline"], "pharmacy.sim_s": ph["sim_s"],
               "pharmacy.wall_s": ph["wall_s"], "pharmacy.sim_per_wall": ph["speed"],
               "pharmacy.prescriptions_per_sim_hour": ph["per_sim_hour"],
               "pharmacy.master_cpu_ms_per_prescription": ph["master_cpu_ms"], "pharmacy.load_avg": ph["load"],
               "pharmacy.herb_cells": ph["herb_cells"], "pharmacy.herb_prescriptions": ph["herb_prescriptions"],
               "pharmacy.herb_done": ph["herb_done"], "pharmacy.herb_moved": ph["herb_moved"],
               "pharmacy.herb_sim_s": ph["herb_sim_s"]}
    for c, n in ph["per_cell"].items():
        figures[f"pharmacy.finished_on.{c}"] = n
    for label, rss in ph["rss"].items():
        figures[f"pharmacy.rss_mb.{label.replace('/', '_')}"] = rss
    return figures


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny fast version for CI")
    parser.add_argument("--rate", type=float, default=HIGH_RATE, help="simulation rate of the fast runs")
    parser.add_argument("--keep", action="store_true", help="keep the run directory (logs, bags)")
    parser.add_argument("--pharmacy-only", type=int, metavar="N",
                        help="run only the pharmacy, with N prescriptions (the brief's 500 take ~20 wall "
                             "minutes); writes bench/results/pharmacy.json")
    args = parser.parse_args(argv)
    if args.pharmacy_only:
        run_dir = pathlib.Path(tempfile.mkdtemp(prefix="bench-pharmacy-"))
        started = time.monotonic()
        herbs = round(args.pharmacy_only * PHARMACY_HERB_SHARE)
        ph = pharmacy(run_dir, PHARMACY_CELLS, PHARMACY_SHELVES, args.pharmacy_only - herbs, PHARMACY_HERB_CELLS,
                      herbs, SCALE_RATE, timeout_s=10.0 * args.pharmacy_only + 300)
        figures = {"bench_wall_s": time.monotonic() - started, **report_pharmacy(ph)}
        print(f"\nresults in {write_results('pharmacy', figures)}; logs in {run_dir}")
        return 0 if ph["finished"] else 1
    smoke = args.smoke
    started = time.monotonic()
    run_dir = pathlib.Path(tempfile.mkdtemp(prefix="bench-performance-"))
    figures: dict = {"smoke": smoke, "rate": args.rate, "host.cores": os.cpu_count(),
                     "host.load_avg_1min_before": load_avg()}
    compare_ref = None
    complete = False
    try:
        # 0./1. the floor, then the latency run.
        floor0 = floor(200 if smoke else 1000, run_dir / "ping.log")
        floor_multi = floor(200 if smoke else 500, run_dir / "ping.log", "multi")
        lat = latency(run_dir / "latency", args.rate, 20 if smoke else 200, 100 if smoke else 300)

        # 2. the demo's speed-up and the cell's resource use; the rate comparison (the slow
        # reference runs beside the scale runs, whose figures are simulated time and CPU time).
        dem, herb_demo = None, None
        if not smoke:
            dem = demo(run_dir / "demo", args.rate, True, timeout_s=DEMO_TIMEOUT_S)
            if not dem["finished"]:  # say so, and time the granules alone
                herb_demo = dem
                dem = demo(run_dir / "demo_granules", args.rate, False, timeout_s=DEMO_TIMEOUT_S)
        if not smoke:
            small_high = run_small(run_dir / "small_high", args.rate, SEED, timeout_s=120)
            ref_out = run_dir / "small_ref.json"
            compare_ref = subprocess.Popen(
                python_module("bench.perf_compare", "--rate", "1", "--seed", str(SEED),
                              "--run-dir", str(run_dir / "small_ref"), "--out", str(ref_out)),
                cwd=ROOT, start_new_session=True)

        # 3. scale.
        shelves = (1, 2) if smoke else SCALE_SHELVES
        scales = [scale(run_dir, n, 1, 1 if smoke else SCALE_ITEMS, SCALE_RATE, timeout_s=300) for n in shelves]
        herbs = 4 if smoke else round(PHARMACY_ORDERS * PHARMACY_HERB_SHARE)
        pharm = pharmacy(run_dir, 2 if smoke else PHARMACY_CELLS, 1 if smoke else PHARMACY_SHELVES,
                         6 if smoke else PHARMACY_ORDERS - herbs, PHARMACY_HERB_CELLS, herbs, SCALE_RATE,
                         timeout_s=600)
        cmp = None
        if compare_ref is not None:
            compare_ref.wait(timeout=600)
            compare_ref = None
            small_ref = json.loads(ref_out.read_text())
            cmp = compare(small_high, small_ref)
        complete = all(s["finished"] for s in scales) and pharm["finished"] and not lat["stalled"] and (
            dem is None or dem["finished"]) and (cmp is None or small_ref["finished"])
    finally:
        if compare_ref is not None and compare_ref.poll() is None:
            os.killpg(compare_ref.pid, signal.SIGTERM)
            compare_ref.wait(timeout=30)
        if complete and not args.keep:
            shutil.rmtree(run_dir, ignore_errors=True)
        else:
            print(f"\nrun directory kept (logs, bags): {run_dir}", flush=True)

    # ---- tables and results
    ratio = lat["first"]["p99_ms"] / floor0["one_way"]["p99_ms"]
    print_latency(lat, floor0, floor_multi)
    print(f"\n   first CMD frames seen: {', '.join(lat['first_commands'])}; commands to an idle shelf "
          f"between doses: {lat['idle_commands']}; records not on disk: {lat['disk_missing']}")
    print(f"   p99 prescription -> first command / floor p99 = {ratio:.0f} x (target <= {TARGET_RATIO:g} x): "
          + ("met" if ratio <= TARGET_RATIO else "MISSED; see the hops above and docs/performance.md"))
    print(f"   {lat['first']['n']} prescriptions in {lat['wall_s']:.0f} wall s at "
          f"rate {args.rate:g} (reached {lat['speed']:.1f} sim s per wall s); a whole dose takes "
          f"{lat['device_sim_s']:.0f} sim s of device time; load average {lat['load_before']} -> {lat['load_after']}")
    print("   idle cell CPU %: " + ", ".join(f"{k} {v:.0f}" for k, v in lat["idle_cpu"].items()))
    if lat["stalled"] or lat["dropped_goal_responses"]:
        print(f"   STALLED: {', '.join(lat['stalled']) or 'none'} got no dose record within {STALL_TIMEOUT_S:g} wall s "
              f"(its shelf then got nothing more); goal responses dropped by rclpy's ActionClient "
              f"(ros2/rclpy#1123): {lat['dropped_goal_responses']}")

    figures.update({
        "latency_p50_ms": lat["first"]["p50_ms"], "latency_p99_ms": lat["first"]["p99_ms"],
        "latency_max_ms": lat["first"]["max_ms"], "latency.prescriptions": lat["first"]["n"],
        "latency_p99_ms.measured": "wall ms from a prescription's publish to the first CMD frame reaching "
                                   "its shelf's controller (instrumented pty host), powder cell, one dose each",
        "latency.whole_doses_p99_ms": lat["first_full"]["p99_ms"],
        "latency.stopped_doses_p99_ms": lat["first_stopped"]["p99_ms"],
        "latency.record_bus_p50_ms": lat["bus"]["p50_ms"], "latency.record_bus_p99_ms": lat["bus"]["p99_ms"],
        "latency.record_bus_max_ms": lat["bus"]["max_ms"],
        "latency.record_disk_p50_ms": lat["disk"]["p50_ms"], "latency.record_disk_p99_ms": lat["disk"]["p99_ms"],
        "latency.record_disk_max_ms": lat["disk"]["max_ms"],
        "floor_p50_ms": floor0["one_way"]["p50_ms"], "floor_p99_ms": floor0["one_way"]["p99_ms"],
        "floor_p99_ms.measured": "one-way rclpy hop between two processes, reliable depth 50, "
                                 "single-threaded executors",
        "floor.rtt_p99_ms": floor0["rtt"]["p99_ms"], "floor.load_avg": floor0["load"],
        "floor.cell_idle_p99_ms": lat["idle_floor"]["one_way"]["p99_ms"],
        "floor.multithreaded_p99_ms": floor_multi["one_way"]["p99_ms"],
        "floor.lost": floor0["lost"], "floor.multithreaded_lost": floor_multi["lost"],
        "floor.sent": floor0["sent"], "floor.multithreaded_sent": floor_multi["sent"],
        "latency.ratio_p99_to_floor": ratio, "latency.target_ratio": TARGET_RATIO,
        "latency.wall_s": lat["wall_s"], "latency.sim_per_wall": lat["speed"],
        "latency.load_avg_before": lat["load_before"], "latency.load_avg_after": lat["load_after"],
        "latency.idle_commands": lat["idle_commands"], "latency.stalled": len(lat["stalled"]),
        "latency.dropped_goal_responses": lat["dropped_goal_responses"],
    })
    for name, s in lat["hops"].items():
        key = "latency.hop." + "".join(c if c.isalnum() else "_" for c in name.split("(")[0].strip()).strip("_")
        figures[key + ".p50_ms"], figures[key + ".p99_ms"] = s["p50_ms"], s["p99_ms"]
    for label, cpu in lat["idle_cpu"].items():
        figures[f"latency.idle_cpu_pct.{label}"] = cpu

    if herb_demo is not None:
        print(f"\n2. the whole demo on the example cell did NOT finish (statuses {herb_demo['statuses']}; "
              f"processes exited: {', '.join(herb_demo['exited']) or 'none'}; goal responses dropped by "
              f"rclpy: {herb_demo['dropped_goal_responses']}); the speed-up below is the "
              "granule order alone on the powder cell")
        figures["speedup.example_cell_finished"] = False
    if dem is not None:
        print_table(f"2. Speed-up: the demo on the {dem['cell']} cell, every node its own process",
                    ["figure", "ours", "target"],
                    [["orders (finished)", f"{dem['orders']} ({'yes' if dem['finished'] else 'NO'})", "-"],
                     ["doses within tolerance against ground truth", f"{dem['doses_within']} of {dem['doses']}", "all"],
                     ["simulated s (submit to last final status)", f"{dem['sim_s']:.0f}", "-"],
                     ["wall s", f"{dem['wall_s']:.1f}", "-"],
                     ["speed-up (sim s / wall s)", f"{dem['speedup']:.1f}", f">= {TARGET_SPEEDUP:g}"],
                     ["load average (idle -> after)", f"{dem['load_idle']} -> {dem['load_after']}", "-"],
                     ["goal responses dropped by rclpy (ros2/rclpy#1123)", dem["dropped_goal_responses"], "0"]])
        figures.update({"speedup": dem["speedup"], "speedup.sim_s": dem["sim_s"], "speedup.wall_s": dem["wall_s"],
                        "speedup.target": TARGET_SPEEDUP, "speedup.cell": dem["cell"], "speedup.herbs_included": herb_demo is None,
                        "speedup.doses": dem["doses"], "speedup.doses_within": dem["doses_within"],
                        "speedup.load_avg_after": dem["load_after"], "speedup.finished": dem["finished"],
                        "speedup.dropped_goal_responses": dem["dropped_goal_responses"]})
        rows = [[label, f"{p['idle_cpu_pct']:.0f}", f"{p['load_cpu_pct']:.0f}", f"{p['idle_rss_mb']:.0f}",
                 f"{p['load_rss_mb']:.0f}", p["threads"]] for label, p in dem["procs"].items()]
        total = [sum(p[k] for p in dem["procs"].values())
                 for k in ("idle_cpu_pct", "load_cpu_pct", "idle_rss_mb", "load_rss_mb")]
        rows.append(["total", *(f"{v:.0f}" for v in total), "-"])
        print_table(f"4. Resource use of the {dem['cell']} cell at rate {args.rate:g} (CPU % of one core; "
                    f"idle {IDLE_S:g} wall s, load = the demo)",
                    ["process", "idle CPU %", "load CPU %", "idle RSS MiB", "load RSS MiB", "threads"], rows)
        for label, p in dem["procs"].items():
            for k, v in p.items():
                figures[f"resources.{label}.{k}"] = v
        figures["resources.total_idle_cpu_pct"], figures["resources.total_load_cpu_pct"] = total[0], total[1]
        figures["resources.total_rss_mb"] = total[3]
    else:
        print("\n2./4. demo speed-up and resource table not run in --smoke; the latency run reached "
              f"{lat['speed']:.1f} sim s per wall s (latency.sim_per_wall)")

    if cmp is not None:
        print_table(f"   same seed at rate 1 and rate {args.rate:g}: the small prescription's grams",
                    ["dose", "figure", "rate 1", f"rate {args.rate:g}", "|diff| g"],
                    [[d, k, "-" if a is None else f"{a:.4f}", "-" if b is None else f"{b:.4f}",
                      f"{diff:.4f}"] for d, k, a, b, diff in cmp["rows"]])
        print(f"   the same prescription took {small_ref.get('sim_s', float('nan')):.1f} sim s at rate 1 and "
              f"{small_high['sim_s']:.1f} sim s at rate {args.rate:g} "
              f"({small_ref.get('wall_s', float('nan')):.0f} and {small_high['wall_s']:.1f} wall s)")
        figures.update({"rate_check.max_abs_diff_g": cmp["max_abs_diff_g"],
                        "rate_check.sim_s_rate1": small_ref.get("sim_s", float("nan")),
                        "rate_check.sim_s_high": small_high["sim_s"],
                        "rate_check.wall_s_rate1": small_ref.get("wall_s", float("nan")),
                        "rate_check.wall_s_high": small_high["wall_s"]})
    elif smoke:
        print("   rate 1 against the high rate not run in --smoke (a real-time dose takes two minutes)")

    rows = []
    for s in scales:
        shelves_rss = s["rss"].get("shelves", float("nan"))
        idle = s["idle_ms_per_sim_s"]
        rows.append([s["shelves"], f"{s['done']}/{s['prescriptions']}", s["doses"], f"{s['sim_s']:.0f}",
                     f"{s['per_sim_hour']:.1f}", f"{s['master_cpu_ms']:.0f}",
                     f"{idle.get('master', float('nan')):.1f}", f"{idle.get('shelves', float('nan')):.1f}",
                     f"{s['rss'].get('master', float('nan')):.0f}", f"{shelves_rss:.0f}",
                     f"{s['rss'].get('sim_hardware', float('nan')):.0f}", s["bowls"], f"{s['wall_s']:.0f}",
                     f"{s['speed']:.1f}", s["load"]])
        prefix = f"scale.n{s['shelves']}."
        figures.update({prefix + "prescriptions_per_sim_hour": s["per_sim_hour"], prefix + "sim_s": s["sim_s"],
                        prefix + "wall_s": s["wall_s"], prefix + "master_cpu_ms_per_prescription": s["master_cpu_ms"],
                        prefix + "bowls": s["bowls"], prefix + "dropped_goal_responses": s["dropped_goal_responses"],
                        prefix + "prescriptions": s["prescriptions"], prefix + "done": s["done"],
                        prefix + "sim_per_wall": s["speed"], prefix + "load_avg": s["load"]})
        for label, rss in s["rss"].items():
            figures[prefix + f"rss_mb.{label.replace('/', '_')}"] = rss
        for label, cost in s["idle_ms_per_sim_s"].items():
            figures[prefix + f"idle_cpu_ms_per_sim_s.{label.replace('/', '_')}"] = cost
    print_table(f"3. Scale: one lift, one master, N shelves composed in one process (rate {SCALE_RATE:g}); "
                f"one prescription of {scales[0]['doses'] // scales[0]['prescriptions']} one-dose items",
                ["shelves", "done", "doses", "sim s", "rx/sim h", "master CPU ms/rx",
                 "master idle CPU ms/sim s", "shelves idle CPU ms/sim s", "master MiB", "shelves MiB",
                 "sim hw MiB", "bowls", "wall s", "sim/wall", "load"], rows)
    for s in scales:
        if not s["finished"]:
            why = f"; exited: {', '.join(s['exited'])}" if s["exited"] else " within the timeout"
            print(f"   {s['shelves']} shelves: NOT FINISHED{why}")
    figures.update(report_pharmacy(pharm))
    largest = scales[-1]
    figures.update({"scale.prescriptions_per_sim_hour": pharm["per_sim_hour"],
                    "scale.master_cpu_ms_per_prescription": pharm["master_cpu_ms"],
                    "scale.prescriptions_per_sim_hour.measured":
                        f"the pharmacy run ({pharm['cells']} powder cells x {pharm['shelves']} shelves and "
                        f"{pharm['herb_cells']} herb cells, {pharm['prescriptions']} one-item prescriptions of which "
                        f"{pharm['herb_prescriptions']} raw herbs); scale.n<N>.* for one cell of N shelves",
                    "scale.one_cell_prescriptions_per_sim_hour": largest["per_sim_hour"],
                    "scale.items_per_prescription": scales[0]["doses"] // scales[0]["prescriptions"],
                    "scale.rate": SCALE_RATE})

    figures["bench_wall_s"] = time.monotonic() - started
    figures["host.load_avg_1min_after"] = load_avg()
    path = write_results("performance", figures)
    print(f"\nwall {figures['bench_wall_s']:.0f} s; results in {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
