"""FHIR R4 MedicationRequest -> Prescription: the examples, and every refusal naming its element."""
import copy
import json
import pathlib

import pytest

from dispense_common.units import QIAN_G
from master_node import fhir
from master_node.formulary import Formulary
from master_node.validation import validate
from dispense_tools.his_intake import medicine_codes

EXAMPLES = pathlib.Path(__file__).resolve().parents[3] / "examples" / "fhir"
# Herb paper Table 2 (mace per packet); the granule example's grams per dose.
YI_GUAN_JIAN = [("MAIDONG", 3.0, 0.6), ("BEISHASHEN", 3.0, 0.6), ("GOUQIZI", 4.0, 0.8),
                ("DANGGUI", 3.0, 0.6), ("SHENGDIHUANG", 7.0, 1.4), ("CHUANLIANZI", 1.5, 0.3)]


CODES = medicine_codes()


def load(name: str):
    return fhir.parse((EXAMPLES / name).read_bytes())


@pytest.fixture(scope="module")
def formulary():
    f = Formulary(":memory:")
    yield f
    f.close()


def header(rx_id, kind, doses, notes, **extra):
    return {"id": rx_id, "prescriber": "Dr Lin", "source": "fhir", "patient": "Patient/example-1",
            "formula": "Yi Guan Jian 一貫煎", "kind": kind, "doses": doses, "notes": notes,
            "overrides": [], "signer": "", "signature": "", **extra}


EXPECTED = {
    "yi_guan_jian_raw_herbs.bundle.json": header(
        "RX-FHIR-YGJ-0001", "raw_herbs", 5, "Decoct one packet a day; take warm in two portions.",
        items=[{"medicine": code, "amount": mace, "unit": "錢", "note": ""}
               for code, mace, _ in YI_GUAN_JIAN]),
    "yi_guan_jian_granules.bundle.json": header(
        "RX-FHIR-YGJ-0002", "granules", 9, "3 days, 3 doses a day, dissolved in warm water.",
        items=[{"medicine": code, "amount": grams, "unit": "g", "note": ""}
               for code, _, grams in YI_GUAN_JIAN]),
    "gan_cao_granules.medicationrequest.json": {
        "id": "RX-FHIR-GC-0003", "prescriber": "Dr Chen", "source": "fhir",
        "patient": "Patient/example-2", "formula": "", "kind": "granules",
        "items": [{"medicine": "Gan Cao", "amount": 1.0, "unit": "g",
                   "note": "dissolve in warm water"}],
        "doses": 3, "notes": "After meals.", "overrides": [], "signer": "", "signature": ""},
}


