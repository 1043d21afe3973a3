"""Bad input at the master's intake: strategies for malformed, extreme and hostile
prescriptions and operator refills, and the judge of each answer.

The intake is the master's order book as the node builds it, over fake devices whose
send_goal only records. Every answer is judged: the dispatcher must not raise; a rejection
carries a code and a reason that names the problem; nothing is sent to a device for it; an
accepted order never holds an item above its hard maximum. The fuzz tests assert that no
answer has a problem; bench.reliability counts them.
"""
import base64
import dataclasses
import datetime
import hashlib
import math

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dispense_common import signing
from dispense_common.ledger import Ledger
from dispense_common.units import UnknownUnit, accepted_units, to_grams
from master_node import safety
from master_node.dispatcher import ACCEPTED, REJECTED, Dispatcher, StatusUpdate
from master_node.formulary import Formulary, FormularyError
from master_node.planning import SPOON_CAPACITY_G
from master_node.safety import per_dose_limits

# Valid orders the mutations start from. Yi Guan Jian: herb paper Table 2 (mace per packet),
# and as granules about a fifth of the raw herb per dose (as the demo dispenses it).
YI_GUAN_JIAN_GRANULES = [("Dwarf Lilyturf Tuber", 0.6), ("Radix Glehniae", 0.6), ("Barbary Wolfberry", 0.8),
                         ("Chinese Angelica", 0.6), ("Dried Rehmannia Root", 1.4), ("Szechwan Chinaberry", 0.3)]
YI_GUAN_JIAN_MACE = [("Dwarf Lilyturf Tuber", 3.0), ("Radix Glehniae", 3.0), ("Barbary Wolfberry", 4.0),
                     ("Chinese Angelica", 3.0), ("Dried Rehmannia Root", 7.0), ("Szechwan Chinaberry", 1.5)]
BASES = [
    {"kind": "granules", "doses": 9, "prescriber": "Dr Lin",
     "items": [{"medicine": m, "amount": g, "unit": "g"} for m, g in YI_GUAN_JIAN_GRANULES]},
    {"kind": "raw_herbs", "doses": 5, "prescriber": "Dr Lin",
     "items": [{"medicine": m, "amount": a, "unit": "mace"} for m, a in YI_GUAN_JIAN_MACE]},
    {"kind": "granules", "doses": 1, "items": [{"medicine": "當歸", "amount": 0.5, "unit": "g"}]},
]
ITEM_CODES = {safety.UNKNOWN_MEDICINE, safety.UNKNOWN_UNIT, safety.BAD_AMOUNT, safety.ABSURD_AMOUNT,
              safety.DUPLICATE_ITEM, safety.NOT_AVAILABLE, safety.INSUFFICIENT_STOCK, safety.ABOVE_HARD_MAX}
AUTH_CODES = {signing.UNSIGNED, signing.UNKNOWN_SIGNER, signing.BAD_SIGNATURE, signing.REPLAYED,
              signing.MALFORMED_SIGNATURE}
TRUSTED = "fuzz-prescriber"

# -- values ---------------------------------------------------------------------------------
texts = st.text(max_size=40) | st.sampled_from(
    ["", " ", "\x00", "\ud800", "R\u200bX", "\u202eXR", "🙂" * 50, "Ⅻ", "ＲＸ", "a/b", "x" * 5000])


def _enormous() -> int:
    return 10**5000


# An integer beyond any float, and beyond what repr() prints: built, so that no strategy's
# own repr has to print it.
ENORMOUS = st.builds(_enormous)
numbers = (st.floats(allow_nan=True, allow_infinity=True) | st.integers(-10**6, 10**6)
           | st.sampled_from([0, -0.0, 5e-324, 1e308, 2**64]) | ENORMOUS)
json_like = st.recursive(st.none() | st.booleans() | numbers | texts,
                         lambda inner: st.lists(inner, max_size=3) | st.dictionaries(texts, inner, max_size=3),
                         max_leaves=12)
