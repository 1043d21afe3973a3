"""The ledger's account of one prescription, as a pharmacist checks it after the fact (a patient's
question, an audit): what became of it, each dose weighed for it and where its bowl (packets)
went. It is read from the ledger, so it answers for any prescription the cell received, where
the latched topics keep only the latest. ROS-free: the master node adapts it to GetPrescription.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from dispense_common.ledger import OUTCOME_CANCELLED, OUTCOME_FAILED, OUTCOME_OUT_OF_TOLERANCE, DoseRecord, Ledger
from dispense_common.times import minute


@dataclass
class Account:
    prescription_id: str
    state: str
    reason: str
    patient: str
    received: dict
    received_time: float
    doses_planned: int
    records: list[DoseRecord] = field(default_factory=list)
    # When the ledger stored each record, by the master's clock: the records' own start and end
    # are the devices' (simulated time, on the simulated cell).
    recorded: list[float] = field(default_factory=list)
    bowl: str = ""

    def summary(self) -> str:
        """'RX-1 (patient P-7): done; 12 of 12 doses recorded, 36.21 g weighed; bowl taken off ...'"""
        who = f" (patient {self.patient})" if self.patient else ""
        head = f"{self.prescription_id}{who}: {self.state.replace('_', ' ')}"
        if self.state == "rejected":
            return f"{head}: {self.reason}"
        weighed = sum(r.measured_g for r in self.records)
        parts = [f"{len(self.records)} of {self.doses_planned} doses recorded, {weighed:.2f} g weighed"]
        counts = [(sum(r.outcome == o for r in self.records), word) for o, word in (
            (OUTCOME_OUT_OF_TOLERANCE, "out of tolerance"), (OUTCOME_FAILED, "failed"),
            (OUTCOME_CANCELLED, "cancelled"))]
        parts += [f"{n} {word}" for n, word in counts if n]
        text = f"{head}; {', '.join(parts)}"
        if self.reason:
            text += f"; {self.reason}"
        return f"{text}; {self.bowl}" if self.bowl else text


def account(ledger: Ledger, prescription_id: str, receptacle: Callable[[str], str]) -> Account | None:
    """The account of `prescription_id`, or None if the ledger never received it. `receptacle`
    names what a cell fills ("bowl" or "packets")."""
    rx = ledger.prescription(prescription_id)
    if rx is None:
        return None
    received = rx["received"]
    bowls = [b for b in ledger.bowls() if b["prescription_id"] == prescription_id]
    doses = ledger.doses(prescription_id)
    stored = {d["dose_id"]: d["updated"] for d in doses}  # a dose's last change is its record
    records = ledger.records(prescription_id)
    return Account(prescription_id, rx["state"], rx["reason"], str(received.get("patient") or ""), received,
                   rx["created"], len(doses), records, [stored[r.dose_id] for r in records],
                   "; ".join(_bowl_text(b, receptacle(b["cell"])) for b in bowls))


def _bowl_text(bowl: dict, what: str) -> str:
    cell = bowl["cell"]
    if bowl["exchanged"] is not None:
        return f"its {what} taken off cell {cell!r} by {bowl['operator_id']} at {minute(bowl['exchanged'])}"
    if bowl["ready"] is not None:
        verb = "wait" if what == "packets" else "waits"
        return f"its {what} {verb} to be taken off cell {cell!r} since {minute(bowl['ready'])}"
    return f"its {what} on cell {cell!r}, being filled"

