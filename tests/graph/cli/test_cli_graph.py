"""`dispense inventory`, `refill`, `count-stock`, `trace-lot`, `check-scale`, `cancel`, `submit [--watch]`, `watch` and
`record` + `report` against a stand-in master (and shelf service) over DDS.

The stand-in (fake_master.py) runs in its own process on this test's own ROS_DOMAIN_ID; every
`dispense` run is a separate process with a bounded lifetime, stopped by its PID.
"""
import os
import signal
import subprocess
from pathlib import Path

import pytest

from dispense_tools import cli
from tests.ros_graph import dispense_cli, graph_env, python_cmd, running, stop, wait_for_line

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
RX = """id: {id}
prescriber: Dr Lin
source: operator
kind: granules
doses: {doses}
items:
  - {{medicine: Astragalus, amount: 1.5, unit: g}}
  - {{medicine: Licorice, amount: 0.8, unit: g}}
"""


@pytest.fixture(scope="module")
def master():
    env = graph_env()
    with running(python_cmd(str(HERE / "fake_master.py")), env, lifetime_s=240, cwd=REPO,
                 stdout=subprocess.PIPE, text=True) as proc:
        assert wait_for_line(proc.stdout, "ready", 30)
        yield env


def dispense(env, *args: str) -> subprocess.CompletedProcess:
    return dispense_cli(env, *args, cwd=REPO)


def rx_file(tmp_path, rx_id: str, doses: int = 1) -> str:
    path = tmp_path / f"{rx_id}.yaml"
    path.write_text(RX.format(id=rx_id, doses=doses))
    return str(path)


def test_inventory_lists_the_stock_and_marks_the_low_and_the_expired_container(master):
    result = dispense(master, "inventory")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].split() == ["container", "kind", "medicine", "grams", "low", "at", "lot", "expires", "tag",
                                "stock"]
    rows = {line.split()[0]: line for line in lines[2:5]}
    assert set(rows) == {"shelf_1/slot_1", "shelf_1/slot_2", "drawer_1"}
    assert rows["shelf_1/slot_2"].rstrip().endswith("LOW EXPIRED") and "LOW" not in rows["drawer_1"]
    assert "412.5" in rows["shelf_1/slot_1"] and "Astragalus (HQ)" in rows["shelf_1/slot_1"]
    assert "2027-06-30" in rows["shelf_1/slot_1"] and "not recorded" in rows["drawer_1"]
    assert "1 container(s) low" in result.stdout
    assert "1 container(s) past their lot's expiry date" in result.stdout and "--emptied" in result.stdout

    one = dispense(master, "inventory", "licorice")
    assert one.returncode == 0 and len(one.stdout.splitlines()) == 5  # header, rule, row, low and expiry notes
    none = dispense(master, "inventory", "unobtainium")
    assert none.returncode == cli.EXIT_ERROR and none.stderr.strip() == "dispense: no container holds 'unobtainium'"


def test_refill_reports_the_new_stock_or_the_refusal(master):
    result = dispense(master, "refill", "drawer_1", "50", "--lot", "L-200", "--expires", "2099-12-31", "--operator", "op1")
    assert result.returncode == 0, result.stderr
    assert "drawer_1 now holds 850.0 g of Radix Glehniae" in result.stdout
    refused = dispense(master, "refill", "drawer_9", "50", "--lot", "L-200", "--expires", "2099-12-31", "--operator", "op1")
    assert refused.returncode == cli.EXIT_ERROR
    assert refused.stderr.strip() == "dispense: refill refused: no container drawer_9"


def test_count_stock_reports_the_book_set_to_the_count(master):  # after the refill: drawer_1 holds 850 g
    result = dispense(master, "count-stock", "drawer_1", "612.5", "--reason", "stock take", "--operator", "op1")
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == ("drawer_1: counted 612.5 g, the book said 850.0 g; drawer_1 now holds 612.5 g "
                                     "of Radix Glehniae")
    no_reason = dispense(master, "count-stock", "drawer_1", "600", "--operator", "op1")
    assert no_reason.returncode != 0 and "--reason" in no_reason.stderr


def test_trace_lot_lists_each_dose_with_its_prescription_and_patient(master):
    result = dispense(master, "trace-lot", "L-100")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].split() == ["recorded", "prescription", "patient", "medicine", "container", "lots", "held", "grams",
                                "outcome"]
    assert "RX-7" in lines[2] and "Patient/7" in lines[2] and "3.02" in lines[2] and lines[2].rstrip().endswith("OK")
    assert "RX-8" in lines[3] and " - " in lines[3] and "L-99, L-100" in lines[3] and lines[3].rstrip().endswith("FAILED")
    assert lines[-1] == "lot L-100: 2 dose(s), 5.5 g, in 2 prescription(s) for 1 named patient(s)"
    unknown = dispense(master, "trace-lot", "L-1")
    assert unknown.returncode == 0 and unknown.stdout.strip() == "lot L-1: no dose was weighed from it"