_neither = (st.none() | st.binary(max_size=6) | st.lists(st.integers(), max_size=2)
            | st.dictionaries(texts, texts, max_size=2))
not_text = _neither | st.booleans() | numbers
not_number = _neither | st.booleans() | texts

# Any field may be missing or hold anything.
hostile = json_like | st.fixed_dictionaries({}, optional={
    "id": json_like, "kind": json_like, "doses": json_like, "overrides": json_like, "notes": json_like,
    "items": json_like | st.lists(st.dictionaries(st.sampled_from(["medicine", "amount", "unit", "note"]),
                                                  json_like, max_size=4), max_size=3)})


_FORMULARY = Formulary(":memory:")  # reference data only: names, aliases
KNOWN_NAMES = [n for m in _FORMULARY.medicines() for n in (m.code, m.english, m.zh_hant, m.pinyin)]


def _unknown_unit(unit) -> bool:
    try:
        to_grams(1.0, unit)
    except UnknownUnit:
        return True
    return False


def _bad_override(text: str) -> bool:
    try:
        safety.parse_override(text)
    except ValueError:
        return True
    return False


# Right types, hostile values: they reach the item checks.
shaped = st.fixed_dictionaries({
    "id": st.from_regex(r"RX-[0-9]{1,6}", fullmatch=True) | texts,
    "kind": st.sampled_from(["granules", "raw_herbs"]) | texts,
    "doses": st.integers(0, 2**32 - 1) | st.sampled_from([0, 1, 9, 60, 61]),
    "items": st.lists(st.fixed_dictionaries({
        "medicine": st.sampled_from(KNOWN_NAMES) | texts,
        "amount": numbers,
        "unit": st.sampled_from(accepted_units()) | texts,
        "note": texts}), max_size=6),
    "overrides": st.lists(texts, max_size=2)})




def _stocked(kind: str) -> list[str]:
    return sorted({c.medicine_code for c in _FORMULARY.containers(form=kind)})


# Valid in form, any amount up to far above the hard maxima: many are accepted, and an
# accepted one must respect every limit.
plausible = st.sampled_from(["granules", "raw_herbs"]).flatmap(lambda kind: st.fixed_dictionaries({
    "id": st.just("RX-P"), "kind": st.just(kind), "doses": st.integers(0, 12),
    "items": st.lists(st.fixed_dictionaries({
        "medicine": st.sampled_from(_stocked(kind)),
        "amount": st.floats(0.01, 8.0) if kind == "granules" else st.floats(0.5, 80.0),
        "unit": st.just("g")}), min_size=1, max_size=6, unique_by=lambda i: i["medicine"]),
    "overrides": st.lists(st.sampled_from(["TOXIC_MAJOR:pharmacist:checked", "TOXIC_COMBINATION:p:ok",
                                           "18FAN-LICORICE:p:r"]), max_size=2)}))


# -- mutations of a valid order: each names what it broke and what the rejection must name ---
@dataclasses.dataclass(frozen=True)
class Mutation:
    what: str
    codes: frozenset  # the rejection's code must be one of these
    named: str  # ... and its reason must contain this


def _item(order, k, **changes):
    order["items"][k] = {**order["items"][k], **changes}


