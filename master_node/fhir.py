"""HL7 FHIR R4 MedicationRequest to the cell's Prescription mapping.

A hospital information system sends one prescription either as a single MedicationRequest
(one medicine) or as a Bundle of MedicationRequests sharing one groupIdentifier, one resource
per medicine of the formula. `to_prescription()` maps the structure only; whether the medicine,
amount and stock are acceptable is decided by master_node.validation, as for every other
prescription. A resource the mapping cannot read raises InvalidResource carrying a FHIR
OperationOutcome whose issues name the problem and its FHIRPath.

Mapping (R4 element -> Prescription field):

  groupIdentifier.value (a Bundle: shared by every entry),
    else identifier[0].value (a single resource)           -> id
  requester.display, else requester.reference               -> prescriber
  subject.reference                                         -> patient
  category[].coding[] with system KIND_SYSTEM: its code     -> kind ("granules" | "raw_herbs")
  extension DOSES_EXTENSION valuePositiveInt, else
    dispenseRequest.numberOfRepeatsAllowed + 1 (the first
    fill and its repeats, one fill per dose or packet),
    else 1; both given must agree                           -> doses
  extension FORMULA_EXTENSION valueString                   -> formula
  note[].text (every entry, in order, once each)            -> notes
  per resource, one item:
    medicationCodeableConcept: the coding of system
      FORMULARY_SYSTEM (its code), else text, else the first
      coding display, else the first coding code            -> items[].medicine
    dosageInstruction[0].doseAndRate[0].doseQuantity.value  -> items[].amount (per dose/packet)
    doseQuantity: code when system is UCUM (g, mg or kg), else unit,
      else code (traditional units such as mace, 錢 as written) -> items[].unit
    dosageInstruction[0].text                               -> items[].note
  source is "fhir"; overrides, signer and signature are left empty.

Refused: another resourceType; status other than active (a draft is not yet actionable: FHIR
R4 request-status); intent other than order;
doNotPerform true; any modifierExtension (FHIR R4 Extensibility: a modifier the reader does
not understand forbids processing the resource);
an element R4 does not define, in the request and in the elements read from it (usually a
misspelling that would otherwise be ignored); codings that name different medicines of the
formulary, and (given the formulary's names) a code, text or display naming another of its
medicines than the rest do;
medicationReference; a dose range or a dose with a comparator; more than one dosage instruction
or dose per medicine; a Bundle whose entries disagree on the prescription's header.

Plain JSON checks rather than a FHIR model library: fhir.resources 8 models R5 and R4B, not R4,
and takes decimals given as strings; its R4 release (6.x) needs pydantic 1. The few elements
read here are checked where they are read, each issue with its own FHIRPath.
"""
import json
import math
from collections.abc import Callable, Iterable
from typing import Any, NoReturn

from dispense_common.units import METRIC_G

FORMULARY_SYSTEM = "urn:tcm-dispensing-cell:formulary"
KIND_SYSTEM = "urn:tcm-dispensing-cell:kind"
DOSES_EXTENSION = "urn:tcm-dispensing-cell:fhir:doses"
FORMULA_EXTENSION = "urn:tcm-dispensing-cell:fhir:formula"
UCUM = "http://unitsofmeasure.org"
# The UCUM mass codes the cell weighs in: its metric units, whose UCUM codes are their names.
# UCUM codes are case-sensitive ("G" is the gauss, "MG" nothing at all), so a code is taken only
# as written here.
UCUM_MASS = tuple(METRIC_G)

ACCEPTED_STATUS = ("active",)
ACCEPTED_INTENT = ("order",)
BUNDLE_TYPES = ("collection", "transaction", "batch")
MAX_DOSES = 2 ** 32 - 1  # Prescription.doses is a uint32
# Assumption: a MedicationRequest nests about 8 levels deep; 64 bounds the walk over hostile
# input well inside Python's recursion limit.
MAX_DEPTH = 64

