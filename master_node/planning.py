"""Turn an accepted prescription into device goals, one queue per device.

Granules: each medicine's whole order (amount x doses) is weighed into the mixing bowl, in
spoonfuls no larger than the spoon holds; each shelf has its own weighing mechanism, so each
shelf gets its own queue and the shelves run in parallel (powder paper §2.1, Figure 31).

Raw herbs: one goal per herb per packet, herb-major, so one drawer opening serves every packet
of that herb (herb paper §2.2, Figure 5); the first goal of a herb opens the drawer and the
last returns what the claw holds and closes it.

dose_id = "<prescription_id>/<item_index>/<packet_index>/<part>", all 0-based: stable across
restarts, so the ledger can tell a planned dose from a new one.
"""
import dataclasses
import math

from master_node.validation import Accepted

# Powder paper §3.1: discharges were weighed at 3, 5, 10, 15, 18 and 21 g. Assumption: the
# spoon holds at least the largest tested weight, so no spoonful is planned above 21 g.
SPOON_CAPACITY_G = 21.0
# Powder paper §1: "a small error for each prescribed dose is expected (e.g., lower than
# ± 0.2 g)".
GRANULE_TOLERANCE_G = 0.2
# Herb paper §3.2: "The acceptable error threshold was set to 2 g".
HERB_THRESHOLD_G = 2.0


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    spoon_capacity_g: float = SPOON_CAPACITY_G
    granule_tolerance_g: float = GRANULE_TOLERANCE_G
    herb_threshold_g: float = HERB_THRESHOLD_G

    def __post_init__(self):
        # Set from the master's parameters: a zero spoon would divide a plan by zero, a negative
        # tolerance record every dose out of tolerance.
        for name, value in dataclasses.asdict(self).items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of grams, not {value!r}")

    def tolerance_g(self) -> dict[str, float]:
        """How far a weighing of each kind may miss its target."""
        return {"granules": self.granule_tolerance_g, "raw_herbs": self.herb_threshold_g}


@dataclasses.dataclass(frozen=True)
class Goal:
    """One weighing for one device: a spoonful from a gallipot or a packet's share of a herb."""

    dose_id: str
    prescription_id: str
    kind: str  # granules | raw_herbs
    queue: str  # "shelf_1", "shelf_2", ... or "claw_cell" (Container.queue)
    item_index: int
    packet_index: int
    part: int
    medicine_code: str
    medicine: str
    container: str  # "shelf_1/slot_3" or "drawer_2"
    expected_tag: str
    shelf: int | None
    slot: int | None
    target_g: float
    tolerance_g: float
    first_packet: bool
    last_packet: bool
    cell: str = ""  # the cell whose bowl or turntable takes it (Container.cell)


@dataclasses.dataclass
class Plan:
    prescription_id: str
    kind: str
    doses: int
    queues: dict[str, list[Goal]]  # device queue -> goals in the order that device runs them
    total_g: float

    @property
    def goals(self) -> list[Goal]:
        return [goal for queue in self.queues.values() for goal in queue]


def spoonfuls(total_g: float, capacity_g: float) -> list[float]:
    """Equal parts no larger than the spoon: 45 g with a 21 g spoon is 3 x 15 g, not
    21 + 21 + 3 g, so no part falls below the weights the powder paper measured (§3.1: 3 g
    and up) merely as a remainder."""
    count = max(1, math.ceil(total_g / capacity_g - 1e-9))
    return [total_g / count] * count


def plan(accepted: Accepted, config: PlanConfig = PlanConfig()) -> Plan:
    if accepted.kind == "granules":
        queues = _granule_queues(accepted, config)
    else:
        queues = {accepted.items[0].container.queue: _herb_goals(accepted, config)}
    return Plan(accepted.prescription.id, accepted.kind, accepted.doses, queues,
                accepted.total_g)


def _goal(accepted: Accepted, item, packet: int, part: int, target_g: float, tolerance_g: float,
          queue: str, first: bool, last: bool) -> Goal:
    pid = accepted.prescription.id
    box = item.container
    return Goal(
        dose_id=f"{pid}/{item.index}/{packet}/{part}", prescription_id=pid, kind=accepted.kind,
        queue=queue, item_index=item.index, packet_index=packet, part=part,
        medicine_code=item.medicine_code, medicine=item.medicine, container=box.id,
        expected_tag=box.tag, shelf=box.shelf, slot=box.slot, target_g=target_g,
        tolerance_g=tolerance_g, first_packet=first, last_packet=last, cell=box.cell)


def _granule_queues(accepted: Accepted, config: PlanConfig) -> dict[str, list[Goal]]:
    queues: dict[str, list[Goal]] = {}
    # Slot 1 is nearest the start position, so each shelf works outwards.
    for item in sorted(accepted.items, key=lambda i: (i.container.shelf, i.container.slot)):
        queue = item.container.queue
        parts = spoonfuls(item.total_g, config.spoon_capacity_g)
        for part, grams in enumerate(parts):
            queues.setdefault(queue, []).append(_goal(
                accepted, item, 0, part, grams, config.granule_tolerance_g, queue,
                first=part == 0, last=part == len(parts) - 1))
    return dict(sorted(queues.items()))


def _herb_goals(accepted: Accepted, config: PlanConfig) -> list[Goal]:
    goals = []
    for item in accepted.items:
        for packet in range(accepted.doses):
            goals.append(_goal(accepted, item, packet, 0, item.grams_per_dose,
                               config.herb_threshold_g, item.container.queue, first=packet == 0,
                               last=packet == accepted.doses - 1))
    return goals