def _mutate(draw, order: dict) -> Mutation:
    k = draw(st.integers(0, len(order["items"]) - 1))
    label = f"item {k + 1}"
    kind = draw(st.sampled_from(["amount", "huge amount", "unit", "medicine", "duplicate", "item field",
                                 "id", "kind", "doses", "items", "override"]))
    if kind == "amount":
        _item(order, k, amount=draw(st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, -0.0, 1e-9])))
        return Mutation(kind, frozenset({safety.BAD_AMOUNT, safety.ABSURD_AMOUNT}), label)
    if kind == "huge amount":
        _item(order, k, amount=draw(st.floats(1e4, 1e308) | ENORMOUS))
        # Beyond a float once converted to grams (mace: x 3.75) it is no positive number.
        return Mutation(kind, frozenset({safety.ABSURD_AMOUNT, safety.BAD_AMOUNT, safety.MALFORMED}), label)
    if kind == "unit":
        _item(order, k, unit=draw(texts.filter(_unknown_unit)))
        return Mutation(kind, frozenset({safety.UNKNOWN_UNIT, safety.MALFORMED}), label)
    if kind == "medicine":
        name = draw((st.sampled_from(["Unicorn Horn", "", "x" * 5000, "\u200b", "🙂", "當歸當歸"]) | texts)
                    .filter(lambda n: _FORMULARY.lookup(n) is None))
        _item(order, k, medicine=name)
        return Mutation(kind, frozenset({safety.UNKNOWN_MEDICINE, safety.MALFORMED}), label)
    if kind == "duplicate":
        other = (k + 1) % len(order["items"])
        if other == k:
            order["items"].append(dict(order["items"][k]))
            other = 1
        _item(order, other, medicine=order["items"][k]["medicine"])
        return Mutation(kind, frozenset({safety.DUPLICATE_ITEM}), "same medicine")
    if kind == "item field":
        field = draw(st.sampled_from(["medicine", "amount", "unit"]))
        if draw(st.booleans()):
            del order["items"][k][field]
        else:
            _item(order, k, **{field: draw(not_number if field == "amount" else not_text)})
        return Mutation(kind, frozenset({safety.MALFORMED}), label)
    if kind == "id":
        order["id"] = draw(st.sampled_from(["", " RX", "RX/1", "RX\x00", "R" * 129]) | not_text)
        return Mutation(kind, frozenset({safety.MALFORMED}), "id")
    if kind == "kind":
        order["kind"] = draw(texts.filter(lambda t: t not in ("granules", "raw_herbs")) | not_text)
        return Mutation(kind, frozenset({safety.MALFORMED}), "kind")
    if kind == "doses":
        order["doses"] = draw(st.sampled_from([-1, 61, 2**32 - 1, 2.5, "9"]) | ENORMOUS | not_number)
        return Mutation(kind, frozenset({safety.MALFORMED}), "doses")
    if kind == "items":
        order["items"] = draw(st.sampled_from([[], "items", None, {"medicine": "當歸"}, (order["items"] * 41)[:41]]))
        return Mutation(kind, frozenset({safety.MALFORMED}), "item")
    bad = st.sampled_from(["TOXIC_MAJOR", "a:b", "::", "RULE::why"]) | texts.filter(_bad_override)
    order["overrides"] = [draw(bad)]
    return Mutation(kind, frozenset({safety.MALFORMED}), "override")


@st.composite
def mutated(draw) -> tuple[dict, Mutation]:
    """A valid order with one defect, and what its rejection must say."""
    base = draw(st.sampled_from(BASES))
    order = {**base, "id": f"RX-M{draw(st.integers(0, 10**9))}", "items": [dict(i) for i in base["items"]]}
    return order, _mutate(draw, order)


# -- signatures -----------------------------------------------------------------------------
def _key(name: str) -> Ed25519PrivateKey:
    """A fixed key per name, so that every run signs the same bytes."""
    return Ed25519PrivateKey.from_private_bytes(hashlib.sha256(name.encode()).digest())


SIGNER_KEY = _key(TRUSTED)
OTHER_KEY = _key("other-prescriber")  # trusted too, under its own name
TRUSTED_KEYS = {TRUSTED: SIGNER_KEY.public_key(), "other-prescriber": OTHER_KEY.public_key()}