# FHIR R4 (4.0.1) element names, from the resources' StructureDefinitions.
MEDICATION_REQUEST_ELEMENTS = frozenset((
    "resourceType", "id", "meta", "implicitRules", "language", "text", "contained", "extension",
    "modifierExtension", "identifier", "status", "statusReason", "intent", "category",
    "priority", "doNotPerform", "reportedBoolean", "reportedReference",
    "medicationCodeableConcept", "medicationReference", "subject", "encounter",
    "supportingInformation", "authoredOn", "requester", "performer", "performerType",
    "recorder", "reasonCode", "reasonReference", "instantiatesCanonical", "instantiatesUri",
    "basedOn", "groupIdentifier", "courseOfTherapyType", "insurance", "note",
    "dosageInstruction", "dispenseRequest", "substitution", "priorPrescription",
    "detectedIssue", "eventHistory"))
# The data types read from a request (FHIR R4 Datatypes and Dosage).
CODEABLE_CONCEPT_ELEMENTS = frozenset(("id", "extension", "coding", "text"))
CODING_ELEMENTS = frozenset(("id", "extension", "system", "version", "code", "display", "userSelected"))
DOSAGE_ELEMENTS = frozenset((
    "id", "extension", "modifierExtension", "sequence", "text", "additionalInstruction",
    "patientInstruction", "timing", "asNeededBoolean", "asNeededCodeableConcept", "site", "route",
    "method", "doseAndRate", "maxDosePerPeriod", "maxDosePerAdministration", "maxDosePerLifetime"))
DOSE_AND_RATE_ELEMENTS = frozenset(("id", "extension", "type", "doseRange", "doseQuantity", "rateRatio",
                                    "rateRange", "rateQuantity"))
QUANTITY_ELEMENTS = frozenset(("id", "extension", "value", "comparator", "unit", "system", "code"))
BUNDLE_ELEMENTS = frozenset(("resourceType", "id", "meta", "implicitRules", "language",
                             "identifier", "type", "timestamp", "total", "link", "entry",
                             "signature"))
BUNDLE_ENTRY_ELEMENTS = frozenset(("id", "extension", "modifierExtension", "link", "fullUrl",
                                   "resource", "search", "request", "response"))


class InvalidResource(ValueError):
    """The resource cannot become a prescription. `outcome` is the OperationOutcome;
    `structural` is true when the body is no resource of an accepted type at all (HTTP 400),
    false when a resource breaks the mapping's rules (HTTP 422)."""

    def __init__(self, outcome: dict, structural: bool = False):
        super().__init__("; ".join(i["diagnostics"] for i in outcome["issue"]))
        self.outcome = outcome
        self.structural = structural


def issue(code: str, diagnostics: str, expression: str | None, severity: str = "error") -> dict:
    """One OperationOutcome issue; `expression` is the FHIRPath of the offending element
    (None when there is no element, e.g. a body that is not JSON)."""
    found = {"severity": severity, "code": code, "diagnostics": diagnostics}
    if expression is not None:
        found["expression"] = [expression]
    return found


def operation_outcome(issues: Iterable[dict]) -> dict:
    return {"resourceType": "OperationOutcome", "issue": list(issues)}


def _fail(code: str, diagnostics: str, expression: str | None,
          structural: bool = False) -> NoReturn:
    raise InvalidResource(operation_outcome([issue(code, diagnostics, expression)]), structural)


def parse(body: bytes | str) -> Any:
    """Strict JSON: UTF-8, no NaN or Infinity, no key given twice (which one would count?)."""
    def no_constant(name):
        raise ValueError(f"{name} is not a JSON number")

    def unique_keys(pairs):
        keys = [k for k, _ in pairs]
        repeated = sorted({k for k in keys if keys.count(k) > 1})
        if repeated:
            raise ValueError(f"key {repeated[0]!r} is given more than once")
        return dict(pairs)

    try:
        text = body.decode("utf-8") if isinstance(body, bytes) else body
        resource = json.loads(text, parse_constant=no_constant, object_pairs_hook=unique_keys)
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        _fail("structure", f"the body is not a JSON resource: {e}", None, structural=True)
    problem = _tree_problem(resource)
    if problem:
        _fail("structure", f"the body is not a FHIR resource: {problem}", None, structural=True)
    return resource


