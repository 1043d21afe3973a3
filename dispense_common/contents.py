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

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data):
        """What to_dict() gave; ValueError for anything else."""
        try:
            made = cls(**data)
        except TypeError as exc:
            raise ValueError(f"not the contents of a {cls.__name__.lower()}: {data!r}") from exc
        # Each field of the kind it is declared (a receptacle's id a str, a packet's index an int).
        if not all(isinstance(getattr(made, f.name), f.type) for f in dataclasses.fields(made)) \
                or len({len(made.dose_ids), len(made.medicines), len(made.grams)}) != 1 \
                or not all(isinstance(s, str) for s in made.dose_ids + made.medicines) \
                or not all(isinstance(g, (int, float)) and not isinstance(g, bool) for g in made.grams):
            raise ValueError(f"not the contents of a {cls.__name__.lower()}: {data!r}")
        return made