@st.composite
def forged(draw) -> dict:
    """A signed order altered after signing, or signed wrongly: it must not verify."""
    base = draw(st.sampled_from(BASES))
    order = signing.signed({**base, "id": f"RX-S{draw(st.integers(0, 10**9))}"}, SIGNER_KEY, TRUSTED)
    raw = base64.b64decode(order["signature"])
    how = draw(st.sampled_from(["amount", "medicine", "doses", "signer", "unknown signer", "flip", "short",
                                "not base64", "unsigned", "wrong key", "wrong type"]))
    if how == "amount":
        first = order["items"][0]
        order["items"] = [dict(first, amount=first["amount"] * (1 + 1e-12))] + order["items"][1:]
    elif how == "medicine":
        order["items"] = [dict(order["items"][0], medicine="Radix Aconiti")] + order["items"][1:]
    elif how == "doses":
        order["doses"] += 1
    elif how == "signer":
        order["signer"] = "other-prescriber"
    elif how == "unknown signer":
        order["signer"] = draw(texts.filter(lambda s: s not in TRUSTED_KEYS))
    elif how == "flip":
        i = draw(st.integers(0, len(raw) - 1))
        order["signature"] = base64.b64encode(raw[:i] + bytes([raw[i] ^ 0x40]) + raw[i + 1:]).decode()
    elif how == "short":
        order["signature"] = base64.b64encode(raw[:draw(st.integers(1, 63))]).decode()
    elif how == "not base64":
        order["signature"] = draw(st.sampled_from(["!!!!", "é" * 88, "YWJj\n", order["signature"][:-2] + "*="]))
    elif how == "unsigned":
        order["signature"] = ""
    elif how == "wrong key":
        order["signature"] = signing.sign(order, OTHER_KEY, TRUSTED)
    else:
        order["signature"] = draw(not_text)
    return order


def authenticator(verifier: signing.Verifier):
    """What master_node.node does when require_signatures is on."""
    def authenticate(msg):
        try:
            verifier.verify(msg)
        except signing.AuthError as exc:
            return StatusUpdate(getattr(msg, "id", ""), REJECTED, exc.code, f"authentication failed: {exc.reason}")
        return None
    return authenticate


# -- the intake and the judge ---------------------------------------------------------------
# What can be wrong with an answer; each problem is "<KIND>: <detail>".
RAISED, SENT, UNCLEAR, UNNAMED, WRONG_CODE, ACCEPTED_INVALID, HARD_MAX = (
    "RAISED", "SENT_ON_REJECTION", "UNCLEAR", "UNNAMED", "WRONG_CODE", "ACCEPTED_INVALID", "ABOVE_HARD_MAX")


class Intake:
    """The master's order book over fake devices, on an in-memory ledger. `answer` submits
    one prescription and returns the problems with the answer (none if it is right)."""

    def __init__(self, formulary: Formulary, signed: bool = False):
        self.formulary = formulary
        self.ledger = Ledger(":memory:")
        self.sent: list = []
        self.accepted = self.rejected = 0
        auth = authenticator(signing.Verifier(TRUSTED_KEYS, seen=self.ledger.holds)) if signed else None
        self.dispatcher = Dispatcher(formulary, self.ledger, lambda update: None, lambda record: None,
                                     self.sent.append, authenticate=auth)

    def close(self) -> None:
        self.ledger.close()

    def answer(self, raw, must_reject: bool = False, mutation: Mutation | None = None,
               codes=None) -> list[str]:
        """A `mutation` or `codes` say that it must be rejected, and how."""
        before = len(self.sent)
        try:
            update = self.dispatcher.submit(raw)
        except Exception as exc:  # judged, not raised: the caller counts or asserts
            return [f"{RAISED}: {type(exc).__name__}: {exc}"[:300]]
        sent = self.sent[before:]
        if update.state == REJECTED:
            self.rejected += 1
            return _judge_rejection(update, sent, mutation, codes)
        self.accepted += 1
        if update.state != ACCEPTED:
            return [f"{UNCLEAR}: answered with state {update.state}"]
        if must_reject or mutation is not None or codes is not None:
            return [f"{ACCEPTED_INVALID}: {mutation.what if mutation else 'invalid'} order {raw!r}"[:300]]
        return self._judge_acceptance(update)

    def _judge_acceptance(self, update: StatusUpdate) -> list[str]:
        """Every dose the accepted order plans must be weighable and within the hard maxima."""
        pid = update.prescription_id
        goals = self.ledger.unresolved(pid) + self.ledger.pending(pid)
        if not goals:
            return [f"{UNCLEAR}: accepted, but no dose planned"]
        problems = []
        policy = self.formulary.policy
        doses = max(1, self.ledger.prescription(pid)["received"]["doses"])
        kind = goals[0]["kind"]
        grams: dict[str, float] = {}
        for goal in goals:
            target = goal["target_g"]
            grams[goal["medicine_code"]] = grams.get(goal["medicine_code"], 0.0) + target
            spoon = SPOON_CAPACITY_G if kind == "granules" else math.inf  # herbs go by the claw
            if not (math.isfinite(target) and 0 < target <= spoon + 1e-9):
                problems.append(f"{HARD_MAX}: goal {goal['dose_id']} of {target!r} g")
        for code, total in grams.items():
            hard = per_dose_limits(self.formulary.medicine(code), kind, policy)[1]
            if total / doses > hard + 1e-9:
                problems.append(f"{HARD_MAX}: {code} at {total / doses:.4g} g per dose, above {hard:.4g} g")
        if sum(grams.values()) > policy.max_order_total_g[kind] + 1e-6:
            problems.append(f"{HARD_MAX}: an order of {sum(grams.values()):.5g} g")
        return problems


