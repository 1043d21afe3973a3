"""What has been poured into a receptacle (the lift's mixing bowl, a packet on the herb cell's
turntable), dose by dose, as the device's own load cell weighed it. Pure: no ROS."""
import dataclasses


@dataclasses.dataclass
class Contents:
    dose_ids: list = dataclasses.field(default_factory=list)
    medicines: list = dataclasses.field(default_factory=list)
    grams: list = dataclasses.field(default_factory=list)

    def add(self, dose_id: str, medicine: str, grams: float) -> None:
        self.dose_ids.append(dose_id)
        self.medicines.append(medicine)
        self.grams.append(grams)

    @property
    def total_g(self) -> float:
        return sum(self.grams)
