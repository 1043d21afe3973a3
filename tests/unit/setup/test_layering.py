"""The layering docs/architecture.md states: control logic, physics and protocol parsing never
import ROS (only a package's node.py does, and the simulated hardware's host_node.py), and the
cell's packages do not import the benchmarks, which measure the cell and may change with every
measurement."""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]
PACKAGES = ("dispense_common", "dispense_tools", "sim_hardware", "shelf_weigher_node", "lift_node",
            "claw_cell_node", "vision_node", "master_node")
# Packages whose modules are pure apart from their nodes (dispense_tools is the ROS tooling).
PURE_PACKAGES = ("dispense_common", "sim_hardware", "shelf_weigher_node", "lift_node", "claw_cell_node",
                 "vision_node", "master_node")
ROS_FILES = {"sim_hardware/host_node.py"}
ROS_MODULES = ("rclpy", "rosidl_runtime_py", "dispense_msgs", "sensor_msgs", "std_msgs", "std_srvs",
               "diagnostic_msgs", "geometry_msgs", "rosgraph_msgs", "builtin_interfaces", "rcl_interfaces",
               "lifecycle_msgs", "action_msgs")


def imported_modules(path: pathlib.Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def sources(package: str) -> list[pathlib.Path]:
    found = sorted((ROOT / package).rglob("*.py"))
    assert found, package
    return found


def offenders(packages, banned, exempt=lambda path: False) -> list[str]:
    out = []
    for package in packages:
        for path in sources(package):
            if exempt(path):
                continue
            hits = sorted(m for m in imported_modules(path) if m.split(".")[0] in banned)
            if hits:
                out.append(f"{path.relative_to(ROOT)}: {', '.join(hits)}")
    return out


def test_no_cell_package_imports_the_benchmarks():
    assert not offenders(PACKAGES, {"bench"})


def test_only_nodes_import_ros():
    def is_node(path):
        return path.name == "node.py" or path.relative_to(ROOT).as_posix() in ROS_FILES
    assert not offenders(PURE_PACKAGES, set(ROS_MODULES), is_node)


@pytest.mark.parametrize("source", ["import rclpy\n", "from bench.herb import run\n",
                                    "def f():\n    from sensor_msgs.msg import Image\n"])
def test_imports_are_found_wherever_they_stand(tmp_path, source):
    path = tmp_path / "m.py"
    path.write_text(source)
    assert imported_modules(path) & {"rclpy", "bench.herb", "sensor_msgs.msg"}
