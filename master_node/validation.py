"""Validation of a prescription before any motion.

`validate()` takes whatever arrived (a mapping, a dispense_msgs Prescription, or garbage) and
returns either `Accepted`, with grams per dose per item and the container each is taken from,
or `Rejected`, with machine codes and reasons that name the item or rule. It never raises on
bad input.
"""
import dataclasses
import datetime
import math
from collections.abc import Mapping
from typing import Any, Callable

from dispense_common.units import UnknownUnit, to_grams
from master_node import safety
from master_node.formulary import Container, Formulary
from master_node.safety import Override, Problem

KINDS = ("granules", "raw_herbs")
MAX_ID_LENGTH = 128  # assumption: ample for any order-numbering scheme; bounds stored text
_CELL_WORDS = {"granules": ("granules", "gallipot", "powder cell"),
               "raw_herbs": ("raw herbs", "drawer", "herb cell")}


class MalformedPrescription(ValueError):
    def __init__(self, message: str, item: str = ""):
        super().__init__(message)
        self.item = item


_MISSING = object()


def _field(source: Any, name: str, default: Any = _MISSING, where: str = "", item: str = "") -> Any:
    if isinstance(source, Mapping):
        value = source.get(name, default)
    else:
        value = getattr(source, name, default)
    if value is _MISSING:
        raise MalformedPrescription(f"{where}field '{name}' is missing", item)
    return value


def _show(value: Any) -> str:
    """A short repr for a message; hostile values can be huge (repr of a 5000-digit int
    raises)."""
    try:
        return repr(value)[:40]
    except ValueError:
        return f"<{type(value).__name__}>"


def _text(value: Any, what: str, item: str = "") -> str:
    if not isinstance(value, str):
        raise MalformedPrescription(f"{what} must be text, not {type(value).__name__}", item)
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise MalformedPrescription(f"{what} is not valid Unicode text", item) from None
    return value


def _list(value: Any, what: str) -> list:
    if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
        raise MalformedPrescription(f"{what} must be a list, not {type(value).__name__}")
    return list(value)


@dataclasses.dataclass(frozen=True)
class PrescriptionItem:
    medicine: str
    amount: float
    unit: str
    note: str = ""

    @classmethod
    def from_mapping(cls, d: Any, position: int = 0) -> "PrescriptionItem":
        label = f"item {position + 1}"
        if isinstance(d, (str, bytes, int, float, list, tuple)) or d is None:
            raise MalformedPrescription(f"{label} must be a mapping of medicine, amount and unit, "
                                        f"not {type(d).__name__} {_show(d)}")
        medicine = _text(_field(d, "medicine", where=f"{label}: "), f"{label}: medicine")
        where = f'{label} "{medicine[:60]}": '
        amount = _field(d, "amount", where=where, item=medicine)
        if isinstance(amount, bool) or not isinstance(amount, (int, float)):
            raise MalformedPrescription(f"{where}amount must be a number, not {_show(amount)}",
                                        medicine)
        try:
            amount = float(amount)
        except OverflowError:  # an int beyond any float
            raise MalformedPrescription(f"{where}amount is too large to be a weight", medicine) from None
        return cls(medicine, amount,
                   _text(_field(d, "unit", where=where, item=medicine), f"{where}unit", medicine),
                   _text(_field(d, "note", "", where=where, item=medicine), f"{where}note", medicine))


@dataclasses.dataclass(frozen=True)
class Prescription:
    id: str
    kind: str
    items: tuple[PrescriptionItem, ...]
    doses: int = 0  # 0 means 1
    prescriber: str = ""
    source: str = ""
    patient: str = ""
    formula: str = ""
    notes: str = ""
    overrides: tuple[str, ...] = ()
    signer: str = ""
    signature: str = ""

    @property
    def dose_count(self) -> int:
        return max(1, self.doses)

    @classmethod
    def from_mapping(cls, d: Any) -> "Prescription":
        """From a mapping or any object with the fields as attributes (e.g. the ROS message).
        Raises MalformedPrescription naming the bad field."""
        if d is None:
            raise MalformedPrescription("no prescription")
        texts = {name: _text(_field(d, name, ""), f"field '{name}'")
                 for name in ("prescriber", "source", "patient", "formula", "notes", "signer",
                              "signature")}
        doses = _field(d, "doses", 0)
        if isinstance(doses, float) and doses.is_integer():
            doses = int(doses)
        if isinstance(doses, bool) or not isinstance(doses, int):
            raise MalformedPrescription(f"doses must be a whole number, not {_show(doses)}")
        items = tuple(PrescriptionItem.from_mapping(x, i)
                      for i, x in enumerate(_list(_field(d, "items"), "items")))
        overrides = tuple(_text(o, "an override")
                          for o in _list(_field(d, "overrides", ()), "overrides"))
        return cls(id=_text(_field(d, "id"), "field 'id'"),
                   kind=_text(_field(d, "kind"), "field 'kind'"), items=items, doses=doses,
                   overrides=overrides, **texts)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class AcceptedItem:
    index: int
    written: str
    medicine_code: str
    medicine: str  # label, e.g. "當歸 Chinese Angelica"
    grams_per_dose: float
    total_g: float
    container: Container
    note: str