def _tree_problem(value: Any) -> str:
    """Nesting too deep for the walk, text that is no Unicode (JSON lets a lone surrogate
    escape through, e.g. "\\ud800", which no message field can carry), or text with a control
    character, which a FHIR string may not hold (R4 datatypes: string) and which a ROS string
    would not carry whole (it ends at a NUL: "RX-77\\u0000-2" would arrive as "RX-77")."""
    stack = [(value, 1)]
    while stack:
        value, depth = stack.pop()
        if depth > MAX_DEPTH:
            return f"it nests deeper than {MAX_DEPTH} levels"
        if isinstance(value, str):
            try:
                value.encode("utf-8")
            except UnicodeEncodeError:
                return f"the text {value[:20]!r} is not valid Unicode"
            control = next((c for c in value if ord(c) < 32 and c not in "\t\r\n"), None)
            if control is not None:
                return f"the text {value[:20]!r} holds the control character U+{ord(control):04X}"
        elif isinstance(value, dict):
            stack.extend((key, depth) for key in value)
            stack.extend((child, depth + 1) for child in value.values())
        elif isinstance(value, list):
            stack.extend((child, depth + 1) for child in value)
    return ""


class _Reader:
    """Walks the JSON collecting issues, so one reply names every problem it can. `lookup`, when
    given, is the formulary's name -> medicine code (None for a name it does not know)."""

    def __init__(self, lookup: Callable[[str], str | None] | None = None):
        self.issues: list[dict] = []
        self.lookup = lookup

    def add(self, code: str, diagnostics: str, expression: str) -> None:
        found = issue(code, diagnostics, expression)
        if found not in self.issues:  # an element read twice is reported once
            self.issues.append(found)

    def object(self, value: Any, path: str, required: bool = False) -> dict | None:
        if value is None:
            if required:
                self.add("required", f"{path} is required", path)
            return None
        if not isinstance(value, dict):
            self.add("structure", f"{path} must be a JSON object, not {_json_type(value)}", path)
            return None
        return value

    def array(self, value: Any, path: str, required: bool = False) -> list:
        if value is None or value == []:
            if required:
                self.add("required", f"{path} is required", path)
            return []
        if not isinstance(value, list):
            self.add("structure", f"{path} must be a JSON array, not {_json_type(value)}", path)
            return []
        return value

    def text(self, value: Any, path: str, required: bool = False) -> str:
        if value is None or value == "":
            if required:
                self.add("required", f"{path} is required", path)
            return ""
        if not isinstance(value, str):
            self.add("value", f"{path} must be a string, not {_json_type(value)}", path)
            return ""
        return value

    def integer(self, value: Any, path: str, low: int) -> int | None:
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= MAX_DOSES:
            self.add("value", f"{path} must be a whole number from {low} to {MAX_DOSES}, "
                     f"not {_short(value)}", path)
            return None
        return value

    def known_elements(self, resource: dict, allowed: frozenset, path: str, what: str) -> None:
        for name in map(str, resource):
            base = name[1:] if name.startswith("_") else name  # _x: extensions of primitive x
            if base not in allowed:
                self.add("structure", f"{name!r} is not an element of a FHIR R4 {what}",
                         f"{path}.{name}")

    def modifier_extensions(self, value: Any, path: str) -> None:
        if isinstance(value, dict):
            for name, child in value.items():
                if name == "modifierExtension":
                    self.add("not-supported", f"{path}.modifierExtension changes the meaning of "
                             "the request and the cell does not understand it",
                             f"{path}.modifierExtension")
                else:
                    self.modifier_extensions(child, f"{path}.{name}")
        elif isinstance(value, list):
            for i, child in enumerate(value):
                self.modifier_extensions(child, f"{path}[{i}]")

    def extension(self, resource: dict, url: str, path: str) -> tuple[Any, str] | None:
        """The value[x] of the one extension with this url, and its path."""
        found = [(i, e) for i, e in enumerate(self.array(resource.get("extension"),
                                                         f"{path}.extension"))
                 if isinstance(e, dict) and e.get("url") == url]
        if not found:
            return None
        if len(found) > 1:
            self.add("value", f"extension {url} is given {len(found)} times",
                     f"{path}.extension[{found[1][0]}]")
        index, ext = found[0]
        values = [k for k in ext if isinstance(k, str) and k.startswith("value")]
        where = f"{path}.extension[{index}]"
        if len(values) != 1:
            self.add("required", f"extension {url} needs exactly one value[x]", where)
            return None
        return ext[values[0]], f"{where}.{values[0]}"


