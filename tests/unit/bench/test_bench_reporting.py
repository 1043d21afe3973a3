"""How the benchmarks report: the summary shows only figures this run wrote, the recorder's
rates over a recorded span, the calibration's failed bands. No ROS, no benchmark is run."""
import json
import math
import os

import pytest

from bench import run_all
from bench.recorder import per_s_over_span
from bench.sim_calibration import failed_bands


def summary(tmp_path, monkeypatch, capsys, writes: dict) -> str:
    """run_all's exit code and summary for powder and herb, each "run" writing `writes[name]` or nothing."""
    monkeypatch.setattr(run_all, "RESULTS", tmp_path)

    def fake_call(cmd):
        name = cmd[2].split(".", 1)[1]
        if name in writes:
            (tmp_path / f"{name}.json").write_text(json.dumps(writes[name]))
        return 0 if name in writes else 1
    monkeypatch.setattr(run_all.subprocess, "call", fake_call)
    rc = run_all.main(["--only", "powder,herb"])
    out = capsys.readouterr().out
    return rc, out[out.index("Summary"):]


def test_a_file_an_earlier_run_left_is_not_shown_as_this_runs(tmp_path, monkeypatch, capsys):
    stale = tmp_path / "herb.json"
    stale.write_text(json.dumps({"smoke": 0, "ours.avg_error_g": 0.123}))
    os.utime(stale, (1.0, 1.0))  # written long before this run
    rc, out = summary(tmp_path, monkeypatch, capsys, {"powder": {"smoke": True, "ours.mean_abs_error_g": 0.045}})
    assert rc == 1
    assert "0.123" not in out
    herb_rows = [line for line in out.splitlines() if line.startswith("ours herb")]
    assert herb_rows and all("not written" in line for line in herb_rows)
    powder_row = next(line for line in out.splitlines() if line.startswith("ours powder mean"))
    assert "0.045" in powder_row and powder_row.rstrip().endswith("smoke")


def test_a_full_run_is_labelled_full_and_a_missing_key_shows_a_dash(tmp_path, monkeypatch, capsys):
    rc, out = summary(tmp_path, monkeypatch, capsys, {"powder": {"smoke": False, "ours.max_abs_error_g": 0.09},
                                                      "herb": {"smoke": 0}})
    assert rc == 0
    assert next(line for line in out.splitlines() if line.startswith("ours powder max")).split()[-2:] == ["0.090", "full"]
    assert next(line for line in out.splitlines() if line.startswith("ours herb avg error")).split()[-2:] == ["-", "full"]


def test_rate_over_span_counts_the_intervals_between_first_and_last_message():
    # Five messages 0.1 s apart: four intervals in 0.4 s, whatever the order they are listed in.
    assert per_s_over_span([(int(t * 1e8), 1) for t in (4, 0, 2, 1, 3)]) == pytest.approx(10.0)
    # Amounts: all but the first's over the span.
    assert per_s_over_span([(0, 100.0), (500_000_000, 50.0), (1_000_000_000, 50.0)]) == pytest.approx(100.0)
    assert math.isnan(per_s_over_span([(0, 1)]))
    assert math.isnan(per_s_over_span([]))
    assert math.isnan(per_s_over_span([(5, 1), (5, 1)]))


def test_failed_bands_are_both_halves_false_pass_flags_only():
    figures = {"powder.paper_algorithm.mean_abs_error_g.pass": True, "motion.trapezoid.B.time_s.pass": False,
               "herb.pass.r2_order": 1, "herb.pass.lsr_r2_above_0.8": 0, "smoke": 0,
               "herb.interpolation_below_lsr_herbs": 0, "calibration_powder.wall_s": 0.0}
    assert failed_bands(figures) == ["herb.pass.lsr_r2_above_0.8", "motion.trapezoid.B.time_s.pass"]
