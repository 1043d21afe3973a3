"""Clinical safety rules checked before any motion: dose limits, toxic medicines and the
classical incompatibilities (十八反, 十九畏).

A rule a pharmacist may take responsibility for is lifted by an override in the prescription,
"RULE_ID:pharmacist:reason". Hard maxima cannot be overridden: the cell never dispenses above
them.
"""
import dataclasses

from master_node.formulary import TOXICITY, TOXICITY_ENGLISH, Formulary, Medicine, Policy

# Machine codes of the rejections (PrescriptionStatus.code).
MALFORMED = "MALFORMED"
DUPLICATE_PRESCRIPTION = "DUPLICATE_PRESCRIPTION"
UNKNOWN_MEDICINE = "UNKNOWN_MEDICINE"
UNKNOWN_UNIT = "UNKNOWN_UNIT"
BAD_AMOUNT = "BAD_AMOUNT"
ABSURD_AMOUNT = "ABSURD_AMOUNT"
DUPLICATE_ITEM = "DUPLICATE_ITEM"
NOT_AVAILABLE = "NOT_AVAILABLE"
INSUFFICIENT_STOCK = "INSUFFICIENT_STOCK"
TOO_MANY_PACKETS = "TOO_MANY_PACKETS"
EXPIRED = "EXPIRED"
ABOVE_HARD_MAX = "ABOVE_HARD_MAX"
DOSE_TOTAL_TOO_LARGE = "DOSE_TOTAL_TOO_LARGE"
ORDER_TOTAL_TOO_LARGE = "ORDER_TOTAL_TOO_LARGE"
TOXIC_MAJOR = "TOXIC_MAJOR"
TOXIC_COMBINATION = "TOXIC_COMBINATION"
RULE_18_FAN = "RULE_18_FAN"
RULE_19_WEI = "RULE_19_WEI"

_FAMILY_CODE = {"十八反": RULE_18_FAN, "十九畏": RULE_19_WEI}
UNIT_WORD = {"granules": "dose", "raw_herbs": "packet"}


@dataclasses.dataclass(frozen=True)
class Problem:
    """Why a prescription cannot be dispensed as written."""

    code: str
    reason: str  # a sentence a person can act on
    item: str = ""  # the item as written, when the problem is about one
    rule: str = ""  # the rule id, when an override could lift it


@dataclasses.dataclass(frozen=True)
class Override:
    rule_id: str
    pharmacist: str
    reason: str


def parse_override(text: str) -> Override:
    """'RULE_ID:pharmacist:reason' (the reason may contain ':'); raises ValueError."""
    parts = [p.strip() for p in text.split(":", 2)]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"override {text!r} is not 'RULE_ID:pharmacist:reason'")
    return Override(*parts)


@dataclasses.dataclass(frozen=True)
class Line:
    """One resolved prescription item."""

    index: int  # 0-based position in the prescription
    written: str  # the medicine as the prescriber wrote it
    medicine: Medicine
    grams_per_dose: float

    def describe(self) -> str:
        """People count from 1: 'item 3 "Szechwan Chinaberry" (川楝子 Szechwan Chinaberry)'."""
        return f'item {self.index + 1} "{self.written[:60]}" ({self.medicine.label})'


@dataclasses.dataclass
class Findings:
    problems: list[Problem]
    warnings: list[str]
    overrides_used: list[Override]


def per_dose_limits(med: Medicine, kind: str, policy: Policy) -> tuple[float, float]:
    """(usual maximum, hard maximum) in grams per dose (granules) or per packet (raw herbs).

    The Pharmacopoeia's range is a day's raw herb, i.e. one decoction packet. Granules are
    concentrated and taken several times a day, so their limits are divided by the
    concentration ratio and the doses per day (policy.yaml)."""
    multiple = policy.toxic_multiple if med.toxicity_rank > 0 else policy.other_multiple
    usual = med.dose_max_g
    if kind == "granules":
        ratio = med.granule_ratio or policy.granule_ratio_default
        usual = usual / ratio / policy.granule_doses_per_day
    return usual, usual * multiple