@dataclasses.dataclass
class Accepted:
    """A prescription the cell may dispense: the planning input."""

    prescription: Prescription
    kind: str
    doses: int
    items: list[AcceptedItem]
    total_g: float
    warnings: list[str]
    overrides_used: list[Override]
    accepted = True


@dataclasses.dataclass
class Rejected:
    prescription_id: str
    problems: list[Problem]
    warnings: list[str] = dataclasses.field(default_factory=list)
    accepted = False

    @property
    def code(self) -> str:
        return self.problems[0].code

    @property
    def reason(self) -> str:
        return "; ".join(p.reason for p in self.problems)

    @property
    def item(self) -> str:
        return self.problems[0].item


def validate(raw: Any, formulary: Formulary, is_known: Callable[[str], bool] | None = None,
             reserved: Mapping[str, float] | None = None,
             cell_load: Callable[[str], float | None] | None = None,
             tolerance_g: Mapping[str, float] | None = None) -> Accepted | Rejected:
    """Check a prescription against the formulary, the safety rules and the stock.

    is_known(id) says whether the ledger already holds that prescription id; `reserved` gives
    grams per container already promised to queued doses (Ledger.reserved_grams()).
    cell_load(cell) is the work a cell already has queued, or None while it is offline: the
    whole prescription goes to the least loaded online cell that holds all of it (one bowl or
    one turntable takes a prescription). Without it every cell is online and equally loaded.
    tolerance_g gives, per kind, how far a weighing may miss its target (the master's
    granule_tolerance_g and herb threshold): a weighing no larger than that could come out empty
    and still pass, so it is refused."""
    try:
        rx = Prescription.from_mapping(raw)
    except MalformedPrescription as e:
        return Rejected(_best_id(raw), [Problem(safety.MALFORMED, f"malformed prescription: {e}",
                                                e.item)])
    problems, overrides = _check_header(rx, formulary)
    if problems:
        return Rejected(rx.id, problems)
    if is_known is not None and is_known(rx.id):
        return Rejected(rx.id, [Problem(safety.DUPLICATE_PRESCRIPTION,
                                        f"prescription id {rx.id!r} was already received; "
                                        "give a new order a new id")])
    lines, problems = _resolve_items(rx, formulary, (tolerance_g or {}).get(rx.kind))
    findings = safety.check(lines, rx.kind, rx.dose_count, overrides, formulary)
    problems += findings.problems
    items, stock_problems = _take_from_stock(lines, rx, formulary, reserved or {},
                                             cell_load or (lambda cell: 0.0))
    problems += stock_problems
    if problems:
        return Rejected(rx.id, problems, findings.warnings)
    return Accepted(rx, rx.kind, rx.dose_count, items, sum(i.total_g for i in items),
                    findings.warnings + _expiring(items, formulary), findings.overrides_used)


def _best_id(raw: Any) -> str:
    """The id of a malformed prescription, if it has a readable one, for the status message."""
    value = _field(raw, "id", "")
    return value if isinstance(value, str) and value.isprintable() else ""


def _check_header(rx: Prescription, formulary: Formulary) -> tuple[list[Problem], list[Override]]:
    policy = formulary.policy
    bad = []
    if not rx.id.strip():
        bad.append("the prescription id is empty")
    elif (len(rx.id) > MAX_ID_LENGTH or "/" in rx.id or not rx.id.isprintable()
          or rx.id != rx.id.strip()):
        bad.append(f"prescription id {rx.id[:40]!r} must be at most {MAX_ID_LENGTH} printable "
                   "characters without '/' or surrounding spaces")
    if rx.kind not in KINDS:
        bad.append(f"kind {rx.kind[:40]!r} must be one of {', '.join(KINDS)}")
    if not rx.items:
        bad.append("the prescription has no items")
    elif len(rx.items) > policy.max_items:
        bad.append(f"{len(rx.items)} items; the cell takes at most {policy.max_items}")
    if not 0 <= rx.doses <= policy.max_doses:
        bad.append(f"doses {_show(rx.doses)} must be between 1 and {policy.max_doses} (0 means 1)")
    overrides = []
    for text in rx.overrides:
        try:
            overrides.append(safety.parse_override(text))
        except ValueError as e:
            bad.append(str(e))
    return [Problem(safety.MALFORMED, f"malformed prescription: {b}") for b in bad], overrides


