"""Hostile and random prescriptions: validation answers every one and never raises."""
import math

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dispense_common.units import accepted_units
from master_node.formulary import Formulary
from master_node.planning import plan
from master_node.safety import per_dose_limits
from master_node.validation import Accepted, Rejected, validate

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])

_FORMULARY = Formulary(":memory:")
NAMES = [n for m in _FORMULARY.medicines() for n in (m.code, m.english, m.zh_hant, m.zh_hans, m.pinyin)]

json_like = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20)

anything = json_like | st.text() | st.binary(max_size=8) | st.just(10**5000)

# Any field may hold any value.
hostile = st.fixed_dictionaries({}, optional={
    "id": anything, "kind": anything, "items": st.lists(st.dictionaries(
        st.sampled_from(["medicine", "amount", "unit", "note"]), anything), max_size=3) | anything,
    "doses": anything, "overrides": anything, "patient": anything, "notes": anything,
})

# Well-formed types, hostile values: reaches the item checks.
shaped = st.fixed_dictionaries({
    "id": st.from_regex(r"RX-[0-9]{1,4}", fullmatch=True) | st.text(max_size=20),
    "kind": st.sampled_from(["granules", "raw_herbs"]),
    "doses": st.integers(0, 12) | st.integers(-3, 100) | st.just(10**5000),
    "items": st.lists(st.fixed_dictionaries({
        "medicine": st.sampled_from(NAMES) | st.text(max_size=80),
        "amount": st.floats(allow_nan=True, allow_infinity=True) | st.integers(-10, 10**6),
        "unit": st.sampled_from(accepted_units()) | st.text(max_size=6),
        "note": st.text(max_size=10),
    }), max_size=6),
    "overrides": st.lists(st.sampled_from(["18FAN-LICORICE:p:r", "TOXIC_COMBINATION:p:r"]),
                          max_size=2) | st.lists(st.text(max_size=12), max_size=2),
})


def _stocked(kind):
    return sorted({c.medicine_code for c in _FORMULARY.containers(form=kind)})


# Close to valid: stocked medicines, usual amounts, so that many are accepted.
plausible = st.sampled_from(["granules", "raw_herbs"]).flatmap(lambda kind: st.fixed_dictionaries({
    "id": st.from_regex(r"RX-[0-9]{1,4}", fullmatch=True),
    "kind": st.just(kind),
    "doses": st.integers(0, 12),
    "items": st.lists(st.fixed_dictionaries({
        "medicine": st.sampled_from(_stocked(kind)),
        "amount": st.floats(0.05, 1.0) if kind == "granules" else st.floats(0.5, 12.0),
        "unit": st.just("g"),
    }), min_size=1, max_size=5, unique_by=lambda i: i["medicine"]),
    "overrides": st.lists(st.sampled_from(["18FAN-LICORICE:p:r", "18FAN-ACONITE:p:r",
                                           "TOXIC_COMBINATION:p:r"]), max_size=2),
}))


def _check_answer(result):
    assert isinstance(result, (Accepted, Rejected))
    if not result.accepted:
        assert result.problems and all(p.code and p.reason for p in result.problems)


@FUZZ
@given(anything)
def test_any_value_is_answered(raw):
    _check_answer(validate(raw, _FORMULARY))


@FUZZ
@given(hostile | shaped)
def test_random_prescriptions_are_answered(raw):
    _check_answer(validate(raw, _FORMULARY, is_known=lambda _id: False))


@FUZZ
@given(plausible)
def test_accepted_prescriptions_respect_every_limit_and_plan_exactly(raw):
    result = validate(raw, _FORMULARY)
    _check_answer(result)
    assume(result.accepted)  # a rejection is checked above; too few acceptances fail the test
    for it in result.items:
        med = _FORMULARY.medicine(it.medicine_code)
        assert it.grams_per_dose <= per_dose_limits(med, result.kind, _FORMULARY.policy)[1] + 1e-9
        assert it.total_g <= it.container.stock_g
    goals = plan(result).goals
    assert math.isclose(sum(g.target_g for g in goals), result.total_g, rel_tol=1e-9)
    assert len({g.dose_id for g in goals}) == len(goals)


@pytest.mark.parametrize("text", ["\ud800", "\x00", "R\u200bX", "🙂" * 200, "Ⅻ", "ＲＸ"])
def test_odd_text_everywhere(text):
    raw = {"id": text, "kind": "granules", "doses": 1, "patient": text,
           "items": [{"medicine": text, "amount": 1.0, "unit": text, "note": text}],
           "overrides": [text]}
    _check_answer(validate(raw, _FORMULARY))
