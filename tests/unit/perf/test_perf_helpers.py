"""The performance benchmark's pure helpers: /proc parsing, latency summaries, the frame, disk
and trace logs, and the N-shelf cells. No ROS, no timing assertions."""
import math
import os
import time

import pytest

from bench import perf_cells
from bench.perf_stats import (FrameEntry, FrameIndex, ProcSample, cpu_percent, format_entry, parse_entry, parse_stat,
                              parse_status_rss_mb, read_disk_log, read_frame_log, sample_process, summary_ms)
from bench.perf_trace import read_trace
from master_node.formulary import Formulary
from master_node.validation import Accepted, validate
from sim_hardware.cell_config import load_sim_cell


def test_parse_stat_counts_fields_after_a_name_with_spaces_and_parentheses():
    fields = ["S"] + [str(i) for i in range(4, 60)]  # field k of proc(5) holds k
    text = "1234 (python (bench) x) " + " ".join(fields)
    cpu_s, threads = parse_stat(text)
    assert cpu_s == pytest.approx((14 + 15) / os.sysconf("SC_CLK_TCK"))
    assert threads == 20


def test_parse_status_reads_vmrss_and_a_zombie_has_none():
    assert parse_status_rss_mb("Name:\tx\nVmRSS:\t  2048 kB\nThreads:\t3\n") == 2.0
    assert math.isnan(parse_status_rss_mb("Name:\tx\nState:\tZ (zombie)\n"))


def test_sample_process_reads_this_process_cpu_time():
    before = sample_process(os.getpid(), 10.0)
    end = time.process_time() + 0.2
    while time.process_time() < end:  # 0.2 s of this process's CPU
        pass
    after = sample_process(os.getpid(), 12.0)
    assert before.rss_mb > 1 and before.threads >= 1
    assert after.cpu_s - before.cpu_s >= 0.15  # /proc counts in clock ticks (10 ms)
    assert sample_process(2 ** 22 + 12345, 0.0) is None  # above pid_max: no such process


def test_cpu_percent_is_cpu_spent_over_wall_time():
    before, after = ProcSample(10.0, 1.0, 50.0, 4), ProcSample(12.0, 1.5, 50.0, 4)
    assert cpu_percent(before, after) == pytest.approx(25.0)
    assert math.isnan(cpu_percent(after, after))


def test_summary_in_ms_and_empty():
    s = summary_ms([1_000_000] * 99 + [100_000_000])
    assert s["n"] == 100 and s["p50_ms"] == 1.0 and s["max_ms"] == 100.0
    assert 1.0 < s["p99_ms"] < 100.0
    empty = summary_ms([])
    assert empty["n"] == 0 and math.isnan(empty["p99_ms"])


def entry(t, device, what, command="STATUS", sim=0.0, dose=""):
    return FrameEntry(t, sim, device, what, command, 1, dose)


def test_frame_entries_round_trip_and_a_cut_line_is_skipped(tmp_path):
    e = FrameEntry(123456789, 12.5, "shelf_1", "cmd", "DOSE", 42, "RX-1/0/0/0")
    assert parse_entry(format_entry(e)) == e
    assert parse_entry(format_entry(entry(5, "lift", "done"))).dose == ""
    path = tmp_path / "frames.tsv"
    path.write_text(format_entry(entry(20, "shelf_1", "reply")) + format_entry(entry(10, "shelf_1", "cmd"))
                    + "30\t1.0\tshelf_1\tcm")
    assert [x.t_ns for x in read_frame_log(path)] == [10, 20]


def test_frame_index_finds_the_first_command_and_the_last_device_frame_per_device():
    index = FrameIndex([
        entry(10, "shelf_1", "cmd", sim=1.0), entry(11, "shelf_1", "reply", sim=1.0),
        entry(15, "shelf_2", "cmd", sim=1.5), entry(20, "host", "clock", "TICK", sim=2.0),
        entry(30, "shelf_1", "cmd", "POUR", sim=3.0), entry(31, "shelf_1", "reply", "POUR", sim=3.0),
        entry(40, "shelf_1", "done", "POUR", sim=4.0), entry(45, "shelf_1", "cmd", "STATUS", sim=4.5),
    ])
    assert index.first_command_after("shelf_1", 11).t_ns == 30
    assert index.first_command_after("shelf_2", 15) is None
    assert index.last_device_frame_before("shelf_1", 45).what == "done"
    assert index.last_device_frame_before("shelf_1", 10) is None
    assert [e.t_ns for e in index.commands_between(10, 45)] == [15, 30]
    assert index.sim_at(25) == pytest.approx(2.5)
    assert index.sim_at(0) == 1.0 and index.sim_at(99) == 4.5


