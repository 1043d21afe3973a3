"""config/diagnostic_analyzers.yaml puts every node of the example cell in exactly one place of
the rqt_robot_monitor tree."""
import re
from pathlib import Path

import yaml

from dispense_tools import diagnostics

REPO = Path(__file__).resolve().parents[3]


def leaves(analyzers: dict, path: tuple = ()):
    """(tree path, GenericAnalyzer parameters) of every leaf analyzer."""
    for params in analyzers.values():
        here = (*path, params["path"])
        if params["type"] == "diagnostic_aggregator/AnalyzerGroup":
            yield from leaves(params["analyzers"], here)
        else:
            assert params["type"] == "diagnostic_aggregator/GenericAnalyzer"
            yield here, params


def matches(params: dict, name: str) -> bool:
    """diagnostic_aggregator GenericAnalyzer::match: name, startswith, contains or regex."""
    return (name in params.get("name", []) or any(name.startswith(p) for p in params.get("startswith", []))
            or any(c in name for c in params.get("contains", []))
            or any(re.fullmatch(r, name) for r in params.get("regex", [])))


def status_name(node: dict) -> str:
    """The status name a node of the cell file publishes (dispense_tools.diagnostics)."""
    return diagnostics.status_name(f"{node.get('namespace', '')}/{node['name']}")


def test_every_node_of_the_example_cell_has_exactly_one_analyzer():
    doc = yaml.safe_load((REPO / "config" / "diagnostic_analyzers.yaml").read_text())
    params = doc["analyzers"]["ros__parameters"]
    root = params.pop("path")
    tree = list(leaves(params))
    cell = yaml.safe_load((REPO / "config" / "example_cell.yaml").read_text())
    names = {status_name(n) for n in cell["nodes"]}
    assert names == {"shelf_1: shelf_weigher", "shelf_2: shelf_weigher", "lift: lift",
                     "claw_cell: claw_cell", "claw_cell: vision", "master"}
    placed = {}
    for name in names:
        found = [path for path, p in tree if matches(p, name)]
        assert len(found) == 1, f"{name} matched by {found}"
        placed[name] = (root, *found[0])
    assert placed == {
        "shelf_1: shelf_weigher": ("Cell", "Powder cell", "shelf_1"),
        "shelf_2: shelf_weigher": ("Cell", "Powder cell", "shelf_2"),
        "lift: lift": ("Cell", "Powder cell", "lift"),
        "claw_cell: claw_cell": ("Cell", "Herb cell", "claw_cell"),
        "claw_cell: vision": ("Cell", "Herb cell", "vision"),
        "master": ("Cell", "Master"),
    }
