"""The packets on the herb cell's turntable and what has been poured into each. Pure: no ROS.

One set of packets per prescription, as one bowl per prescription on the powder cell's lift
(lift_node.bowl). A packet's contents are the grams its pan weighed before the pour, the figures
its dose records carry.
"""
import dataclasses

from dispense_common.contents import Contents


@dataclasses.dataclass
class Packet(Contents):
    index: int = 0


class Turntable:
    def __init__(self):
        self._sets = 0
        self.turntable_id = ""
        self.prescription_id = ""
        self.packets: dict[int, Packet] = {}
        self._new_set()

    def _new_set(self) -> None:
        self._sets += 1
        self.turntable_id, self.prescription_id, self.packets = f"turntable_{self._sets}", "", {}

    @property
    def total_g(self) -> float:
        return sum(p.total_g for p in self.packets.values())

    def poured(self, prescription_id: str, packet_index: int, dose_id: str, herb: str, grams: float) -> bool:
        """A packet's pour has ended: False if it was counted already (a resent goal's answer)."""
        if self.prescription_id not in ("", prescription_id):
            # Another prescription's first pour, with no exchange heard: the last one's packets
            # are off all the same, for the master sends none before (or, with exchanges not
            # confirmed, takes the next prescription itself for word of it).
            self._new_set()
        if any(dose_id in p.dose_ids for p in self.packets.values()):
            return False
        self.prescription_id = prescription_id
        self.packets.setdefault(packet_index, Packet(index=packet_index)).add(dose_id, herb, grams)
        return True

    def state(self) -> dict:
        """The packets for the claw cell's state file (restore)."""
        return {"sets": self._sets, "turntable_id": self.turntable_id, "prescription_id": self.prescription_id,
                "packets": [p.to_dict() for _, p in sorted(self.packets.items())]}

    def restore(self, state: dict) -> None:
        """The packets on the turntable as state() gave them before a restart; ValueError for
        anything else."""
        try:
            sets, turntable_id, pid = int(state["sets"]), str(state["turntable_id"]), str(state["prescription_id"])
            packets = {int(p["index"]): Packet.from_dict(p) for p in state["packets"]}
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a turntable's packets: {state!r}") from exc
        self._sets, self.turntable_id, self.prescription_id, self.packets = sets, turntable_id, pid, packets

    def exchanged(self, prescription_id: str) -> bool:
        """An operator took `prescription_id`'s packets off and put empty ones on (the master's
        word): False if the packets on the turntable are not that prescription's."""
        if not prescription_id or self.prescription_id != prescription_id:
            return False
        self._new_set()
        return True