def _json_type(value: Any) -> str:
    return {dict: "an object", list: "an array", str: "a string", bool: "a boolean",
            type(None): "null"}.get(type(value), "a number")


def _short(value: Any) -> str:
    if value is None:
        return "nothing"
    try:
        return json.dumps(value, ensure_ascii=False)[:40]
    except (TypeError, ValueError):  # not JSON, or an int too long to print
        return f"<{type(value).__name__}>"


def _header(r: _Reader, res: dict, path: str) -> dict:
    """The prescription-level fields one MedicationRequest gives."""
    status = r.text(res.get("status"), f"{path}.status", required=True)
    if status and status not in ACCEPTED_STATUS:
        r.add("value", f"status {status!r}: the cell dispenses only "
              f"{' or '.join(ACCEPTED_STATUS)} requests", f"{path}.status")
    intent = r.text(res.get("intent"), f"{path}.intent", required=True)
    if intent and intent not in ACCEPTED_INTENT:
        r.add("value", f"intent {intent!r}: the cell dispenses only an order", f"{path}.intent")
    if res.get("doNotPerform") is True:
        r.add("not-supported", "doNotPerform is true: this request forbids the medicine",
              f"{path}.doNotPerform")

    group = r.object(res.get("groupIdentifier"), f"{path}.groupIdentifier")
    group_id = r.text(group.get("value"), f"{path}.groupIdentifier.value", required=True) \
        if group is not None else ""
    identifiers = r.array(res.get("identifier"), f"{path}.identifier")
    first = r.object(identifiers[0], f"{path}.identifier[0]") if identifiers else None
    own_id = r.text(first.get("value"), f"{path}.identifier[0].value") if first else ""

    subject = r.object(res.get("subject"), f"{path}.subject", required=True)
    patient = r.text(subject.get("reference"), f"{path}.subject.reference", required=True) \
        if subject is not None else ""
    requester = r.object(res.get("requester"), f"{path}.requester") or {}
    prescriber = (r.text(requester.get("display"), f"{path}.requester.display")
                  or r.text(requester.get("reference"), f"{path}.requester.reference"))

    # Each shared field with the element it was read from, for a Bundle whose entries differ.
    shared = {"patient": (patient, f"{path}.subject"),
              "prescriber": (prescriber, f"{path}.requester"),
              "kind": _kind(r, res, path), "doses": _doses(r, res, path),
              "formula": _formula(r, res, path)}
    return {"group_id": group_id, "own_id": own_id, "shared": shared,
            "notes": _notes(r, res, path)}


def _kind(r: _Reader, res: dict, path: str) -> tuple[str, str]:
    codes = []
    for i, concept in enumerate(r.array(res.get("category"), f"{path}.category")):
        concept = r.object(concept, f"{path}.category[{i}]") or {}
        for j, coding in enumerate(r.array(concept.get("coding"), f"{path}.category[{i}].coding")):
            where = f"{path}.category[{i}].coding[{j}]"
            coding = r.object(coding, where) or {}
            if coding.get("system") == KIND_SYSTEM:
                codes.append((r.text(coding.get("code"), f"{where}.code", required=True), where))
    if not codes:
        r.add("required", f"{path}.category needs a coding of system {KIND_SYSTEM} whose code "
              "says granules or raw_herbs", f"{path}.category")
        return "", f"{path}.category"
    if len({c for c, _ in codes}) > 1:
        r.add("value", f"{path}.category gives more than one form: "
              f"{', '.join(sorted({c for c, _ in codes}))}", codes[1][1])
    return codes[0]


