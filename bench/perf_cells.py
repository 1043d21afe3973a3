"""Powder cells with N shelves for the scale benchmark, written into a run directory. No ROS.

A pharmacy is C such cells under one master: cell 1 as the example cell names it (devices
/shelf_N, /lift), cell k >= 2 under the namespace /powder_k (/powder_k/shelf_N,
/powder_k/lift), each with every medicine in its own gallipots (powder_cell_k.yaml). Beside
them H herb cells, each with the example herb cell's six drawers: herb cell 1 is the example's
(/claw_cell, herb_cell.yaml), herb cell k >= 2 runs under /herb_k (/herb_k/claw_cell,
herb_cell_k.yaml), each its own claw cell and vision node.

A scale cell is built like config/sim_cell.yaml and master_node/data/powder_cell.yaml, with N
shelves of up to five gallipots: the formulary's data directory (the shipped medicines, rules,
policy and herb cell, and a generated powder_cell.yaml), the simulation file and the lift's
parameters. Each granule medicine stands in exactly one gallipot, laid out slot by slot across
the shelves (every shelf's slot 1 first), because the master takes a medicine from the first
gallipot that holds it: a medicine in two gallipots would only ever be served by one shelf.

Prescriptions for it take K medicines that stand next to each other in that layout, so with
N >= K each prescription keeps K shelves busy at once, and successive prescriptions move on
along the shelves. Each is checked with the master's own validation first, so none is
rejected during the run.
"""
import pathlib
import shutil

import yaml

from master_node.formulary import DATA_DIR, Formulary
from master_node.validation import Accepted, validate

SLOTS = 5  # powder paper §2.1, Figure 2: five gallipots per shelf
# assumption: 400 mm between shelves, as config/sim_cell.yaml (powder paper §4: a 5-shelf,
# 100-gallipot machine would be 160 cm high).
FIRST_SHELF_MM, SHELF_PITCH_MM = 100.0, 400.0
STOCK_G = 500.0  # as master_node/data/powder_cell.yaml: a 500 g granule bottle per gallipot
LOW_G = 50.0  # as master_node/data/powder_cell.yaml
COPIED = ("medicines.yaml", "incompatibilities.yaml", "policy.yaml", "herb_cell.yaml")
CONFIG = pathlib.Path(__file__).resolve().parents[1] / "config"


def granule_medicines(data_dir: pathlib.Path = DATA_DIR) -> list[str]:
    formulary = Formulary(":memory:", data_dir=data_dir)
    try:
        return [m.code for m in formulary.medicines() if "granules" in m.forms]
    finally:
        formulary.close()


def layout(shelves: int, medicines: list[str]) -> list[dict]:
    """One gallipot per medicine, slot-major: medicine i on shelf i % N + 1, slot i // N + 1."""
    count = min(len(medicines), shelves * SLOTS)
    return [{"shelf": i % shelves + 1, "slot": i // shelves + 1, "medicine": medicines[i],
             "tag": f"GP-S{i % shelves + 1}-{i // shelves + 1}", "capacity_g": STOCK_G,
             "stock_g": STOCK_G, "low_threshold_g": LOW_G, "lot": "BENCH-FILL"} for i in range(count)]


def slots_per_shelf(gallipots: list[dict], shelves: int) -> dict[int, int]:
    return {n: sum(1 for g in gallipots if g["shelf"] == n) for n in range(1, shelves + 1)}


def prefix(cell: int, kind: str = "powder") -> str:
    """Device-name prefix of pharmacy cell `cell` (1-based) of a kind (powder, herb): "" for the first."""
    return "" if cell == 1 else f"{kind}_{cell}/"


def herb_cell_doc(cell: int) -> dict:
    """Herb cell `cell`'s layout: the example herb cell's drawers, under its own name,
    namespace and tags from cell 2 on."""
    doc = yaml.safe_load((DATA_DIR / "herb_cell.yaml").read_text(encoding="utf-8"))
    if cell == 1:
        return doc
    return dict(doc, cell=f"herb_{cell}", namespace=f"/herb_{cell}",
                drawers=[dict(d, tag=f"H{cell}-{d['tag']}") for d in doc["drawers"]])


