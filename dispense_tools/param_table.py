"""The table of every node's parameters, read from the `_declare(name, default, description)`
calls in the node sources, so that the README's table is made from the code and a test can tell
when they part. `python -m dispense_tools.param_table` prints it as Markdown.
"""
import ast
import importlib
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
# (heading, module); the device-node base first, since every device node has its parameters.
NODES = [
    ("every device node (shelf weigher, lift, claw cell)", "dispense_tools.device_node"),
    ("`/shelf_N/shelf_weigher`", "shelf_weigher_node.node"),
    ("`/lift/lift`", "lift_node.node"),
    ("`/claw_cell/claw_cell`", "claw_cell_node.node"),
    ("the weighing device nodes (shelf weigher, claw cell): their scale checks", "dispense_tools.scale_service"),
    ("`/claw_cell/vision`", "vision_node.node"),
    ("`/master`", "master_node.node"),
    ("`/his_intake`", "dispense_tools.his_intake"),
]
BEGIN, END = "<!-- parameters: made by python -m dispense_tools.param_table -->", "<!-- /parameters -->"


def declared(module_name: str) -> list[tuple[str, object, str]]:
    """(name, default, description) of each _declare call in the module, defaults and
    descriptions evaluated in the module's namespace."""
    module = importlib.import_module(module_name)
    tree = ast.parse(pathlib.Path(module.__file__).read_text(encoding="utf-8"))
    found = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == "_declare" and len(node.args) == 3):
            name, default, description = (
                eval(compile(ast.Expression(arg), module.__file__, "eval"), vars(module)) for arg in node.args)
            found.append((name, default, description))
    return sorted(found, key=lambda row: getattr(row[0], "lower")())


def _type(value) -> str:
    if isinstance(value, list):
        return f"{_type(value[0]) if value else 'string'}[]"
    return {bool: "bool", int: "int", float: "double", str: "string"}[type(value)]


def _default(value) -> str:
    if isinstance(value, str):
        value = str(pathlib.Path(value).relative_to(ROOT)) if value.startswith(str(ROOT)) else value
        return f"`{value}`" if value else '`""`'
    return f"`{str(value).lower() if isinstance(value, bool) else value}`"


def markdown() -> str:
    lines = [BEGIN]
    for heading, module_name in NODES:
        lines += ["", f"**{heading}**", "", "| parameter | type | default | meaning |", "| --- | --- | --- | --- |"]
        lines += [f"| `{name}` | {_type(default)} | {_default(default)} | {description} |"
                  for name, default, description in declared(module_name)]
    return "\n".join(lines + ["", END])


def main() -> int:
    print(markdown())
    return 0


if __name__ == "__main__":
    sys.exit(main())