def _doses(r: _Reader, res: dict, path: str) -> tuple[int, str]:
    from_extension = None
    found = r.extension(res, DOSES_EXTENSION, path)
    if found is not None:
        from_extension = r.integer(found[0], found[1], low=1)
    from_repeats = None
    dispense = r.object(res.get("dispenseRequest"), f"{path}.dispenseRequest") or {}
    repeats = dispense.get("numberOfRepeatsAllowed")
    where = f"{path}.dispenseRequest.numberOfRepeatsAllowed"
    if repeats is not None:
        repeats = r.integer(repeats, where, low=0)
        if repeats is not None:
            from_repeats = repeats + 1
            if from_repeats > MAX_DOSES:
                r.add("value", f"{where} {repeats} means more doses than the cell counts", where)
    if from_extension is not None and from_repeats is not None and from_extension != from_repeats:
        r.add("business-rule", f"the doses extension says {from_extension} but "
              f"numberOfRepeatsAllowed {from_repeats - 1} means {from_repeats}", found[1])
    if from_extension is not None:
        return from_extension, found[1]
    return from_repeats or 1, where


def _formula(r: _Reader, res: dict, path: str) -> tuple[str, str]:
    found = r.extension(res, FORMULA_EXTENSION, path)
    if found is None:
        return "", f"{path}.extension"
    return r.text(found[0], found[1]), found[1]


def _notes(r: _Reader, res: dict, path: str) -> list[str]:
    notes = []
    for i, note in enumerate(r.array(res.get("note"), f"{path}.note")):
        note = r.object(note, f"{path}.note[{i}]") or {}
        text = r.text(note.get("text"), f"{path}.note[{i}].text", required=True)
        if text:
            notes.append(text)
    return notes


def _item(r: _Reader, res: dict, path: str) -> dict:
    """The one medicine line a MedicationRequest gives."""
    if "medicationReference" in res:
        r.add("not-supported", "medicationReference is not resolved by the cell; name the "
              "medicine in medicationCodeableConcept", f"{path}.medication")
        medicine = ""
    elif "medicationCodeableConcept" not in res:
        r.add("required", "the medication is missing (medicationCodeableConcept)",
              f"{path}.medication")
        medicine = ""
    else:
        medicine = _medicine(r, res["medicationCodeableConcept"],
                             f"{path}.medicationCodeableConcept")

    amount, unit, note = None, "", ""
    dosages = r.array(res.get("dosageInstruction"), f"{path}.dosageInstruction", required=True)
    if len(dosages) > 1:
        r.add("not-supported", "more than one dosage instruction; the cell weighs one amount "
              "per medicine", f"{path}.dosageInstruction[1]")
    dosage = r.object(dosages[0], f"{path}.dosageInstruction[0]") if dosages else None
    if dosage is not None:
        where = f"{path}.dosageInstruction[0]"
        r.known_elements(dosage, DOSAGE_ELEMENTS, where, "Dosage")
        note = r.text(dosage.get("text"), f"{where}.text")
        rates = r.array(dosage.get("doseAndRate"), f"{where}.doseAndRate", required=True)
        if len(rates) > 1:
            r.add("not-supported", "more than one dose; the cell weighs one amount per medicine",
                  f"{where}.doseAndRate[1]")
        rate = r.object(rates[0], f"{where}.doseAndRate[0]") if rates else None
        if rate is not None:
            r.known_elements(rate, DOSE_AND_RATE_ELEMENTS, f"{where}.doseAndRate[0]", "Dosage.doseAndRate")
            amount, unit = _dose(r, rate, f"{where}.doseAndRate[0]")
    return {"medicine": medicine, "amount": amount, "unit": unit, "note": note}