def write_scale_cell(run_dir: pathlib.Path, shelves: int, cells: int = 1, herb_cells: int = 0) -> dict:
    """Write the data dir, simulation file and lift parameters of `cells` N-shelf powder cells
    and `herb_cells` herb cells. Returns paths and the layout: {"data_dir", "sim_config",
    "lift_params", "gallipots", "slots", "prefixes", "herb_prefixes", "herb_files"} (gallipots
    and slots per cell, alike in every cell; herb_files the layout of each herb cell)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    data_dir = run_dir / "data"
    data_dir.mkdir(exist_ok=True)
    for name in COPIED:
        shutil.copyfile(DATA_DIR / name, data_dir / name)
    gallipots = layout(shelves, granule_medicines())
    heights = [FIRST_SHELF_MM + SHELF_PITCH_MM * k for k in range(shelves)]
    sections, lift = [], {}
    for cell in range(1, cells + 1):
        ns = prefix(cell).strip("/")
        name = "powder_cell.yaml" if cell == 1 else f"powder_cell_{cell}.yaml"
        doc = {"cell": "powder" if cell == 1 else f"powder_{cell}", "form": "granules",
               "gallipots": [dict(g, tag=g["tag"] if cell == 1 else f"C{cell}-{g['tag']}") for g in gallipots]}
        if ns:
            doc["namespace"] = f"/{ns}"
        (data_dir / name).write_text(yaml.safe_dump(doc, sort_keys=False))
        sections.append({"layout": f"data/{name}", "shelf_heights_mm": heights,
                         "powders": {"default": "reference"}, **({"namespace": f"/{ns}"} if ns else {})})
        lift[f"/{prefix(cell)}lift/lift"] = {"ros__parameters": {
            "shelves": shelves, "profile": "scurve", "telemetry_hz": 5.0, "hold_timeout_s": 120.0}}
    # Every herb cell holds the example cell's herbs, so each takes the example simulation's herb models.
    herbs_of = yaml.safe_load((CONFIG / "sim_cell.yaml").read_text())["herb_cell"]["herbs"]
    herb_sections, herb_files = [], []
    for cell in range(1, herb_cells + 1):
        name = "herb_cell.yaml" if cell == 1 else f"herb_cell_{cell}.yaml"
        doc = herb_cell_doc(cell)
        (data_dir / name).write_text(yaml.safe_dump(doc, sort_keys=False, allow_unicode=True), encoding="utf-8")
        herb_sections.append({"layout": f"data/{name}", "herbs": herbs_of,
                              **({"namespace": doc["namespace"]} if cell > 1 else {})})
        herb_files.append(data_dir / name)
    sim_config = run_dir / "sim_cell.yaml"
    sim_config.write_text(yaml.safe_dump({"powder_cells": sections, "herb_cells": herb_sections,
                                          "faults": []}, sort_keys=False))
    lift_params = run_dir / "lift.yaml"
    lift_params.write_text(yaml.safe_dump(lift))
    return {"data_dir": data_dir, "sim_config": sim_config, "lift_params": lift_params,
            "gallipots": gallipots, "slots": slots_per_shelf(gallipots, shelves),
            "prefixes": [prefix(c) for c in range(1, cells + 1)],
            "herb_prefixes": [prefix(c, "herb") for c in range(1, herb_cells + 1)], "herb_files": herb_files}


def cell_file(run_dir: pathlib.Path, scale: dict, shelves: int) -> dict:
    """The launcher's cell dict for the scale cells: the simulated hardware, a lift per powder
    cell, a claw cell and a vision node per herb cell, and the master. The shelves run composed
    in one process (bench.perf_shelves), started apart."""
    lifts = [{"name": "lift", "namespace": f"/{p}lift", "module": "lift_node.node", "device": f"{p}lift",
              "param_files": [str(scale["lift_params"])]} for p in scale["prefixes"]]
    herbs = []
    for p, layout in zip(scale["herb_prefixes"], scale["herb_files"]):
        params = {"drawers_file": str(layout)}
        herbs += [{"name": "claw_cell", "namespace": f"/{p}claw_cell", "module": "claw_cell_node.node",
                   "device": f"{p}claw_cell", "param_files": [str(CONFIG / "params" / "claw_cell.yaml")],
                   "params": params},
                  {"name": "vision", "namespace": f"/{p}claw_cell", "module": "vision_node.node",
                   "param_files": [str(CONFIG / "params" / "vision.yaml")], "params": params}]
    return {"name": f"scale_{shelves}", "_dir": run_dir,
            "sim": {"config": str(scale["sim_config"])},
            "nodes": lifts + herbs + [
                {"name": "master", "module": "master_node.node",
                 "param_files": [str(CONFIG / "params" / "master.yaml")],
                 "params": {"data_dir": str(scale["data_dir"])}},
            ]}


def shelf_specs(scale: dict) -> list[list]:
    """[device-name prefix, shelf, gallipots] of every shelf, for bench.perf_shelves."""
    return [[p, n, k] for p in scale["prefixes"] for n, k in sorted(scale["slots"].items())]


def order(pid: str, medicines: list[str], grams: float, kind: str = "granules") -> dict:
    return {"id": pid, "prescriber": "Dr Lin", "source": "bench", "formula": "scale", "kind": kind,
            "doses": 1, "notes": "", "items": [{"medicine": m, "amount": grams, "unit": "g"} for m in medicines]}


def herb_orders(count: int, prefix: str) -> list[dict]:
    """`count` one-packet raw-herb prescriptions of one herb each, the example herb cell's
    drawers in turn, each at the least its herb's dose range allows (the smallest a claw weighs)."""
    drawers = yaml.safe_load((DATA_DIR / "herb_cell.yaml").read_text(encoding="utf-8"))["drawers"]
    formulary = Formulary(":memory:")
    try:
        grams = {d["medicine"]: formulary.medicine(d["medicine"]).dose_min_g for d in drawers}
    finally:
        formulary.close()
    codes = list(grams)
    return [order(f"{prefix}-{k:03d}", [codes[k % len(codes)]], grams[codes[k % len(codes)]], "raw_herbs")
            for k in range(count)]


def scale_orders(data_dir: pathlib.Path, gallipots: list[dict], count: int, items: int, grams: float,
                 prefix: str) -> list[dict]:
    """`count` prescriptions of `items` neighbouring medicines each, one dose, `grams` each,
    that the master's validation accepts (a window it rejects, e.g. for an incompatible pair, is
    skipped). Raises ValueError if the layout cannot give that many."""
    medicines = [g["medicine"] for g in gallipots]
    items = min(items, len(medicines))
    formulary = Formulary(":memory:", data_dir=data_dir)
    orders, start = [], 0
    try:
        for _ in range(len(medicines) * (count + 1)):
            if len(orders) == count:
                return orders
            window = [medicines[(start + k) % len(medicines)] for k in range(items)]
            start += 1
            candidate = order(f"{prefix}-{len(orders):03d}", window, grams)
            if isinstance(validate(candidate, formulary), Accepted):
                orders.append(candidate)
                start += items - 1  # the next one starts after this window
    finally:
        formulary.close()
    raise ValueError(f"only {len(orders)} of {count} acceptable prescriptions from {len(medicines)} gallipots")