def check(lines: list[Line], kind: str, doses: int, overrides: list[Override],
          formulary: Formulary) -> Findings:
    policy = formulary.policy
    findings = Findings([], [], [])
    by_rule = {o.rule_id: o for o in overrides}
    used: dict[str, Override] = {}

    def overridable(rule_id: str, problem: Problem, what: str) -> None:
        override = by_rule.get(rule_id)
        if override is None:
            findings.problems.append(problem)
            return
        used[rule_id] = override
        findings.warnings.append(f"{what}: accepted on override by pharmacist "
                                 f"{override.pharmacist} ({override.reason})")

    for rule in formulary.rules():
        codes_a, codes_b = formulary.rule_codes(rule.a), formulary.rule_codes(rule.b)
        for la in (x for x in lines if x.medicine.code in codes_a):
            for lb in (x for x in lines if x.medicine.code in codes_b and x is not la):
                what = (f"{rule.family} rule {rule.id} ({rule.title}): {la.describe()} and "
                        f"{lb.describe()}")
                reason = (f"{what} must not be dispensed together; a pharmacist may override "
                          f"with '{rule.id}:<pharmacist>:<reason>' (source: {rule.source})")
                overridable(rule.id, Problem(_FAMILY_CODE[rule.family], reason,
                                             la.written, rule.id), what)
    _toxic_rules(lines, policy, overridable, findings)
    _dose_limits(lines, kind, doses, policy, findings)
    for override in overrides:
        if override.rule_id not in used:
            findings.warnings.append(f"override {override.rule_id} by {override.pharmacist} "
                                     "matches no rule this prescription triggers")
    findings.overrides_used = list(used.values())
    return findings


def _dose_limits(lines, kind, doses, policy, findings) -> None:
    per = UNIT_WORD[kind]
    for line in lines:
        usual, hard = per_dose_limits(line.medicine, kind, policy)
        basis = (f"ChP upper bound {line.medicine.dose_max_g:g} g/day raw herb"
                 + (" for this toxic medicine" if line.medicine.toxicity_rank > 0 else
                    f" x {policy.other_multiple:g}")
                 + (f", as granules / ratio / {policy.granule_doses_per_day} doses a day"
                    if kind == "granules" else ""))
        if line.grams_per_dose > hard + 1e-9:
            findings.problems.append(Problem(
                ABOVE_HARD_MAX,
                f"{line.describe()}: {line.grams_per_dose:.3g} g per {per} is above the cell's "
                f"hard maximum of {hard:.3g} g ({basis}); correct the amount or unit",
                line.written))
        elif line.grams_per_dose > usual + 1e-9:
            findings.warnings.append(
                f"{line.describe()}: {line.grams_per_dose:.3g} g per {per} is above the usual "
                f"{usual:.3g} g ({line.medicine.dose_source})")
    per_dose = sum(line.grams_per_dose for line in lines)
    if per_dose > policy.max_dose_total_g[kind] + 1e-9:
        findings.problems.append(Problem(
            DOSE_TOTAL_TOO_LARGE,
            f"one {per} would weigh {per_dose:.4g} g, above the cell's limit of "
            f"{policy.max_dose_total_g[kind]:g} g per {per}; check amounts and units"))
    order = per_dose * doses
    if order > policy.max_order_total_g[kind] + 1e-9:
        findings.problems.append(Problem(
            ORDER_TOTAL_TOO_LARGE,
            f"the whole order ({doses} x {per_dose:.4g} g) would weigh {order:.5g} g, above the "
            f"cell's limit of {policy.max_order_total_g[kind]:g} g; split the order or check "
            "the number of doses"))


def _toxic_rules(lines, policy, overridable, findings) -> None:
    major = TOXICITY.index(policy.override_level)
    combining = TOXICITY.index(policy.combination_level)
    for line in lines:
        med = line.medicine
        if med.toxicity_rank >= major:
            what = f"{line.describe()} is {med.toxicity} ({TOXICITY_ENGLISH[med.toxicity]})"
            overridable(TOXIC_MAJOR, Problem(
                TOXIC_MAJOR, f"{what}; the cell dispenses it only on a pharmacist's override "
                f"'{TOXIC_MAJOR}:<pharmacist>:<reason>'", line.written, TOXIC_MAJOR), what)
        elif med.toxicity_rank > 0:
            findings.warnings.append(f"{line.describe()} is {med.toxicity} "
                                     f"({TOXICITY_ENGLISH[med.toxicity]}); dose capped at the "
                                     "Pharmacopoeia's upper bound")
    toxic = [line for line in lines if line.medicine.toxicity_rank >= combining]
    if len(toxic) >= 2:
        names = ", ".join(line.describe() for line in toxic)
        what = f"{len(toxic)} toxic medicines in one prescription: {names}"
        overridable(TOXIC_COMBINATION, Problem(
            TOXIC_COMBINATION, f"{what}; the cell dispenses this combination only on a "
            f"pharmacist's override '{TOXIC_COMBINATION}:<pharmacist>:<reason>'",
            toxic[0].written, TOXIC_COMBINATION), what)
