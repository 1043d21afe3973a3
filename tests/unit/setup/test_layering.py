"""The cell's packages do not import the benchmarks: a cell runs without `bench`, which measures
the cell and may change with every measurement."""
import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[3]
PACKAGES = ("dispense_common", "dispense_tools", "sim_hardware", "shelf_weigher_node", "lift_node",
            "claw_cell_node", "vision_node", "master_node")


def imported_modules(path: pathlib.Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_no_cell_package_imports_the_benchmarks():
    offenders = []
    for package in PACKAGES:
        sources = sorted((ROOT / package).rglob("*.py"))
        assert sources, package
        for path in sources:
            found = sorted(m for m in imported_modules(path) if m == "bench" or m.startswith("bench."))
            if found:
                offenders.append(f"{path.relative_to(ROOT)}: {', '.join(found)}")
    assert not offenders, "\n".join(offenders)