def _medicine(r: _Reader, concept: Any, path: str) -> str:
    concept = r.object(concept, path, required=True)
    if concept is None:
        return ""
    r.known_elements(concept, CODEABLE_CONCEPT_ELEMENTS, path, "CodeableConcept")
    codings = [c for c in r.array(concept.get("coding"), f"{path}.coding") if isinstance(c, dict)]
    for i, coding in enumerate(codings):
        r.known_elements(coding, CODING_ELEMENTS, f"{path}.coding[{i}]", "Coding")
    ours = [c.get("code") for c in codings if c.get("system") == FORMULARY_SYSTEM]
    if len({c for c in ours if isinstance(c, str)}) > 1:
        # The codings of one concept must mean one thing: which was meant is not ours to choose.
        r.add("value", "the codings name different medicines of the formulary: "
              + ", ".join(dict.fromkeys(_short(c) for c in ours)), f"{path}.coding")
    elif r.lookup is not None:
        _names_agree(r, ours, concept.get("text"), codings, path)
    candidates = [*ours, concept.get("text"), *(c.get("display") for c in codings),
                  *(c.get("code") for c in codings)]
    name = next((c for c in candidates if isinstance(c, str) and c.strip()), "")
    if not name:
        r.add("required", "the medication names no medicine (text, coding.display or "
              "coding.code)", path)
    return name


def _names_agree(r: _Reader, ours: list, text: Any, codings: list[dict], path: str) -> None:
    """A code of the formulary beside a text or display that names another of its medicines is
    a wrong drug in the making: the HIS showed the prescriber one medicine and sends the cell
    another. Which was meant is not the cell's to choose. A name the formulary does not know
    (a free text such as "Dang Gui, wine-fried") contradicts nothing."""
    named: dict[str, str] = {}  # medicine code -> the first element that names it
    written = [*((f"code {_short(c)}", c) for c in ours), (f"text {_short(text)}", text),
               *((f"display {_short(c.get('display'))}", c.get("display")) for c in codings)]
    for where, name in written:
        code = r.lookup(name) if isinstance(name, str) and name.strip() else None
        if code is not None:
            named.setdefault(code, where)
    if len(named) > 1:
        r.add("value", "the medication names different medicines of the formulary: "
              + "; ".join(f"its {where} means {code}" for code, where in named.items()), path)


def _dose(r: _Reader, rate: dict, path: str) -> tuple[float | None, str]:
    if "doseRange" in rate:
        r.add("not-supported", "a dose range is not an amount the cell can weigh; give "
              "doseQuantity", f"{path}.doseRange")
        return None, ""
    quantity = r.object(rate.get("doseQuantity"), f"{path}.doseQuantity", required=True)
    if quantity is None:
        return None, ""
    path = f"{path}.doseQuantity"
    r.known_elements(quantity, QUANTITY_ELEMENTS, path, "Quantity")
    if "comparator" in quantity:
        r.add("value", f"a dose with comparator {_short(quantity['comparator'])} is not an "
              "exact amount", f"{path}.comparator")
    value = quantity.get("value")
    amount = None
    if value is None:
        r.add("required", f"{path}.value is required", f"{path}.value")
    elif isinstance(value, bool) or not isinstance(value, (int, float)):
        r.add("value", f"{path}.value must be a number, not {_short(value)}", f"{path}.value")
    else:
        try:
            amount = float(value)
        except OverflowError:
            amount = math.inf
        if not math.isfinite(amount):
            r.add("value", f"{path}.value {_short(value)[:20]} is too large", f"{path}.value")
            amount = None
    code = r.text(quantity.get("code"), f"{path}.code")
    unit = r.text(quantity.get("unit"), f"{path}.unit")
    ucum = bool(code) and quantity.get("system") == UCUM
    if ucum and code not in UCUM_MASS:
        r.add("value", f"{path}.code {_short(code)} is no UCUM mass unit the cell weighs in "
              f"({', '.join(UCUM_MASS)}; UCUM codes are case-sensitive)", f"{path}.code")
    chosen = code if ucum else (unit or code)
    if not chosen:
        r.add("required", "the dose has no unit (unit, or a UCUM code such as g)", f"{path}.unit")
    return amount, chosen


def _request(r: _Reader, res: Any, path: str) -> tuple[dict, dict] | None:
    res = r.object(res, path, required=True)
    if res is None:
        return None
    if res.get("resourceType") != "MedicationRequest":
        r.add("invalid", f"{path} is a {_short(res.get('resourceType'))}, not a "
              "MedicationRequest", path)
        return None
    r.known_elements(res, MEDICATION_REQUEST_ELEMENTS, path, "MedicationRequest")
    r.modifier_extensions(res, path)
    return _header(r, res, path), _item(r, res, path)