def test_disk_and_trace_logs_keep_the_first_time_of_each_id(tmp_path):
    disk = tmp_path / "disk.tsv"
    disk.write_text("100\tRX-1/0/0/0\n200\tRX-1/0/0/0\n300\tRX-2/0/0/0\n40")
    assert read_disk_log(disk) == {"RX-1/0/0/0": 100, "RX-2/0/0/0": 300}
    assert read_disk_log(tmp_path / "missing.tsv") == {}
    trace = tmp_path / "trace.tsv"
    trace.write_text("5\tmaster.intake\tRX-1\n7\tmaster.intake\tRX-1\n9\tshelf.goal\tRX-1/0/0/0\n")
    assert read_trace(trace) == {("master.intake", "RX-1"): 5, ("shelf.goal", "RX-1/0/0/0"): 9}


def test_layout_puts_each_medicine_in_one_gallipot_across_the_shelves_first():
    gallipots = perf_cells.layout(3, [f"M{i}" for i in range(8)])
    assert [(g["shelf"], g["slot"]) for g in gallipots[:4]] == [(1, 1), (2, 1), (3, 1), (1, 2)]
    assert len({g["medicine"] for g in gallipots}) == 8 and len({g["tag"] for g in gallipots}) == 8
    assert len(perf_cells.layout(1, [f"M{i}" for i in range(8)])) == perf_cells.SLOTS
    assert perf_cells.slots_per_shelf(gallipots, 3) == {1: 3, 2: 3, 3: 2}


@pytest.mark.parametrize("shelves", [1, 5, 20])
def test_scale_cell_loads_in_the_simulation_and_the_formulary_and_its_orders_validate(tmp_path, shelves):
    made = perf_cells.write_scale_cell(tmp_path, shelves)
    sim = load_sim_cell(made["sim_config"], seed=3)
    assert sorted(sim.firmwares) == sorted([f"shelf_{n}" for n in range(1, shelves + 1)] + ["lift"])
    orders = perf_cells.scale_orders(made["data_dir"], made["gallipots"], 3, 4, 0.3, "T")
    shelf_of = {g["medicine"]: g["shelf"] for g in made["gallipots"]}
    formulary = Formulary(":memory:", data_dir=made["data_dir"])
    try:
        for order in orders:
            assert isinstance(validate(order, formulary), Accepted)
            used = [shelf_of[i["medicine"]] for i in order["items"]]
            assert len(set(used)) == min(shelves, 4)
        # the master serves a queue per shelf it finds in the formulary
        assert {b.queue for b in formulary.containers(form="granules")} == {f"shelf_{n}" for n in range(1, shelves + 1)}
    finally:
        formulary.close()
    assert len({o["id"] for o in orders}) == 3
    cell = perf_cells.cell_file(tmp_path, made, shelves)
    master = next(n for n in cell["nodes"] if n["name"] == "master")
    assert master["params"]["data_dir"] == str(made["data_dir"])


def test_herb_cells_load_in_the_formulary_with_their_own_queues_and_nodes_and_their_orders_validate(tmp_path):
    made = perf_cells.write_scale_cell(tmp_path, 1, cells=1, herb_cells=2)
    formulary = Formulary(":memory:", data_dir=made["data_dir"])
    try:
        drawers = formulary.containers(form="raw_herbs")
        assert {b.queue for b in drawers} == {"claw_cell", "herb_2/claw_cell"}
        assert {b.cell for b in drawers} == {"herb", "herb_2"}
        assert len({b.tag for b in drawers}) == len(drawers) == 12
        orders = perf_cells.herb_orders(7, "H")
        assert all(isinstance(validate(o, formulary), Accepted) for o in orders)
        assert [o["items"][0]["medicine"] for o in orders][::6] == ["MAIDONG", "MAIDONG"]
    finally:
        formulary.close()
    cell = perf_cells.cell_file(tmp_path, made, 1)
    herb_nodes = {(n["namespace"], n["name"]): n for n in cell["nodes"] if n["name"] in ("claw_cell", "vision")}
    assert sorted(herb_nodes) == [("/claw_cell", "claw_cell"), ("/claw_cell", "vision"),
                                  ("/herb_2/claw_cell", "claw_cell"), ("/herb_2/claw_cell", "vision")]
    assert herb_nodes[("/herb_2/claw_cell", "claw_cell")]["device"] == "herb_2/claw_cell"
    assert herb_nodes[("/herb_2/claw_cell", "vision")]["params"]["drawers_file"] == str(made["data_dir"] / "herb_cell_2.yaml")
