"""Signatures on prescriptions and operator requests: encoding, round trip, every refusal."""
import array
import base64
import copy
import json
import os
import re
import stat
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dispense_common import signing
from dispense_common.signing import AuthError, Verifier


def yi_guan_jian(**extra) -> dict:
    # Herb paper Table 2 (mace per packet), five packets as in its §3.2 test.
    items = [("Dwarf Lilyturf Tuber", 3.0), ("Radix Glehniae", 3.0), ("Barbary Wolfberry", 4.0),
             ("Chinese Angelica", 3.0), ("Dried Rehmannia Root", 7.0),
             ("Szechwan Chinaberry", 1.5)]
    return {"id": "RX-AUTH-1", "prescriber": "Dr Lin", "source": "operator",
            "patient": "Patient/1", "formula": "Yi Guan Jian 一貫煎", "kind": "raw_herbs",
            "items": [{"medicine": m, "amount": a, "unit": "mace", "note": ""} for m, a in items],
            "doses": 5, "notes": "", "overrides": [], **extra}


@pytest.fixture(scope="module")
def key():
    return signing.generate_key()


@pytest.fixture
def verifier(key):
    return Verifier({"dr_lin": key.public_key()})


def test_canonical_encoding_is_fixed_text():
    rx = {"id": "R1", "kind": "granules", "doses": 3,
          "items": [{"medicine": "當歸", "amount": 1, "unit": "g"}]}
    assert signing.canonical(rx) == (
        '{"fields":{"doses":3,"formula":"","id":"R1","items":[{"amount":"1.0","medicine":"當歸",'
        '"note":"","unit":"g"}],"kind":"granules","notes":"","overrides":[],"patient":"",'
        '"prescriber":"","signer":"","source":""},"type":"prescription","v":1}').encode("utf-8")


def test_canonical_encoding_ignores_field_order():
    rx = yi_guan_jian(signer="dr_lin")
    rng = np.random.default_rng(20240502)
    for _ in range(20):
        names = list(rx)
        rng.shuffle(names)
        shuffled = {n: rx[n] for n in names}
        shuffled["items"] = [{k: item[k] for k in rng.permutation(list(item))}
                             for item in rx["items"]]
        assert signing.canonical(shuffled) == signing.canonical(rx)


def test_message_and_mapping_encode_alike():
    """The ROS message (attributes, sequences, defaults filled in) encodes as the dict it was
    published from; whole-number amounts and doses written as floats change nothing."""
    rx = yi_guan_jian(signer="dr_lin")
    msg = SimpleNamespace(**{**rx, "items": [SimpleNamespace(**i) for i in rx["items"]],
                             "doses": 5.0, "signature": "x", "extra_message_constant": "granules"})
    assert signing.canonical(msg) == signing.canonical(rx)
    sparse = {k: v for k, v in rx.items() if v not in ("", [])}
    assert signing.canonical(sparse) == signing.canonical(rx)
    rx["items"][0]["amount"] = 3  # int as YAML writes it
    assert signing.canonical(msg) == signing.canonical(rx)


def test_kinds_never_share_an_encoding():
    fields = {"operator_id": "op", "container": "drawer_1"}
    assert signing.canonical(fields, "refill") != signing.canonical(fields, "calibrate")


@pytest.mark.parametrize("bad, message", [
    ({"id": 7}, "id must be text"),
    ({"items": "MAIDONG 3 g"}, "items must be a list"),
    ({"items": [{"medicine": "x", "amount": "3"}]}, "items[0].amount must be a number"),
    ({"items": [{"medicine": "x", "amount": True}]}, "items[0].amount must be a number"),
    ({"doses": 2.5}, "doses must be a whole number"),
    ({"items": [{"medicine": "x", "amount": 10 ** 400}]}, "too large"),
])
def test_fields_without_an_encoding_are_refused(bad, message):
    with pytest.raises(signing.EncodingError, match=re.escape(message)):
        signing.canonical({**yi_guan_jian(), **bad})


def test_round_trip(key, verifier):
    rx = signing.signed(yi_guan_jian(), key, "dr_lin")
    assert rx["signer"] == "dr_lin" and len(base64.b64decode(rx["signature"])) == 64
    verifier.verify(rx)


