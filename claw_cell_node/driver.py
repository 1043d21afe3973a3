"""Driver of the herb claw cell's controller (XYZ platform, 3-DOF arm with claw, drawers,
strain-gauge pan, packet turntable), over any backend (see dispense_common.device).

The controller runs two motion groups independently: the arm (HOME, MOVE, JOINTS, OPEN, CLOSE,
GRASP, PLACE, REMOVE, RETURN) and the pan (WEIGH, TARE, POUR); one command of each may run at
once, from two threads. Arm commands take `path`: "seq" moves one axis after another as the
paper's controller does, "blend" moves the axes together.
"""
from dataclasses import dataclass, field

from dispense_common.device import Device


@dataclass(frozen=True)
class ClawStatus:
    state: str  # idle | busy | estop
    arm: str  # the arm group's running command, or "idle"
    pan: str  # the pan group's running command, or "idle"
    homed: bool
    x: float
    y: float
    z: float
    j1: float
    j2: float
    j3: float
    width: float  # claw opening, mm
    holding: int  # herb pieces in the claw
    open: str  # id of the open drawer, or "-"
    t: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Completion:
    t: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class GraspResult:
    held: int  # herb pieces captured
    x: float  # where the claw actually went down, drawer frame, mm
    y: float
    width: float
    t: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RemoveResult:
    held: int  # herb pieces taken back off the pan
    t: float
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Weighing:
    grams: float  # the cell's own scale reading, not the ground truth
    stable: bool
    t: float
    extra: dict = field(default_factory=dict)


class ClawDriver(Device):
    kind = "claw_cell"

    def status(self) -> ClawStatus:
        return self._request("STATUS", ClawStatus)

    def home(self, cancel=None, timeout_s=None) -> Completion:
        return self._run("HOME", Completion, cancel=cancel, timeout_s=timeout_s)

    def move(self, x: float, y: float, z: float, joints: tuple[float, float, float] | None = None,
             path: str = "seq", cancel=None, timeout_s=None) -> Completion:
        """Move the XYZ platform to (x, y, z) mm, and the arm to `joints` (degrees) if given."""
        angles = dict(zip(("j1", "j2", "j3"), joints)) if joints is not None else {}
        return self._run("MOVE", Completion, cancel=cancel, timeout_s=timeout_s, x=x, y=y, z=z, path=path,
                         **angles)

    def joints(self, j1: float, j2: float, j3: float, cancel=None, timeout_s=None) -> Completion:
        """Set the arm's joint angles in degrees."""
        return self._run("JOINTS", Completion, cancel=cancel, timeout_s=timeout_s, j1=j1, j2=j2, j3=j3)

    def open_drawer(self, drawer: str, path: str = "seq", cancel=None, timeout_s=None) -> Completion:
        return self._run("OPEN", Completion, cancel=cancel, timeout_s=timeout_s, drawer=drawer, path=path)

    def close_drawer(self, drawer: str, path: str = "seq", cancel=None, timeout_s=None) -> Completion:
        return self._run("CLOSE", Completion, cancel=cancel, timeout_s=timeout_s, drawer=drawer, path=path)

    def grasp(self, drawer: str, x: float, y: float, width: float, path: str = "seq", cancel=None,
              timeout_s=None) -> GraspResult:
        """Grasp in the open drawer at (x, y) mm, drawer frame, with claw opening `width` mm."""
        return self._run("GRASP", GraspResult, cancel=cancel, timeout_s=timeout_s,
                         drawer=drawer, x=x, y=y, width=width, path=path)

    def place(self, path: str = "seq", cancel=None, timeout_s=None) -> Completion:
        """Drop what the claw holds onto the pan."""
        return self._run("PLACE", Completion, cancel=cancel, timeout_s=timeout_s, path=path)

    def remove(self, grams: float, path: str = "seq", cancel=None, timeout_s=None) -> RemoveResult:
        """Scoop about `grams` back off the pan into the claw."""
        return self._run("REMOVE", RemoveResult, cancel=cancel, timeout_s=timeout_s, grams=grams, path=path)

    def return_to_drawer(self, drawer: str, path: str = "seq", cancel=None, timeout_s=None) -> Completion:
        """Put what the claw holds back into the (open) drawer."""
        return self._run("RETURN", Completion, cancel=cancel, timeout_s=timeout_s, drawer=drawer, path=path)

    def weigh(self, cancel=None, timeout_s=None) -> Weighing:
        return self._run("WEIGH", Weighing, cancel=cancel, timeout_s=timeout_s)

    def tare(self, cancel=None, timeout_s=None) -> Completion:
        return self._run("TARE", Completion, cancel=cancel, timeout_s=timeout_s)

    def span(self, reference_g: float, cancel=None, timeout_s=None) -> Weighing:
        """Set the pan load cell's span so that what is on it reads reference_g (a test weight)."""
        return self._run("SPAN", Weighing, cancel=cancel, timeout_s=timeout_s, ref=f"{reference_g:.3f}")

    def pour(self, packet: int, dose_id: str = "", cancel=None, timeout_s=None) -> Completion:
        """Tip the pan's contents into herb packet `packet` on the turntable."""
        return self._run("POUR", Completion, cancel=cancel, timeout_s=timeout_s, packet=packet, dose=dose_id)

    def read_tag(self, drawer: str) -> str:
        return self.backend.request("TAG", drawer=drawer)["tag"]
