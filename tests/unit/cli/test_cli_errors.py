"""`dispense` error paths, as an operator meets them: one line naming the cause, no traceback,
a documented non-zero exit code."""
import subprocess
from pathlib import Path

import pytest

from dispense_tools import cli
from tests.ros_graph import graph_env, python_cmd

REPO = Path(__file__).resolve().parents[3]


def dispense(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(python_cmd("-m", "dispense_tools.cli", *args), cwd=REPO, env=graph_env(),
                          capture_output=True, text=True, timeout=timeout)


def assert_one_line_error(result: subprocess.CompletedProcess, code: int, *words: str) -> str:
    assert result.returncode == code, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr + result.stdout
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dispense: "), result.stderr
    for word in words:
        assert word in lines[0]
    return lines[0]


@pytest.fixture
def rx_file(tmp_path):
    def write(text: str) -> str:
        path = tmp_path / "rx.yaml"
        path.write_text(text)
        return str(path)
    return write


def test_help_documents_the_exit_codes():
    result = dispense("--help")
    assert result.returncode == 0
    for code in (cli.EXIT_NO_CELL, cli.EXIT_REJECTED, cli.EXIT_FAILED, cli.EXIT_INTERRUPTED):
        assert f"\n  {code} " in result.stdout
    assert "submit" in result.stdout and "calibrate" in result.stdout


def test_no_master_on_the_domain_names_the_domain_and_the_service():
    result = dispense("inventory", "--timeout", "1")
    line = assert_one_line_error(result, cli.EXIT_NO_CELL, "no master on this ROS domain (ROS_DOMAIN_ID=",
                                 "/master/get_inventory not found within 1 s")
    assert line.startswith("dispense: no master")


def test_bad_prescription_files(rx_file, tmp_path):
    assert_one_line_error(dispense("submit", str(tmp_path / "absent.yaml")), cli.EXIT_ERROR,
                          "absent.yaml", "No such file")
    assert_one_line_error(dispense("submit", rx_file("id: RX-1\ndosage: 3\n")), cli.EXIT_ERROR,
                          "unknown field(s) dosage")
    assert_one_line_error(dispense("submit", rx_file("id: RX-1\ndoses: many\n")), cli.EXIT_ERROR,
                          "rx.yaml: doses:")
    assert_one_line_error(dispense("submit", rx_file("kind: granules\n")), cli.EXIT_ERROR,
                          "the prescription has no id")
    assert_one_line_error(dispense("submit", rx_file("id: RX-1\n"), "--sign", "key.pem"), cli.EXIT_USAGE,
                          "--sign KEY and --signer ID")
    assert_one_line_error(dispense("submit", rx_file("id: RX-1\n"), "--sign", str(tmp_path / "none.pem"),
                                   "--signer", "dr_lin"), cli.EXIT_ERROR, "none.pem")


def test_bags_that_are_not_there_or_not_bags(tmp_path):
    assert_one_line_error(dispense("report", str(tmp_path / "absent"), "-o", str(tmp_path / "r.html")),
                          cli.EXIT_ERROR, "no such bag")
    (tmp_path / "empty").mkdir()
    assert_one_line_error(dispense("report", str(tmp_path / "empty"), "-o", str(tmp_path / "r.html")),
                          cli.EXIT_ERROR, "not a bag")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    assert_one_line_error(dispense("play", str(tmp_path / "junk.mcap")), cli.EXIT_ERROR, "not a readable bag")
    for name, metadata in (("damaged", "rosbag2_bagfile_information: {relative_file_paths: [a.mcap"),
                           ("blank", ""), ("other", "something: else\n")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metadata.yaml").write_text(metadata)
        assert_one_line_error(dispense("report", str(tmp_path / name), "-o", str(tmp_path / "r.html")),
                              cli.EXIT_ERROR, "metadata.yaml is not a bag's metadata")
    assert_one_line_error(dispense("play", str(tmp_path / "junk.mcap"), "--rate", "0"), cli.EXIT_USAGE,
                          "--rate must be positive")
    assert_one_line_error(dispense("record", "-o", str(tmp_path / "empty")), cli.EXIT_ERROR, "already exists")


def test_unknown_herb_lists_the_herbs_of_the_simulated_cell():
    assert_one_line_error(dispense("calibrate", "ginseng"), cli.EXIT_USAGE, "unknown herb 'ginseng'",
                          "chinese_angelica")