def test_signer_id_is_part_of_what_is_signed(key, verifier):
    other = signing.generate_key()
    verifier.trusted_keys["dr_chen"] = other.public_key()
    rx = signing.signed(yi_guan_jian(), key, "dr_lin")
    with pytest.raises(AuthError) as e:
        verifier.verify({**rx, "signer": "dr_chen"})
    assert e.value.code == signing.BAD_SIGNATURE


@pytest.mark.parametrize("change", [
    lambda rx: rx["items"][4].update(amount=7.000001),
    lambda rx: rx["items"][0].update(amount=30.0),
    lambda rx: rx["items"][5].update(unit="g"),
    lambda rx: rx["items"][2].update(medicine="Barbary Wolfberry Fruit"),
    lambda rx: rx["items"][1].update(note="add last"),
    lambda rx: rx["items"].pop(),
    lambda rx: rx["items"].append({"medicine": "附子", "amount": 1.0, "unit": "mace", "note": ""}),
    lambda rx: rx["items"].reverse(),
    lambda rx: rx.update(doses=50),
    lambda rx: rx.update(kind="granules"),
    lambda rx: rx.update(patient="Patient/2"),
    lambda rx: rx.update(overrides=["TOXIC_MAJOR:pharmacist:ok"]),
    lambda rx: rx.update(id="RX-AUTH-2"),
    lambda rx: rx.update(notes=" "),
    lambda rx: rx.update(prescriber="Dr Lin "),
    lambda rx: rx.update(formula="Yi Guan Jian 一贯煎"),  # simplified 贯
    lambda rx: rx.update(source="his"),
])
def test_any_change_after_signing_is_caught(key, verifier, change):
    rx = signing.signed(yi_guan_jian(), key, "dr_lin")
    altered = copy.deepcopy(rx)
    change(altered)
    with pytest.raises(AuthError) as e:
        verifier.verify(altered)
    assert e.value.code == signing.BAD_SIGNATURE


def test_forged_by_another_key(verifier):
    forger = signing.generate_key()
    with pytest.raises(AuthError) as e:
        verifier.verify(signing.signed(yi_guan_jian(), forger, "dr_lin"))
    assert e.value.code == signing.BAD_SIGNATURE and "forged" in e.value.reason


def test_unsigned(verifier):
    for rx in (yi_guan_jian(), yi_guan_jian(signer="dr_lin", signature="")):
        with pytest.raises(AuthError) as e:
            verifier.verify(rx)
        assert e.value.code == signing.UNSIGNED


def test_unknown_signer(key, verifier):
    with pytest.raises(AuthError) as e:
        verifier.verify(signing.signed(yi_guan_jian(), key, "dr_nobody"))
    assert e.value.code == signing.UNKNOWN_SIGNER and "dr_nobody" in e.value.reason
    rx = signing.signed(yi_guan_jian(), key, "dr_lin")
    with pytest.raises(AuthError) as e:
        verifier.verify({**rx, "signer": ""})
    assert e.value.code == signing.UNKNOWN_SIGNER


@pytest.mark.parametrize("signature", ["not base64!", base64.b64encode(b"short").decode(), 12])
def test_malformed_signature(key, verifier, signature):
    rx = signing.signed(yi_guan_jian(), key, "dr_lin")
    with pytest.raises(AuthError) as e:
        verifier.verify({**rx, "signature": signature})
    assert e.value.code == signing.MALFORMED_SIGNATURE


def test_replayed_id(key):
    used = {"RX-AUTH-1"}
    verifier = Verifier({"dr_lin": key.public_key()}, seen=used.__contains__)
    rx = signing.signed(yi_guan_jian(), key, "dr_lin")
    with pytest.raises(AuthError) as e:
        verifier.verify(rx)
    assert e.value.code == signing.REPLAYED and "RX-AUTH-1" in e.value.reason
    verifier.verify(signing.signed(yi_guan_jian(id="RX-AUTH-2"), key, "dr_lin"))


def test_forgery_with_a_seen_id_is_called_forged_not_replayed(verifier):
    verifier.seen = lambda _: True
    with pytest.raises(AuthError) as e:
        verifier.verify(signing.signed(yi_guan_jian(), signing.generate_key(), "dr_lin"))
    assert e.value.code == signing.BAD_SIGNATURE