def test_check_scale_prints_the_shelfs_answer_and_exits_1_when_the_check_fails(master):
    failed = dispense(master, "check-scale", "shelf_1", "100", "--operator", "op1")
    assert failed.returncode == cli.EXIT_ERROR
    assert failed.stderr.strip() == "dispense: shelf 1: test weight 100.00 g read 101.00 g (within 0.10 g): FAILED (by op1)"
    adjusted = dispense(master, "check-scale", "/shelf_1", "100", "--operator", "op1", "--adjust")
    assert adjusted.returncode == 0 and adjusted.stdout.strip().endswith("passed (by op1)")


def test_cancel_sends_the_operator_and_reason_and_exits_on_a_refusal(master, tmp_path):
    assert dispense(master, "submit", rx_file(tmp_path, "RX-CLI-CANCEL")).returncode == 0
    done = dispense(master, "cancel", "RX-CLI-CANCEL", "--operator", "op1", "--reason", "sent twice")
    assert done.returncode == 0 and done.stdout.strip() == "RX-CLI-CANCEL cancelled by op1: sent twice"
    refused = dispense(master, "cancel", "RX-NEVER", "--operator", "op1", "--reason", "typo")
    assert refused.returncode == cli.EXIT_ERROR
    assert refused.stderr.strip() == "dispense: cancellation refused: 'RX-NEVER' is not being dispensed"


def test_submit_watch_follows_the_prescription_to_done(master, tmp_path):
    result = dispense(master, "submit", rx_file(tmp_path, "RX-G1", doses=2), "--watch")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()  # not a terminal: one line per milestone
    states = [line.split()[1] for line in lines if line.startswith("RX-G1 ")]
    assert states[0] in ("ACCEPTED", "IN_PROGRESS") and states[-1] == "DONE"
    assert lines[-1] == "RX-G1: DONE, 4/4 doses"
    assert any(line.startswith("shelf_1") and "discharging" in line for line in lines)
    assert any(line.startswith("RX-G1/1/") and "Licorice" in line for line in lines)
    assert "\x1b[" not in result.stdout


def test_submit_without_watch_prints_the_first_status(master, tmp_path):
    result = dispense(master, "submit", rx_file(tmp_path, "RX-G2"))
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "RX-G2: ACCEPTED"


def test_rejected_prescription_exits_with_its_reason(master, tmp_path):
    result = dispense(master, "submit", rx_file(tmp_path, "BAD-1"), "--watch")
    assert result.returncode == cli.EXIT_REJECTED
    assert result.stderr.strip() == ("dispense: BAD-1 REJECTED: UNKNOWN_MEDICINE: Astragalus is not in the "
                                     "formulary")


def test_watch_follows_a_submitted_prescription_from_its_latched_status(master, tmp_path):
    assert dispense(master, "submit", rx_file(tmp_path, "RX-G3")).returncode == 0
    result = dispense(master, "watch", "RX-G3")
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[-1] == "RX-G3: DONE, 2/2 doses"


def test_a_copy_refused_as_a_duplicate_fails_its_submit_and_does_not_end_the_watch_of_the_order(master, tmp_path):
    rx = rx_file(tmp_path, "RX-DUP", doses=10)
    assert dispense(master, "submit", rx).returncode == 0
    with running(python_cmd("-m", "dispense_tools.cli", "watch", "RX-DUP"), master, lifetime_s=90, cwd=REPO,
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as watch:
        assert wait_for_line(watch.stdout, "IN_PROGRESS", 30)
        copy = dispense(master, "submit", rx)  # while the order is being dispensed
        assert copy.returncode == cli.EXIT_REJECTED
        assert copy.stderr.strip() == ("dispense: RX-DUP REJECTED: DUPLICATE_PRESCRIPTION: prescription id "
                                       "'RX-DUP' was already received")
        out, err = watch.communicate(timeout=60)
    assert watch.returncode == 0, err
    assert out.splitlines()[-1] == "RX-DUP: DONE, 20/20 doses"


def test_watch_of_everything_ends_cleanly_on_ctrl_c(master, tmp_path):
    assert dispense(master, "submit", rx_file(tmp_path, "RX-G4")).returncode == 0
    with running(python_cmd("-m", "dispense_tools.cli", "watch"), master, lifetime_s=60, cwd=REPO,
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as watch:
        assert wait_for_line(watch.stdout, "RX-G4", 30)  # the latched history, shown
        os.kill(watch.pid, signal.SIGINT)  # `timeout` passes it on, as a terminal's Ctrl-C reaches the watch
        _, err = watch.communicate(timeout=30)
    assert watch.returncode == 0, err
    assert "Traceback" not in err


def test_record_a_run_then_report_it(master, tmp_path):
    bag = tmp_path / "run"
    with running(python_cmd("-m", "dispense_tools.cli", "record", "-o", str(bag)), master, lifetime_s=120,
                 cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) as recorder:
        assert wait_for_line(recorder.stderr, "recording /dose_records", 30)  # the recorder's log
        assert dispense(master, "submit", rx_file(tmp_path, "RX-G5"), "--watch").returncode == 0
        stop(recorder)
        assert recorder.returncode == 0
    result = dispense(master, "report", str(bag), "-o", str(tmp_path / "report.html"))
    assert result.returncode == 0, result.stderr
    html = (tmp_path / "report.html").read_text()
    assert "RX-G5/0/0/0" in html and "RX-G5/1/1/0" in html
    assert "timeline.png" in html and "dose_000.png" in html