def test_every_good_example_is_checked():
    assert sorted(p.name for p in EXAMPLES.glob("*.json")) == sorted(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_good_example_maps_and_passes_the_masters_validation(name, formulary):
    rx = fhir.to_prescription(load(name))
    assert rx == EXPECTED[name]
    result = validate(rx, formulary)
    assert result.accepted, result.reason


def test_raw_herb_example_is_the_papers_formula(formulary):
    result = validate(fhir.to_prescription(load("yi_guan_jian_raw_herbs.bundle.json")), formulary)
    # 21.5 mace per packet (herb paper Table 2) x 5 packets (§3.2)
    assert result.total_g == pytest.approx(21.5 * QIAN_G * 5)
    assert [i.container.id for i in result.items] == [f"drawer_{n}" for n in range(1, 7)]


BAD = {  # file: (issue code, FHIRPath, words of the diagnostics), first issue
    "patient_not_medication_request.json": ("invalid", "Patient", "not \"Patient\""),
    "missing_medication.json": ("required", "MedicationRequest.medication", "medication is missing"),
    "missing_dose_quantity.json": (
        "required", "MedicationRequest.dosageInstruction[0].doseAndRate[0].doseQuantity", "required"),
    "non_numeric_dose.json": (
        "value", "MedicationRequest.dosageInstruction[0].doseAndRate[0].doseQuantity.value",
        "must be a number, not \"three\""),
    "status_cancelled.json": ("value", "MedicationRequest.status", "'cancelled'"),
    "intent_plan.json": ("value", "MedicationRequest.intent", "'plan'"),
    "medication_reference.json": ("not-supported", "MedicationRequest.medication",
                                  "medicationReference"),
    "misspelled_element.json": ("structure", "MedicationRequest.dosageInstructions",
                                "not an element"),
    "missing_kind.json": ("required", "MedicationRequest.category", "granules or raw_herbs"),
    "modifier_extension.json": ("not-supported", "MedicationRequest.modifierExtension",
                                "does not understand"),
    "dose_range.json": ("not-supported",
                        "MedicationRequest.dosageInstruction[0].doseAndRate[0].doseRange",
                        "dose range"),
    "wrong_resource_type_in_bundle.json": ("invalid", "Bundle.entry[1].resource",
                                           "not a MedicationRequest"),
    "bundle_two_groups.json": ("business-rule", "Bundle.entry[1].resource.groupIdentifier",
                               "RX-FHIR-YGJ-0009"),
    "bundle_two_patients.json": ("business-rule", "Bundle.entry[1].resource.subject",
                                 "Patient/example-7"),
    "truncated.json": ("structure", None, "not a JSON resource"),
    "code_and_text_disagree.json": ("value", "MedicationRequest.medicationCodeableConcept",
                                    "its code \"HAIZAO\" means HAIZAO; its text \"Gan Cao\" means GANCAO"),
}


def test_every_bad_example_is_checked():
    assert sorted(p.name for p in (EXAMPLES / "bad").glob("*.json")) == sorted(BAD)


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_example_gives_an_operation_outcome_naming_the_problem(name):
    code, expression, words = BAD[name]
    with pytest.raises(fhir.InvalidResource) as e:
        fhir.to_prescription(fhir.parse((EXAMPLES / "bad" / name).read_bytes()), CODES)
    outcome = e.value.outcome
    assert outcome["resourceType"] == "OperationOutcome"
    first = outcome["issue"][0]
    assert first["severity"] == "error" and first["code"] == code
    assert first.get("expression", [None]) == [expression]
    assert words in first["diagnostics"]
    assert e.value.structural == (name in ("patient_not_medication_request.json", "truncated.json"))


def single() -> dict:
    return copy.deepcopy(load("gan_cao_granules.medicationrequest.json"))


def dose(r: dict) -> dict:
    return r["dosageInstruction"][0]["doseAndRate"][0]["doseQuantity"]


def refused(resource) -> list[tuple[str, str | None]]:
    with pytest.raises(fhir.InvalidResource) as e:
        fhir.to_prescription(resource)
    return [(i["code"], (i.get("expression") or [None])[0]) for i in e.value.outcome["issue"]]


DOSE = "MedicationRequest.dosageInstruction[0].doseAndRate[0].doseQuantity"


@pytest.mark.parametrize("change, expected", [
    (lambda r: r.update(doNotPerform=True), ("not-supported", "MedicationRequest.doNotPerform")),
    (lambda r: r.pop("subject"), ("required", "MedicationRequest.subject")),
    (lambda r: r.update(subject={"display": "Mr Wang"}),
     ("required", "MedicationRequest.subject.reference")),
    (lambda r: r.pop("status"), ("required", "MedicationRequest.status")),
    (lambda r: r.update(status=1), ("value", "MedicationRequest.status")),
    (lambda r: r.pop("identifier"), ("required", "MedicationRequest.identifier")),
    (lambda r: r.update(dosageInstruction=[]), ("required", "MedicationRequest.dosageInstruction")),
    (lambda r: r.update(dosageInstruction={"doseAndRate": []}),
     ("structure", "MedicationRequest.dosageInstruction")),
    (lambda r: r["dosageInstruction"].append(r["dosageInstruction"][0]),
     ("not-supported", "MedicationRequest.dosageInstruction[1]")),
    (lambda r: dose(r).pop("value"), ("required", f"{DOSE}.value")),
    (lambda r: dose(r).update(value=True), ("value", f"{DOSE}.value")),
    (lambda r: dose(r).update(value=10 ** 400), ("value", f"{DOSE}.value")),
    (lambda r: dose(r).update(comparator="<"), ("value", f"{DOSE}.comparator")),
    (lambda r: dose(r).update(code="G"), ("value", f"{DOSE}.code")),  # UCUM's gauss, not the gram
    (lambda r: dose(r).update(code="[lb_av]"), ("value", f"{DOSE}.code")),
    (lambda r: [dose(r).pop(k) for k in ("unit", "code", "system")], ("required", f"{DOSE}.unit")),
    (lambda r: r.update(medicationCodeableConcept={"coding": [{"system": "x"}]}),
     ("required", "MedicationRequest.medicationCodeableConcept")),
    (lambda r: r["dispenseRequest"].update(numberOfRepeatsAllowed=-1),
     ("value", "MedicationRequest.dispenseRequest.numberOfRepeatsAllowed")),
    (lambda r: r["dispenseRequest"].update(numberOfRepeatsAllowed=2 ** 32 - 1),
     ("value", "MedicationRequest.dispenseRequest.numberOfRepeatsAllowed")),
    (lambda r: r.update(extension=[{"url": fhir.DOSES_EXTENSION, "valuePositiveInt": 5}]),
     ("business-rule", "MedicationRequest.extension[0].valuePositiveInt")),
    (lambda r: r.update(extension=[{"url": fhir.DOSES_EXTENSION, "valuePositiveInt": 0}]),
     ("value", "MedicationRequest.extension[0].valuePositiveInt")),
    (lambda r: r.update(extension=[{"url": fhir.DOSES_EXTENSION}]),
     ("required", "MedicationRequest.extension[0]")),
    (lambda r: r.update(category=[{"coding": [{"system": fhir.KIND_SYSTEM, "code": "granules"},
                                              {"system": fhir.KIND_SYSTEM, "code": "raw_herbs"}]}]),
     ("value", "MedicationRequest.category[0].coding[1]")),
    (lambda r: r["dosageInstruction"][0].update(modifierExtension=[{"url": "urn:x"}]),
     ("not-supported", "MedicationRequest.dosageInstruction[0].modifierExtension")),
])
def test_refusals_name_the_element(change, expected):
    resource = single()
    change(resource)
    assert expected in refused(resource)


def test_one_reply_names_every_problem():
    resource = single()
    resource["status"], resource["intent"] = "stopped", "proposal"
    dose(resource)["value"] = "1"
    assert refused(resource) == [("value", "MedicationRequest.status"),
                                 ("value", "MedicationRequest.intent"),
                                 ("value", f"{DOSE}.value")]


def test_accepted_variants():
    resource = single()
    resource["_status"] = {"extension": [{"url": "urn:x", "valueString": "primitive extension"}]}
    resource.pop("dispenseRequest")
    dose(resource).update(unit="gram", code="g")  # UCUM code wins over the display unit
    resource["medicationCodeableConcept"] = {
        "coding": [{"system": "urn:his", "code": "H-17", "display": "甘草"},
                   {"system": fhir.FORMULARY_SYSTEM, "code": "GANCAO"}], "text": "licorice"}
    rx = fhir.to_prescription(resource)
    assert (rx["doses"], rx["items"][0]["unit"], rx["items"][0]["medicine"]) == (1, "g", "GANCAO")
    resource["medicationCodeableConcept"]["coding"].pop()
    assert fhir.to_prescription(resource)["items"][0]["medicine"] == "licorice"
    resource["medicationCodeableConcept"].pop("text")
    assert fhir.to_prescription(resource)["items"][0]["medicine"] == "甘草"
    dose(resource).update(unit="mace", system="urn:his:units", code="Q")  # not UCUM: as written
    assert fhir.to_prescription(resource)["items"][0]["unit"] == "mace"


def test_bundle_refusals():
    bundle = load("yi_guan_jian_granules.bundle.json")
    assert ("value", "Bundle.type") in refused({**bundle, "type": "searchset"})
    assert ("required", "Bundle.entry") in refused({**bundle, "entry": []})
    assert refused({**bundle, "entry": [None]}) == [("structure", "Bundle.entry[0]")]  # not an empty outcome
    assert ("structure", "Bundle.entry[0].fullUrI") in refused(
        {**bundle, "entry": [{**bundle["entry"][0], "fullUrI": "x"}, *bundle["entry"][1:]]})
    odd = copy.deepcopy(bundle)
    del odd["entry"][2]["resource"]["groupIdentifier"]
    odd["entry"][3]["resource"]["category"][0]["coding"][0]["code"] = "raw_herbs"
    odd["entry"][4]["resource"]["extension"][1]["valuePositiveInt"] = 3
    assert refused(odd) == [
        ("required", "Bundle.entry[2].resource.groupIdentifier"),
        ("business-rule", "Bundle.entry[3].resource.category[0].coding[0]"),
        ("business-rule", "Bundle.entry[4].resource.extension[1].valuePositiveInt")]


def test_a_bundle_of_one_may_use_its_own_identifier():
    bundle = load("yi_guan_jian_granules.bundle.json")
    entry = copy.deepcopy(bundle["entry"][0])
    del entry["resource"]["groupIdentifier"]
    rx = fhir.to_prescription({**bundle, "entry": [entry]})
    assert rx["id"] == "RX-FHIR-YGJ-0002-1" and len(rx["items"]) == 1


@pytest.mark.parametrize("body, words", [
    (b'{"resourceType": "MedicationRequest", "status": "active", "status": "draft"}',
     "more than once"),
    (b'{"value": NaN}', "NaN is not a JSON number"),
    (b"\xff\xfe", "utf-8"),
    (b"[" * 100000, "not a JSON resource"),
    (b"[" * 70 + b"]" * 70, "deeper than 64"),
    (b'{"resourceType": "MedicationRequest", "note": [{"text": "\\ud800"}]}', "not valid Unicode"),
    # A ROS string ends at a NUL: the master would get "RX-77" for this id.
    (b'{"resourceType": "MedicationRequest", "id": "RX-77\\u0000-2"}', "control character U+0000"),
    (b'{"resourceType": "MedicationRequest", "note": [{"text": "a\\u001bb"}]}', "control character U+001B"),
])
def test_unparseable_bodies(body, words):
    with pytest.raises(fhir.InvalidResource) as e:
        fhir.parse(body)
    assert e.value.structural and words in e.value.outcome["issue"][0]["diagnostics"]


@pytest.mark.parametrize("resource", [[], "MedicationRequest", None, {"resourceType": 5}])
def test_not_a_resource(resource):
    with pytest.raises(fhir.InvalidResource) as e:
        fhir.to_prescription(resource)
    assert e.value.structural and e.value.outcome["issue"][0]["code"] == "invalid"


def test_outcome_is_json():
    with pytest.raises(fhir.InvalidResource) as e:
        fhir.to_prescription(fhir.parse((EXAMPLES / "bad" / "missing_kind.json").read_bytes()))
    assert json.loads(json.dumps(e.value.outcome)) == e.value.outcome


def test_a_draft_a_misspelt_element_and_codings_of_two_medicines_are_refused():
    resource = single()
    resource["status"] = "draft"  # not yet actionable: it may still need sign-off
    assert refused(resource) == [("value", "MedicationRequest.status")]
    resource = single()
    dose(resource)["comparater"] = "<"  # misspelt: read as an exact dose before
    assert refused(resource) == [("structure", f"{DOSE}.comparater")]
    resource = single()
    resource["medicationCodeableConcept"] = {"coding": [{"system": fhir.FORMULARY_SYSTEM, "code": "GANCAO"},
                                                        {"system": fhir.FORMULARY_SYSTEM, "code": "HAIZAO"}]}
    assert refused(resource) == [("value", "MedicationRequest.medicationCodeableConcept.coding")]


def test_a_code_beside_a_text_or_display_of_another_medicine_is_refused_by_the_formularys_names():
    resource = single()
    concept = resource["medicationCodeableConcept"] = {
        "coding": [{"system": fhir.FORMULARY_SYSTEM, "code": "GANCAO", "display": "甘草"}], "text": "Gan Cao"}
    # Code, pinyin text and Chinese display all mean GANCAO: the code is what the master gets.
    assert fhir.to_prescription(resource, CODES)["items"][0]["medicine"] == "GANCAO"
    concept["coding"][0]["display"] = "海藻"  # Hai Zao, which the incompatibility rules keep from Gan Cao
    with pytest.raises(fhir.InvalidResource) as e:
        fhir.to_prescription(resource, CODES)
    assert e.value.outcome["issue"][0]["diagnostics"] == (
        'the medication names different medicines of the formulary: its code "GANCAO" means GANCAO; '
        'its display "海藻" means HAIZAO')
    # The display of another code system counts as much as the text: a person read it.
    concept["coding"] = [{"system": "https://his.example.org/drug", "code": "77", "display": "Hai Zao"}]
    with pytest.raises(fhir.InvalidResource) as e:
        fhir.to_prescription(resource, CODES)
    assert e.value.outcome["issue"][0]["diagnostics"].endswith(
        'its text "Gan Cao" means GANCAO; its display "Hai Zao" means HAIZAO')
    # A name the formulary does not know contradicts nothing; without the names nothing is checked.
    concept["coding"] = [{"system": fhir.FORMULARY_SYSTEM, "code": "GANCAO"}]
    concept["text"] = "Gan Cao, honey-fried"
    assert fhir.to_prescription(resource, CODES)["items"][0]["medicine"] == "GANCAO"
    concept["text"] = "Hai Zao"
    assert fhir.to_prescription(resource)["items"][0]["medicine"] == "GANCAO"