def test_operator_requests(key):
    calibration = SimpleNamespace(herb="GOUQIZI", method="least_squares",
                                  coefficients=array.array("d", [0.8, 1.2]), r_squared=0.93,
                                  samples=12, widths_mm=array.array("d", [10.0, 20.0]),
                                  grams=array.array("d", [5.0, 9.5]), params_json="{}")
    requests = {
        "refill": {"container": "drawer_3", "medicine_code": "GOUQIZI", "grams": 500.0,
                   "lot": "L-7", "expires": "2027-06-30", "emptied": False, "operator_id": "op_wu",
                   "request_id": "refill/1"},
        "calibrate": {"calibration": calibration, "operator_id": "op_wu", "request_id": "cal/1"},
        "exchange_bowl": {"cell": "powder", "prescription_id": "RX-9", "operator_id": "op_wu",
                          "request_id": "bowl/1"},
        "cancel": {"prescription_id": "RX-9", "operator_id": "op_wu", "reason": "sent twice",
                   "request_id": "cancel/1"},
    }
    used_signatures = set()
    verifier = Verifier({"op_wu": key.public_key()}, seen=used_signatures.__contains__)
    for kind, fields in requests.items():
        request = signing.signed(fields, key, "op_wu", kind)
        verifier.verify(request, kind)
        other = "refill" if kind != "refill" else "calibrate"
        crossed = {**request, signing.SIGNER_FIELD[other]: "op_wu"}
        with pytest.raises(AuthError) as e:  # a signature over one kind is not another's
            verifier.verify(crossed, other)
        assert e.value.code == signing.BAD_SIGNATURE
        used_signatures.add(signing.nonce(request, kind))
        with pytest.raises(AuthError) as e:
            verifier.verify(request, kind)
        assert e.value.code == signing.REPLAYED
    refill = signing.signed(requests["refill"], key, "op_wu", "refill")
    # The last base64 character before "==" carries 4 unused bits: other text, same signature.
    alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"
    last = alphabet.index(refill["signature"][-3])
    twin = refill["signature"][:-3] + alphabet[last ^ 1] + "=="
    assert base64.b64decode(twin) == base64.b64decode(refill["signature"])
    assert twin != refill["signature"]
    with pytest.raises(AuthError) as e:
        verifier.verify({**refill, "signature": twin}, "refill")
    assert e.value.code == signing.REPLAYED
    for change in ({"grams": 5000.0}, {"expires": "2099-12-31"}, {"emptied": True}):
        with pytest.raises(AuthError) as e:
            verifier.verify({**refill, **change}, "refill")
        assert e.value.code == signing.BAD_SIGNATURE, change
    with pytest.raises(signing.EncodingError, match="emptied must be true or false, not int"):
        signing.canonical({**requests["refill"], "emptied": 1}, "refill")
    calibrate = signing.signed(requests["calibrate"], key, "op_wu", "calibrate")
    calibration.coefficients[1] = 1.25  # the signed request's calibration, changed in place
    with pytest.raises(AuthError) as e:
        verifier.verify(calibrate, "calibrate")
    assert e.value.code == signing.BAD_SIGNATURE


def test_key_pair_files(tmp_path):
    private_path, public_path = signing.make_key_pair(tmp_path / "keys", "dr_lin")
    assert stat.S_IMODE(os.stat(private_path).st_mode) == 0o600
    key = signing.load_private_key(private_path)
    assert public_path.read_text().strip() == signing.public_key_text(key)
    with pytest.raises(signing.KeyFileError, match="never overwritten"):
        signing.make_key_pair(tmp_path / "keys", "dr_lin")
    trusted = signing.load_trusted_keys(tmp_path / "keys")
    rx = signing.signed(yi_guan_jian(), key, "dr_lin")
    Verifier(trusted).verify(rx)
    yaml_file = tmp_path / "trusted_keys.yaml"
    yaml_file.write_text(f"dr_lin: {signing.public_key_text(key)}\n")
    Verifier.from_path(yaml_file).verify(rx)


def test_private_key_readable_by_others_is_refused(tmp_path):
    private_path, _ = signing.make_key_pair(tmp_path, "dr_lin")
    os.chmod(private_path, 0o644)
    with pytest.raises(signing.KeyFileError, match="chmod 600"):
        signing.load_private_key(private_path)