def _judge_rejection(update: StatusUpdate, sent: list, mutation: Mutation | None, codes) -> list[str]:
    problems = []
    if sent:
        problems.append(f"{SENT}: {len(sent)} goal(s) for {update.prescription_id!r}"[:300])
    if not update.code or len(update.reason) < 20:
        problems.append(f"{UNCLEAR}: code {update.code!r}, reason {update.reason!r}"[:300])
    if update.code in ITEM_CODES and not update.item:
        problems.append(f"{UNNAMED}: {update.code} names no item")
    if mutation is not None:
        if update.code not in mutation.codes:
            problems.append(f"{WRONG_CODE}: {mutation.what}: {update.code}, expected one of "
                            f"{sorted(mutation.codes)}: {update.reason[:200]!r}")
        if mutation.named not in update.reason:
            problems.append(f"{UNNAMED}: {mutation.what}: the reason does not name {mutation.named!r}: "
                            f"{update.reason[:200]!r}")
    if codes is not None and update.code not in codes:
        problems.append(f"{WRONG_CODE}: {update.code}, expected one of {sorted(codes)}")
    return problems


# -- operator refills -----------------------------------------------------------------------
# shelf_1/slot_1 has room (see campaign), the others are full; drawer_0 does not exist.
_grams = (st.floats(allow_nan=True, allow_infinity=True) | st.floats(0.1, 50.0)
          | st.sampled_from([0.0, -0.0, -5.0, 10.0, 1e308]))
refills = st.fixed_dictionaries({
    "container": st.sampled_from(["shelf_1/slot_1", "shelf_2/slot_5", "drawer_1", "drawer_0"]) | texts,
    "grams": _grams, "lot": st.sampled_from(["LOT-7", "", " "]) | texts,
    "operator": st.sampled_from(["op-1", ""]) | texts,
    "medicine_code": st.none() | st.sampled_from(["DANGGUI", "GOUQIZI", "UNICORN"]) | texts,
    "expires": st.sampled_from(["2099-12-31", "2001-01-01", "31/12/2099", ""]) | texts, "emptied": st.booleans(),
}) | st.fixed_dictionaries({  # well formed but for the grams, the medicine and the expiry
    "container": st.just("shelf_1/slot_1"), "grams": _grams, "lot": st.just("LOT-7"),
    "operator": st.just("op-1"), "medicine_code": st.sampled_from([None, "DANGGUI", "GOUQIZI"]),
    "expires": st.sampled_from(["2099-12-31", "2001-01-01"]), "emptied": st.booleans()})


