"""The workspace setup is incremental, idempotent, and repairs the wheels' CMake exports."""
import os
import pathlib
import subprocess
import sys
import sysconfig

import numpy

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT / "scripts"))
from repair_cmake_exports import repair  # noqa: E402

BROKEN = """set(_exported_include_dirs "/opt/python/cp311-cp311/include/python3.11;\
/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include")
"""


def test_repair_rewrites_build_machine_paths_once(tmp_path):
    export = tmp_path / "share" / "builtin_interfaces" / "cmake" / "export_x__rosidl_generator_pyExport.cmake"
    export.parent.mkdir(parents=True)
    export.write_text(BROKEN)
    untouched = tmp_path / "share" / "other" / "cmake" / "otherConfig.cmake"
    untouched.parent.mkdir(parents=True)
    untouched.write_text("set(x 1)\n")

    assert repair(tmp_path) == [export]
    fixed = export.read_text()
    assert "/opt/python" not in fixed
    assert sysconfig.get_paths()["include"] in fixed
    assert numpy.get_include() in fixed
    assert repair(tmp_path) == []
    assert export.read_text() == fixed
    assert untouched.read_text() == "set(x 1)\n"


def test_installed_wheels_are_repaired():
    venv = pathlib.Path(sys.prefix)
    leftovers = [p for p in (venv / "share").glob("*/cmake/*.cmake") if "/opt/python/" in p.read_text()]
    assert leftovers == []


def test_second_setup_is_a_no_op_and_prints_nothing():
    env = {k: v for k, v in os.environ.items() if k not in ("_ROS_WHEELS_BOOTSTRAP_COMPLETE",)}
    out = subprocess.run(["bash", str(ROOT / "scripts" / "setup.sh")], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"setup redid work with nothing changed:\n{out.stdout}"


def test_setup_bash_exposes_interfaces_and_scripts(tmp_path):
    script = (f"source {ROOT}/install/setup.bash && cd {tmp_path} && "
              "python -c 'import dispense_msgs.msg, dispense_msgs.srv, dispense_msgs.action, rclpy' && "
              "command -v python")
    env = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/root")}
    out = subprocess.run(["bash", "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(ROOT / ".venv" / "bin" / "python")
