"""Build the simulated cell from a simulation file (config/sim_cell.yaml).

The file points at the same layout files the formulary is seeded from, so the simulated
gallipots and drawers hold what the master believes they hold. Device names are the ones
the device nodes and the launcher use: shelf_1 .. shelf_N, lift, claw_cell. A pharmacy's
further powder cells (`powder_cells`) and herb cells (`herb_cells`), each with its `namespace`,
name theirs under it: powder_b/shelf_1, powder_b/lift, herb_2/claw_cell.
"""
import dataclasses
import pathlib

import numpy as np
import yaml

from sim_hardware.camera import StereoCamera
from sim_hardware.claw_firmware import ClawFirmware
from sim_hardware.powder_cell import PowderCell
from sim_hardware.shelf_firmware import SlotConfig


@dataclasses.dataclass
class HerbSim:
    """A herb cell: its claw controller and the stereo camera on its arm."""

    claw: ClawFirmware
    camera: StereoCamera


@dataclasses.dataclass
class SimCell:
    firmwares: dict
    powders: dict  # device-name prefix ("" or "powder_b/") -> PowderCell
    herbs: dict  # device-name prefix ("" or "herb_2/") -> HerbSim

    @property
    def powder(self) -> PowderCell | None:
        """The first powder cell (the only one, but in a pharmacy)."""
        return next(iter(self.powders.values()), None)

    def truth(self) -> list[dict]:
        out = []
        for prefix, powder in self.powders.items():
            for entry in powder.truth():
                # What left the machine; a spoon's fill is the shelf's own business until poured.
                if entry.get("destination") in ("bowl", "spill", "by hand"):
                    out.append(dict(entry, device=prefix + (entry.get("device") or "powder_cell")))
        for prefix, herb in self.herbs.items():
            out += [dict(entry, device=prefix + "claw_cell") for entry in herb.claw.truth()]
        return out

    def render_stereo(self, prefix: str = ""):
        """Left/right images of the open drawer from the camera on the arm of the herb cell
        with that device-name prefix, or None."""
        herb = self.herbs[prefix]
        world = herb.claw.world
        slot, drawer = world.open_scene()
        if slot is None:
            return None
        frame = herb.camera.capture(world.platform, world.joints, slot, drawer)
        return {"left": frame.left, "right": frame.right, "intrinsics": frame.intrinsics,
                "joints_deg": [float(j) for j in world.joints]}

    def inject(self, host, device: str, kind: str, params: dict) -> None:
        """Link faults go to the pty host; everything else to the device's firmware model."""
        link_faults = {"disconnect": host.disconnect, "corrupt": host.corrupt, "drop": host.drop,
                       "latency": host.set_latency}
        if device not in self.firmwares:
            raise KeyError(f"no simulated device {device!r} (have {', '.join(self.firmwares)})")
        if kind in link_faults:
            link_faults[kind](device, **params)
        else:
            self.firmwares[device].inject(kind, **params)


def _read(path: pathlib.Path) -> dict:
    return yaml.safe_load(path.read_text(encoding="utf-8"))


def _sections(config: dict, kind: str) -> list[dict]:
    """The first cell of a kind (`powder_cell`, `herb_cell`), then its further cells (`powder_cells`, ...)."""
    return ([config[kind]] if kind in config else []) + config.get(kind + "s", [])


def _prefix(section: dict) -> str:
    """Device-name prefix of a cell's namespace: "" or "powder_b/"."""
    namespace = section.get("namespace", "").strip("/")
    return namespace + "/" if namespace else ""


def herb_seeds(seed: int, k: int) -> tuple[int, list[int]]:
    """Seeds of herb cell k (0-based) of the simulation: its claw firmware's, its camera's. The
    first cell keeps the seeds a lone cell has, so adding cells changes none of its results."""
    return seed * 1000 + 500 + 7919 * k, [seed, 7 + 7919 * k]


def load_sim_cell(path, seed: int) -> SimCell:
    path = pathlib.Path(path)
    config = _read(path)
    firmwares, powders, herbs = {}, {}, {}
    for k, section in enumerate(_sections(config, "powder_cell")):
        prefix = _prefix(section)
        layout = _read(path.parent / section["layout"])
        powders_of = section.get("powders", {})
        by_shelf: dict[int, list] = {}
        for g in sorted(layout["gallipots"], key=lambda g: (g["shelf"], g["slot"])):
            powder_name = powders_of.get(g["medicine"], powders_of.get("default", "reference"))
            by_shelf.setdefault(int(g["shelf"]), []).append(
                SlotConfig(tag=g["tag"], powder=powder_name, stock_g=float(g["stock_g"])))
        shelves = [by_shelf[n] for n in sorted(by_shelf)]
        # The first cell keeps the seed a lone cell has, so adding cells changes none of its results.
        powder = PowderCell(shelves, section["shelf_heights_mm"], seed + 7919 * k)
        for number, shelf in zip(sorted(by_shelf), powder.shelves):
            firmwares[f"{prefix}shelf_{number}"] = shelf
        firmwares[f"{prefix}lift"] = powder.lift
        powders[prefix] = powder
    for k, section in enumerate(_sections(config, "herb_cell")):
        prefix = _prefix(section)
        layout = _read(path.parent / section["layout"])
        drawers = []
        for slot, d in enumerate(layout["drawers"]):
            stock = float(d["stock_g"])
            drawers.append({"id": d["id"], "herb": section["herbs"][d["medicine"]], "tag": d["tag"],
                            "stock": stock, "slot": slot})
        claw_seed, camera_seed = herb_seeds(seed, k)
        herbs[prefix] = HerbSim(ClawFirmware(drawers, seed=claw_seed),
                                StereoCamera(np.random.default_rng(camera_seed)))
        firmwares[f"{prefix}claw_cell"] = herbs[prefix].claw
    cell = SimCell(firmwares, powders, herbs)
    for fault in config.get("faults") or []:
        firmwares[fault["device"]].inject(fault["kind"], **fault.get("params", {}))
    return cell


def build_firmware(path, device: str, seed: int):
    """One device's firmware model for a node's in-process `sim` driver."""
    cell = load_sim_cell(path, seed)
    try:
        return cell.firmwares[device]
    except KeyError:
        raise KeyError(f"{path}: no simulated device {device!r} (have {', '.join(cell.firmwares)})") from None