def _unexpired_date(text: str, today: datetime.date) -> bool:
    try:
        return datetime.date.fromisoformat(text.strip()) >= today
    except ValueError:
        return False


def refill_problems(intake: Intake, request: dict) -> list[str]:
    """Refill as the master's ~/refill service does. A refusal must name the container and
    leave the stock as it was; an acceptance must be a valid refill."""
    formulary = intake.formulary
    container = request["container"]
    before = {c.id: c for c in formulary.containers()}.get(container)
    try:
        after = intake.dispatcher.refill(container, request["grams"], request["lot"], request["operator"],
                                         request["expires"], medicine_code=request["medicine_code"],
                                         emptied=request["emptied"])
    except (FormularyError, ValueError, KeyError) as exc:  # what the service turns into a refusal
        intake.rejected += 1
        problems = []
        if container[:40] not in str(exc) and repr(container)[:40] not in str(exc):
            problems.append(f"{UNNAMED}: the refusal does not name the container: {exc}"[:300])
        if before is not None and formulary.stock(container) != before.stock_g:
            problems.append(f"{ACCEPTED_INVALID}: refused, yet the stock of {container} changed")
        return problems
    except Exception as exc:
        return [f"{RAISED}: {type(exc).__name__}: {exc}"[:300]]
    intake.accepted += 1
    grams = request["grams"]
    kept = 0.0 if request["emptied"] else before.stock_g if before is not None else 0.0
    valid = (before is not None and math.isfinite(grams) and grams > 0
             and kept + grams <= before.capacity_g + 1e-9
             and request["medicine_code"] in (None, before.medicine_code)
             and request["lot"].strip() and request["operator"].strip()
             and _unexpired_date(request["expires"], formulary.today()))
    if valid and after.stock_g == kept + grams:
        return []
    return [f"{ACCEPTED_INVALID}: refill {request!r}"[:300]]


# -- campaigns ------------------------------------------------------------------------------
@dataclasses.dataclass
class Tally:
    examples: int = 0
    accepted: int = 0
    rejected: int = 0
    problems: list = dataclasses.field(default_factory=list)

    def count(self, kind: str) -> int:
        return sum(p.startswith(kind + ":") for p in self.problems)


PRESCRIPTION_CAMPAIGNS = ("hostile", "shaped", "plausible", "one defect", "forged signature")
CAMPAIGNS = PRESCRIPTION_CAMPAIGNS + ("refill",)
_JUDGES = {
    "hostile": (hostile, lambda intake, raw: intake.answer(raw, must_reject=True)),
    "shaped": (shaped, lambda intake, raw: intake.answer(raw)),
    "plausible": (plausible, lambda intake, raw: intake.answer(raw)),
    "one defect": (mutated(), lambda intake, case: intake.answer(case[0], mutation=case[1])),
    "forged signature": (forged(), lambda intake, raw: intake.answer(raw, codes=AUTH_CODES)),
    "refill": (refills, refill_problems),
}


def campaign(name: str, examples: int, strict: bool) -> Tally:
    """Run one fuzz campaign of `examples` derandomized hypothesis examples, each on a fresh
    intake (so an id drawn twice is no duplicate) sharing one formulary. strict: the first
    problem fails, and hypothesis shrinks it; else every problem is tallied."""
    formulary = Formulary(":memory:")
    formulary.decrement("shelf_1/slot_1", 400.0, "fuzz: room for refills")
    strategy, judge = _JUDGES[name]
    tally = Tally()

    @settings(max_examples=examples, derandomize=True, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def run(case):
        intake = Intake(formulary, signed=name == "forged signature")
        try:
            problems = judge(intake, case)
        finally:
            intake.close()
        tally.examples += 1
        tally.accepted += intake.accepted
        tally.rejected += intake.rejected
        if strict:
            assert not problems, problems
        tally.problems += problems
    try:
        run()
    finally:
        formulary.close()
    return tally
