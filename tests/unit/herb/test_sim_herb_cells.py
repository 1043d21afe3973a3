"""The simulated hardware of several herb cells: each its own claw firmware and stereo camera
under its namespace, the first one's results bit-identical to a lone cell's."""
import pathlib

import numpy as np

from bench import perf_cells
from sim_hardware.cell_config import herb_seeds, load_sim_cell

ROOT = pathlib.Path(__file__).resolve().parents[3]
SEED = 7


def run(firmware, name, **args):
    """Start a command and tick the firmware until it is done."""
    firmware.handle(1, name, {k: str(v) for k, v in args.items()})
    for _ in range(10_000):
        for event in firmware.tick(0.05):
            if event.req_id == 1 and event.kind in ("done", "error"):
                assert event.kind == "done", event.fields
                return
    raise AssertionError(f"{name} did not finish")


def opened_image(sim, prefix: str) -> np.ndarray:
    claw = sim.firmwares[f"{prefix}claw_cell"]
    run(claw, "HOME")
    run(claw, "OPEN", drawer="drawer_4")
    return sim.render_stereo(prefix)["left"]


def test_each_herb_cell_has_its_own_claw_and_camera_under_its_namespace(tmp_path):
    made = perf_cells.write_scale_cell(tmp_path, 1, cells=0, herb_cells=2)
    sim = load_sim_cell(made["sim_config"], SEED)
    assert sorted(sim.firmwares) == ["claw_cell", "herb_2/claw_cell"]
    assert list(sim.herbs) == made["herb_prefixes"] == ["", "herb_2/"]
    assert sim.herbs[""].claw is not sim.herbs["herb_2/"].claw
    assert sim.herbs[""].camera is not sim.herbs["herb_2/"].camera


def test_the_first_herb_cell_of_a_pharmacy_sees_what_a_lone_cell_sees_and_the_second_its_own(tmp_path):
    lone = load_sim_cell(ROOT / "config" / "sim_cell.yaml", SEED)
    sim = load_sim_cell(perf_cells.write_scale_cell(tmp_path, 1, cells=1, herb_cells=2)["sim_config"], SEED)
    first, second = opened_image(sim, ""), opened_image(sim, "herb_2/")
    assert np.array_equal(first, opened_image(lone, ""))
    assert not np.array_equal(first, second)


def test_herb_seeds_keep_the_lone_cells_and_differ_per_cell():
    assert herb_seeds(SEED, 0) == (SEED * 1000 + 500, [SEED, 7])
    assert len({herb_seeds(SEED, k)[0] for k in range(4)}) == 4
    assert len({tuple(herb_seeds(SEED, k)[1]) for k in range(4)}) == 4