def to_prescription(resource: Any, lookup: Callable[[str], str | None] | None = None) -> dict:
    """The Prescription mapping of a MedicationRequest or a Bundle of them; raises
    InvalidResource. With `lookup` (a name -> formulary code, None when unknown), a medication
    whose code, text and displays name different medicines of the formulary is refused."""
    kind = resource.get("resourceType") if isinstance(resource, dict) else None
    if kind not in ("MedicationRequest", "Bundle"):
        _fail("invalid", f"expected a MedicationRequest or a Bundle of them, not "
              f"{_short(kind) if kind is not None else _json_type(resource)}",
              kind[:40] if isinstance(kind, str) else None, structural=True)
    r = _Reader(lookup)
    if kind == "MedicationRequest":
        paths, requests = ["MedicationRequest"], [resource]
    else:
        paths, requests = _bundle_entries(r, resource)
    read = [_request(r, res, path) for res, path in zip(requests, paths)]
    if r.issues or not read:
        raise InvalidResource(operation_outcome(r.issues))
    headers, items = [h for h, _ in read], [i for _, i in read]
    rx_id = _prescription_id(r, headers, paths)
    first = {name: value for name, (value, _) in headers[0]["shared"].items()}
    for name, value in first.items():
        other = next((h["shared"][name] for h in headers[1:] if h["shared"][name][0] != value),
                     None)
        if other is not None:
            r.add("business-rule", f"{name} {_short(other[0])} differs from {_short(value)} of "
                  f"{paths[0]}: one Bundle is one prescription", other[1])
    if r.issues:
        raise InvalidResource(operation_outcome(r.issues))
    notes = list(dict.fromkeys(n for h in headers for n in h["notes"]))
    return {"id": rx_id, "prescriber": first["prescriber"], "source": "fhir",
            "patient": first["patient"], "formula": first["formula"], "kind": first["kind"],
            "items": items, "doses": first["doses"], "notes": "\n".join(notes),
            "overrides": [], "signer": "", "signature": ""}


def _bundle_entries(r: _Reader, bundle: dict) -> tuple[list[str], list[Any]]:
    r.known_elements(bundle, BUNDLE_ELEMENTS, "Bundle", "Bundle")
    kind = r.text(bundle.get("type"), "Bundle.type", required=True)
    if kind and kind not in BUNDLE_TYPES:
        r.add("value", f"a {kind!r} Bundle is not an order; send a "
              f"{', '.join(BUNDLE_TYPES)} Bundle", "Bundle.type")
    paths, requests = [], []
    for i, entry in enumerate(r.array(bundle.get("entry"), "Bundle.entry", required=True)):
        if entry is None:
            r.add("structure", f"Bundle.entry[{i}] is null; an entry is an object with a resource",
                  f"Bundle.entry[{i}]")
            continue
        entry = r.object(entry, f"Bundle.entry[{i}]")
        if entry is None:
            continue
        r.known_elements(entry, BUNDLE_ENTRY_ELEMENTS, f"Bundle.entry[{i}]", "Bundle entry")
        r.modifier_extensions({k: v for k, v in entry.items() if k != "resource"},
                              f"Bundle.entry[{i}]")
        paths.append(f"Bundle.entry[{i}].resource")
        requests.append(entry.get("resource"))
    return paths, requests


def _prescription_id(r: _Reader, headers: list[dict], paths: list[str]) -> str:
    if len(headers) == 1:
        rx_id = headers[0]["group_id"] or headers[0]["own_id"]
        if not rx_id:
            r.add("required", "the request has no id: give groupIdentifier or identifier",
                  f"{paths[0]}.identifier")
        return rx_id
    for header, path in zip(headers, paths):
        if not header["group_id"]:
            r.add("required", "every MedicationRequest of a Bundle needs the prescription's "
                  "groupIdentifier", f"{path}.groupIdentifier")
        elif header["group_id"] != headers[0]["group_id"]:
            r.add("business-rule", f"groupIdentifier {header['group_id']!r} differs from "
                  f"{headers[0]['group_id']!r}: one Bundle is one prescription",
                  f"{path}.groupIdentifier")
    return headers[0]["group_id"]