def _resolve_items(rx: Prescription, formulary: Formulary,
                   tolerance_g: float | None) -> tuple[list[safety.Line], list[Problem]]:
    policy = formulary.policy
    lines: list[safety.Line] = []
    problems: list[Problem] = []
    for index, item in enumerate(rx.items):
        label = f'item {index + 1} "{item.medicine[:60]}"'
        if not item.medicine.strip():
            problems.append(Problem(safety.MALFORMED, f"item {index + 1}: the medicine is empty"))
            continue
        med = formulary.lookup(item.medicine)
        if med is None:  # first: an unknown medicine is the news, whatever its amount
            close = formulary.suggest(item.medicine)
            hint = ("; did you mean " + " or ".join(f"{m.label} ({m.code})" for m in close) + "?"
                    if close else "")
            problems.append(Problem(safety.UNKNOWN_MEDICINE,
                                    f"{label}: not in the formulary{hint}", item.medicine))
            continue
        try:
            grams = to_grams(item.amount, item.unit, formulary.policy.jin_g)
        except UnknownUnit as e:
            problems.append(Problem(safety.UNKNOWN_UNIT, f"{label}: {e}", item.medicine))
            continue
        if math.isfinite(item.amount) and item.amount > 0 and not math.isfinite(grams):
            problems.append(Problem(safety.ABSURD_AMOUNT, f"{label}: {item.amount:.4g} {item.unit[:20]} is too "
                                    "large to be a weight", item.medicine))
            continue
        if not (math.isfinite(grams) and grams > 0):
            problems.append(Problem(safety.BAD_AMOUNT, f"{label}: amount {item.amount!r} "
                                    f"{item.unit[:20]} must be a positive number", item.medicine))
            continue
        if not policy.min_amount_g <= grams <= policy.absurd_amount_g:
            problems.append(Problem(
                safety.ABSURD_AMOUNT,
                f"{label}: {grams:.4g} g per {safety.UNIT_WORD[rx.kind]} "
                f"is outside what a dispensing cell can weigh ({policy.min_amount_g:g} to "
                f"{policy.absurd_amount_g:g} g); check the amount and unit", item.medicine))
            continue
        # One weighing: granules weigh the whole order of a medicine into the bowl, raw herbs one
        # packet's share.
        weighed = grams * rx.dose_count if rx.kind == "granules" else grams
        if tolerance_g is not None and weighed <= tolerance_g:
            what = "in all" if rx.kind == "granules" else "per packet"
            problems.append(Problem(
                safety.ABSURD_AMOUNT,
                f"{label}: {weighed:.4g} g {what} is within the cell's tolerance of "
                f"±{tolerance_g:g} g, so even nothing would pass as dispensed; weigh it by hand",
                item.medicine))
            continue
        line = safety.Line(index, item.medicine, med, grams)
        first = next((x for x in lines if x.medicine.code == med.code), None)
        if first is not None:
            problems.append(Problem(
                safety.DUPLICATE_ITEM,
                f"{first.describe()} and {line.describe()} are the same medicine; write it "
                "once with the combined amount", item.medicine))
            continue
        lines.append(line)
    return lines, problems


def _take_from_stock(lines: list[safety.Line], rx: Prescription, formulary: Formulary,
                     reserved: Mapping[str, float],
                     cell_load: Callable[[str], float | None]) -> tuple[list[AcceptedItem], list[Problem]]:
    """The containers of the one cell that weighs the whole prescription: of the online cells
    that hold every item in stock, the least loaded (by name on a tie). If none can,
    the problems of the cell that came closest."""
    today = formulary.today()
    boxes = {line.index: formulary.containers(line.medicine.code, rx.kind) for line in lines}
    expired = {index: [b for b in found if b.expired(today)] for index, found in boxes.items()}
    boxes = {index: [b for b in found if not b.expired(today)] for index, found in boxes.items()}
    missing = [_out_of_date(line, expired[line.index], today) if expired[line.index]
               else _not_available(line, rx, formulary) for line in lines if not boxes[line.index]]
    present = [line for line in lines if boxes[line.index]]
    if not present:
        return [], missing
    cells = list(dict.fromkeys(b.cell for line in present for b in boxes[line.index]))
    online = [cell for cell in cells if cell_load(cell) is not None]
    if not online:
        cell_word = _CELL_WORDS[rx.kind][2]
        return [], missing + [Problem(
            safety.NOT_AVAILABLE, f"every {cell_word} that stocks these items is offline "
            f"({', '.join(cells)}); send it again when one is back", present[0].written)]
    tries = [(cell, *_take_in_cell(present, boxes, cell, rx, reserved, formulary.packets(cell))) for cell in online]
    served = [t for t in tries if not t[2]]
    if served:
        _, items, _ = min(served, key=lambda t: (cell_load(t[0]), t[0]))
        return items, missing
    _, _, problems = min(tries, key=lambda t: len(t[2]))
    return [], missing + problems