@pytest.mark.parametrize("content, message", [
    ("dr_lin: not-base64!\n", "not base64"),
    (f"dr_lin: {base64.b64encode(b'x' * 31).decode()}\n", "31 bytes"),
    ("- a list\n", "must map signer ids"),
    (f"'../evil': {base64.b64encode(b'x' * 32).decode()}\n", "signer id"),
])
def test_bad_trusted_keys_are_refused(tmp_path, content, message):
    path = tmp_path / "trusted_keys.yaml"
    path.write_text(content)
    with pytest.raises(signing.KeyFileError, match=message):
        signing.load_trusted_keys(path)


def test_dev_keys_are_made_once(tmp_path):
    first = signing.ensure_dev_keys(tmp_path / "dev_keys")
    again = signing.ensure_dev_keys(tmp_path / "dev_keys")
    assert first == again and first.private_key.read_bytes() == again.private_key.read_bytes()
    key = signing.load_private_key(first.private_key)
    Verifier.from_path(first.trusted).verify(signing.signed(yi_guan_jian(), key, first.signer_id))
    assert json.loads(signing.canonical(yi_guan_jian()))["v"] == signing.ENCODING_VERSION


def test_a_dev_key_made_anew_is_the_one_trusted(tmp_path):
    first = signing.ensure_dev_keys(tmp_path / "dev_keys")
    first.private_key.unlink()  # a partial clean of runs/
    again = signing.ensure_dev_keys(tmp_path / "dev_keys")
    key = signing.load_private_key(again.private_key)
    Verifier.from_path(again.trusted).verify(signing.signed(yi_guan_jian(), key, again.signer_id))


hostile = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12)
    | st.just(400).map(lambda digits: 10 ** digits),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(
        st.sampled_from([*signing.SCHEMAS["prescription"], "signature", "medicine", "amount",
                         "unit", "x"]), inner, max_size=4),
    max_leaves=10)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(hostile, st.sampled_from(sorted(signing.SCHEMAS)), st.booleans())
def test_any_input_is_refused_with_a_code(key, fields, kind, signed_shape):
    """Random input never verifies and never raises anything but AuthError; with a signer and
    a well-formed signature (over other bytes) it reaches the encoding and the key check."""
    if signed_shape and isinstance(fields, dict):
        other = base64.b64encode(key.sign(b"other bytes")).decode()
        fields = {**fields, signing.SIGNER_FIELD[kind]: "dr_lin", "signature": other}
    verifier = Verifier({"dr_lin": key.public_key()})
    with pytest.raises(AuthError) as e:
        verifier.verify(fields, kind)
    expected = {signing.BAD_SIGNATURE} if signed_shape and isinstance(fields, dict) else {
        signing.UNSIGNED, signing.UNKNOWN_SIGNER, signing.MALFORMED_SIGNATURE}
    assert e.value.code in expected


def test_operator_requests_are_single_use_by_their_request_id():
    key = signing.generate_key()
    used = set()
    verifier = Verifier({"op_wu": key.public_key()}, seen=used.__contains__)
    fields = {"container": "drawer_3", "medicine_code": "GOUQIZI", "grams": 500.0, "lot": "L-7",
              "operator_id": "op_wu"}
    with pytest.raises(AuthError) as e:  # signed, but nothing makes it single-use
        verifier.verify(signing.signed(fields, key, "op_wu", "refill"), "refill")
    assert e.value.code == signing.NO_NONCE and "request_id" in e.value.reason
    first = signing.signed({**fields, "request_id": "refill/a"}, key, "op_wu", "refill")
    verifier.verify(first, "refill")
    used.add(signing.nonce(first, "refill"))
    # The same grams of the same lot again, as a new request: not a replay.
    second = signing.signed({**fields, "request_id": "refill/b"}, key, "op_wu", "refill")
    verifier.verify(second, "refill")
    with pytest.raises(AuthError) as e:  # the request id is signed: it cannot be swapped
        verifier.verify({**first, "request_id": "refill/c"}, "refill")
    assert e.value.code == signing.BAD_SIGNATURE
    with pytest.raises(AuthError) as e:
        verifier.verify(first, "refill")
    assert e.value.code == signing.REPLAYED and "refill/a" in e.value.reason