def _out_of_date(line: safety.Line, expired: list[Container], today: datetime.date) -> Problem:
    """Every container that holds the item holds a lot past its expiry date."""
    held = "; ".join(b.expiry_text(today) for b in expired)
    return Problem(safety.EXPIRED, f"{line.describe()}: {held}: empty it and refill it from an unexpired lot "
                                   "(dispense refill ... --emptied)", line.written)


def _expiring(items: list[AcceptedItem], formulary: Formulary) -> list[str]:
    """Warnings for the containers chosen whose lot expires within the policy's warning days."""
    today, days = formulary.today(), formulary.policy.expiry_warning_days
    last = (today + datetime.timedelta(days=days)).isoformat()
    boxes = {item.container.id: item.container for item in items if item.container.expires}
    return [f"{box.expiry_text(today)}, {_in_days((datetime.date.fromisoformat(box.expires) - today).days)}: "
            "replace the lot before then" for box in boxes.values() if box.expires <= last]


def _in_days(days: int) -> str:
    return {0: "today", 1: "tomorrow"}.get(days, f"in {days} days")


def _not_available(line: safety.Line, rx: Prescription, formulary: Formulary) -> Problem:
    form_word, box_word, cell_word = _CELL_WORDS[rx.kind]
    med = line.medicine
    why = (f"no {box_word} on the {cell_word} holds it" if rx.kind in med.forms
           else f"it is not supplied as {form_word}")
    elsewhere = sorted({c.form for c in formulary.containers(med.code)} - {rx.kind})
    hint = "".join(f"; the {_CELL_WORDS[f][2]} stocks it as {_CELL_WORDS[f][0]}" for f in elsewhere)
    return Problem(safety.NOT_AVAILABLE, f"{line.describe()} is not available as {form_word}: {why}{hint}",
                   line.written)


def _take_in_cell(lines: list[safety.Line], boxes: dict, cell: str, rx: Prescription,
                  reserved: Mapping[str, float], packets: int | None) -> tuple[list[AcceptedItem], list[Problem]]:
    """packets: how many packets the cell fills at once (a herb cell), None for a bowl."""
    _, box_word, cell_word = _CELL_WORDS[rx.kind]
    if packets is not None and rx.dose_count > packets:
        # One packet per dose: a further one would go into a holder already filled, two doses mixed.
        return [], [Problem(safety.TOO_MANY_PACKETS, f"{rx.dose_count} doses as raw herbs: {cell_word} {cell!r} "
                            f"fills one packet per dose and its turntable holds {packets}; send it as "
                            f"prescriptions of at most {packets} doses")]
    items, problems = [], []
    for line in lines:
        here = [b for b in boxes[line.index] if b.cell == cell]
        if not here:
            others = sorted({b.cell for b in boxes[line.index]})
            problems.append(Problem(
                safety.NOT_AVAILABLE,
                f"{line.describe()}: no {box_word} on {cell_word} {cell!r} holds it, and one "
                f"{cell_word} weighs the whole prescription (it stands on {', '.join(others)})",
                line.written))
            continue
        total = line.grams_per_dose * rx.dose_count
        free = {b.id: b.stock_g - reserved.get(b.id, 0.0) for b in here}
        box = next((b for b in here if free[b.id] >= total - 1e-9), None)
        if box is None:
            best = max(here, key=lambda b: free[b.id])
            promised = reserved.get(best.id, 0.0)
            held = f"{best.id} ({best.tag}) holds {best.stock_g:.4g} g" + (
                f", of which {promised:.4g} g is promised to queued doses" if promised else "")
            if len(here) > 1:  # each medicine is weighed from one container
                held += (f", the most of the {len(here)} containers holding it, and no one of them holds "
                         "it all")
            problems.append(Problem(
                safety.INSUFFICIENT_STOCK,
                f"{line.describe()}: needs {total:.4g} g ({rx.dose_count} x "
                f"{line.grams_per_dose:.4g} g) but {held}; refill it or lower the doses",
                line.written))
            continue
        note = rx.items[line.index].note
        items.append(AcceptedItem(line.index, line.written, line.medicine.code, line.medicine.label,
                                  line.grams_per_dose, total, box, note))
    return items, problems
