"""Ed25519 signatures on prescriptions and operator requests.

What is signed is a canonical encoding of the fields: every field of the message except
`signature`, including the signer id, read from a mapping or from the ROS message alike, as
JSON with sorted keys and no spaces, UTF-8, wrapped in {"type": <kind>, "v": 1, "fields": ...}
so that a signature over one kind of request can never pass for another. Missing fields take
the ROS message's defaults ("" / 0 / []), so a YAML dict and the message published from it
encode to the same bytes. Floats are written as text in Python's shortest round-trip form
(repr: 3 -> "3.0", 0.1 -> "0.1"), so any change of an amount, however small, changes the
encoding; integers as JSON integers; strings exactly as given (no Unicode normalisation,
which would hide an altered name).

The nonce of a prescription is its id, and of an operator request (Refill, SetClawCalibration)
its request_id: a second message with a seen nonce is a replay. Two honest refills of the same
grams and lot differ by their request ids, so neither is taken for a replay of the other.

Keys: a private key is a PKCS#8 PEM file readable by its owner only (0600); a public key is the
base64 of its 32 raw bytes. Trusted keys are a folder of `<signer id>.pub` files or a YAML file
mapping signer id to base64 public key.
"""
import base64
import binascii
import dataclasses
import json
import math
import os
import pathlib
import re
import stat
from collections.abc import Mapping
from typing import Any, Callable

import yaml
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

ENCODING_VERSION = 1

UNSIGNED = "UNSIGNED"
UNKNOWN_SIGNER = "UNKNOWN_SIGNER"
BAD_SIGNATURE = "BAD_SIGNATURE"
REPLAYED = "REPLAYED"
NO_NONCE = "NO_REQUEST_ID"
MALFORMED_SIGNATURE = "MALFORMED_SIGNATURE"

# Signer ids become file names (<id>.pem, <id>.pub), so they are kept to a safe alphabet.
SIGNER_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._@-]{0,63}")
SIGNATURE_BYTES = 64  # RFC 8032 §5.1.6: an Ed25519 signature is 64 bytes
PUBLIC_KEY_BYTES = 32  # RFC 8032 §5.1.5: an Ed25519 public key is 32 bytes

_ITEM = {"medicine": str, "amount": float, "unit": str, "note": str}
_CALIBRATION = {"herb": str, "method": str, "coefficients": [float], "r_squared": float,
                "samples": int, "widths_mm": [float], "grams": [float], "params_json": str}

# The signed fields of each kind, as in dispense_msgs (Prescription, Refill.srv,
# SetClawCalibration.srv, ExchangeBowl.srv, CancelPrescription.srv, CheckScale.srv,
# CountStock.srv). A pharmacist's override of a rule travels inside the prescription
# ("RULE_ID:pharmacist:reason" in Prescription.overrides), signed with it.
SCHEMAS: dict[str, dict] = {
    "prescription": {"id": str, "prescriber": str, "source": str, "patient": str,
                     "formula": str, "kind": str, "items": [_ITEM], "doses": int,
                     "notes": str, "overrides": [str], "signer": str},
    "refill": {"container": str, "medicine_code": str, "grams": float, "lot": str, "expires": str,
               "emptied": bool, "operator_id": str, "request_id": str},
    "calibrate": {"calibration": _CALIBRATION, "operator_id": str, "request_id": str},
    "exchange_bowl": {"cell": str, "prescription_id": str, "operator_id": str, "request_id": str},
    "cancel": {"prescription_id": str, "operator_id": str, "reason": str, "request_id": str},
    "check_scale": {"device": str, "reference_g": float, "adjust": bool, "operator_id": str, "request_id": str},
    "count_stock": {"container": str, "medicine_code": str, "grams": float, "reason": str, "operator_id": str,
                    "request_id": str},
}
# Which field names the signer of each kind.
SIGNER_FIELD = {"prescription": "signer", "refill": "operator_id", "calibrate": "operator_id",
                "exchange_bowl": "operator_id", "cancel": "operator_id", "check_scale": "operator_id",
                "count_stock": "operator_id"}


class AuthError(Exception):
    """A signature the cell refuses; `code` is one of the constants above."""

    def __init__(self, code: str, reason: str):
        super().__init__(f"{code}: {reason}")
        self.code = code
        self.reason = reason


class KeyFileError(ValueError):
    """A key file that is missing, unreadable, malformed or too widely readable."""


class EncodingError(ValueError):
    """Fields that have no canonical encoding (a wrong type where text or a number belongs)."""


# -- canonical encoding ----------------------------------------------------------------------

_MISSING = object()


def _get(source: Any, name: str) -> Any:
    if isinstance(source, Mapping):
        return source.get(name, _MISSING)
    return getattr(source, name, _MISSING)


def _is_sequence(value: Any) -> bool:
    # ROS sequences arrive as list, tuple or array.array; text and mappings are not lists.
    return not isinstance(value, (str, bytes, Mapping)) and hasattr(value, "__iter__")


def _encode(value: Any, schema: Any, where: str) -> Any:
    if isinstance(schema, dict):
        if value is _MISSING:
            value = {}
        elif value is None or isinstance(value, (str, bytes, int, float)) or _is_sequence(value):
            raise EncodingError(f"{where or 'the fields'} must be a mapping or a message, "
                                f"not {type(value).__name__}")
        return {name: _encode(_get(value, name), sub, f"{where}.{name}" if where else name)
                for name, sub in schema.items()}
    if isinstance(schema, list):
        if value is _MISSING:
            return []
        if not _is_sequence(value):
            raise EncodingError(f"{where} must be a list, not {type(value).__name__}")
        return [_encode(v, schema[0], f"{where}[{i}]") for i, v in enumerate(value)]
    if schema is str:
        if value is _MISSING:
            return ""
        if not isinstance(value, str):
            raise EncodingError(f"{where} must be text, not {type(value).__name__}")
        return value
    if schema is bool:
        if value is _MISSING:
            return False
        if not isinstance(value, bool):
            raise EncodingError(f"{where} must be true or false, not {type(value).__name__}")
        return value
    if value is _MISSING:
        value = schema(0)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise EncodingError(f"{where} must be a number, not {type(value).__name__}")
    if schema is int:
        if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
            raise EncodingError(f"{where} must be a whole number, not {value!r}")
        return int(value)
    try:
        return repr(float(value))
    except OverflowError:
        raise EncodingError(f"{where} is too large for a float") from None


def canonical(fields: Any, kind: str = "prescription", signer: str | None = None) -> bytes:
    """The bytes a signature covers. `signer`, when given, replaces the signer field, so the
    signer id is always part of what is signed. Raises EncodingError."""
    if kind not in SCHEMAS:
        raise EncodingError(f"unknown kind {kind!r}; kinds: {', '.join(SCHEMAS)}")
    encoded = _encode(fields, SCHEMAS[kind], "")
    if signer is not None:
        encoded[SIGNER_FIELD[kind]] = signer
    document = {"type": kind, "v": ENCODING_VERSION, "fields": encoded}
    try:
        return json.dumps(document, sort_keys=True, separators=(",", ":"),
                          ensure_ascii=False).encode("utf-8")
    except ValueError as e:  # e.g. an integer beyond Python's digit limit for text conversion
        raise EncodingError(f"a field cannot be written canonically: {e}") from None


def sign(fields: Any, private_key: Ed25519PrivateKey, signer_id: str,
         kind: str = "prescription") -> str:
    """The base64 signature of the fields as signed by signer_id (its signer field is taken
    to be signer_id whatever the fields say)."""
    check_signer_id(signer_id)
    return base64.b64encode(private_key.sign(canonical(fields, kind, signer_id))).decode("ascii")


def signed(fields: Mapping, private_key: Ed25519PrivateKey, signer_id: str,
           kind: str = "prescription") -> dict:
    """A copy of the mapping with its signer field and signature set."""
    out = dict(fields)
    out[SIGNER_FIELD[kind]] = signer_id
    out["signature"] = sign(out, private_key, signer_id, kind)
    return out


# What makes a signed message single-use: a prescription's id, an operator request's request_id.
NONCE_FIELD = {"prescription": "id", "refill": "request_id", "calibrate": "request_id",
               "exchange_bowl": "request_id", "cancel": "request_id", "check_scale": "request_id",
               "count_stock": "request_id"}


def nonce(fields: Any, kind: str = "prescription") -> str:
    """The nonce of the fields ("" if it is missing)."""
    value = _get(fields, NONCE_FIELD[kind])
    return value if isinstance(value, str) else ""


class Verifier:
    """Checks signatures against trusted public keys.

    `seen(nonce) -> bool` says whether a nonce was already used (for prescriptions the
    ledger's `holds`: a prescription it rejected may come again, since it dispensed none of it);
    the caller records the nonce once it has accepted the message. Use one
    Verifier per kind when the kinds keep their nonces in different places."""

    def __init__(self, trusted_keys: Mapping[str, Ed25519PublicKey],
                 seen: Callable[[str], bool] | None = None):
        self.trusted_keys = dict(trusted_keys)
        self.seen = seen

    @classmethod
    def from_path(cls, path: str | os.PathLike, seen: Callable[[str], bool] | None = None):
        return cls(load_trusted_keys(path), seen)

    def verify(self, fields: Any, kind: str = "prescription") -> None:
        """Returns if the fields carry a valid, unused signature of a trusted signer;
        raises AuthError otherwise."""
        signature = _get(fields, "signature")
        signer = _get(fields, SIGNER_FIELD[kind])
        if signature is _MISSING or signature == "":
            raise AuthError(UNSIGNED, f"the {kind} is not signed")
        if not isinstance(signature, str):
            raise AuthError(MALFORMED_SIGNATURE,
                            f"the signature must be base64 text, not {type(signature).__name__}")
        try:
            raw = base64.b64decode(signature, validate=True)
        except (binascii.Error, ValueError):
            raise AuthError(MALFORMED_SIGNATURE, "the signature is not valid base64") from None
        if len(raw) != SIGNATURE_BYTES:
            raise AuthError(MALFORMED_SIGNATURE, f"the signature has {len(raw)} bytes; an "
                            f"Ed25519 signature has {SIGNATURE_BYTES}")
        if not isinstance(signer, str) or not signer:
            raise AuthError(UNKNOWN_SIGNER, f"the {kind} names no signer "
                            f"(field '{SIGNER_FIELD[kind]}')")
        key = self.trusted_keys.get(signer)
        if key is None:
            raise AuthError(UNKNOWN_SIGNER, f"signer {signer[:64]!r} is not a trusted key")
        try:
            key.verify(raw, canonical(fields, kind))
        except EncodingError as e:
            raise AuthError(BAD_SIGNATURE, f"the signed fields cannot be encoded: {e}") from None
        except InvalidSignature:
            raise AuthError(BAD_SIGNATURE, f"the signature of {signer!r} does not match the "
                            f"{kind}: forged, or altered after signing") from None
        used = nonce(fields, kind)
        what = NONCE_FIELD[kind]
        if not used:
            raise AuthError(NO_NONCE, f"the {kind} has no {what}, so it could be replayed")
        if self.seen is not None and self.seen(used):
            raise AuthError(REPLAYED, f"{what} {used[:64]!r} already used; a new {kind} needs a new {what}")


# -- keys ------------------------------------------------------------------------------------

def check_signer_id(signer_id: str) -> None:
    if not isinstance(signer_id, str) or not SIGNER_ID.fullmatch(signer_id):
        raise KeyFileError(f"signer id {signer_id!r} must be 1-64 letters, digits or ._@- "
                           "starting with a letter or digit")


def generate_key() -> Ed25519PrivateKey:
    return Ed25519PrivateKey.generate()


def public_key_text(key: Ed25519PrivateKey | Ed25519PublicKey) -> str:
    """The base64 of the 32 raw public key bytes."""
    public = key.public_key() if isinstance(key, Ed25519PrivateKey) else key
    raw = public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return base64.b64encode(raw).decode("ascii")


def parse_public_key(text: str, where: str = "public key") -> Ed25519PublicKey:
    try:
        raw = base64.b64decode(text.strip(), validate=True)
    except (binascii.Error, ValueError, AttributeError):
        raise KeyFileError(f"{where}: not base64 text") from None
    if len(raw) != PUBLIC_KEY_BYTES:
        raise KeyFileError(f"{where}: {len(raw)} bytes; an Ed25519 public key has "
                           f"{PUBLIC_KEY_BYTES}")
    return Ed25519PublicKey.from_public_bytes(raw)


def write_private_key(key: Ed25519PrivateKey, path: str | os.PathLike) -> None:
    """Writes a new PEM file created 0600; never overwrites an existing key."""
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{path}: already exists; a key is never overwritten") from None
    with os.fdopen(fd, "wb") as f:
        f.write(pem)


def load_private_key(path: str | os.PathLike) -> Ed25519PrivateKey:
    """Loads an Ed25519 PEM key, refusing one that others can read (as ssh does)."""
    try:
        mode = os.stat(path).st_mode
        data = pathlib.Path(path).read_bytes()
    except OSError as e:
        raise KeyFileError(f"{path}: {e.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"{path}: private key is accessible by others "
                           f"(mode {stat.S_IMODE(mode):04o}); chmod 600 it")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as e:
        raise KeyFileError(f"{path}: not an unencrypted PEM private key ({e})") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFileError(f"{path}: not an Ed25519 key")
    return key


def make_key_pair(directory: str | os.PathLike,
                  signer_id: str) -> tuple[pathlib.Path, pathlib.Path]:
    """Creates <directory>/<signer_id>.pem (0600) and <signer_id>.pub; returns both paths."""
    check_signer_id(signer_id)
    directory = pathlib.Path(directory)
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    private_path, public_path = directory / f"{signer_id}.pem", directory / f"{signer_id}.pub"
    if public_path.exists():
        raise KeyFileError(f"{public_path}: already exists; a key is never overwritten")
    key = generate_key()
    write_private_key(key, private_path)
    public_path.write_text(public_key_text(key) + "\n", encoding="ascii")
    return private_path, public_path


def load_trusted_keys(path: str | os.PathLike) -> dict[str, Ed25519PublicKey]:
    """Trusted public keys by signer id, from a folder of <id>.pub files or a YAML mapping."""
    path = pathlib.Path(path)
    if path.is_dir():
        entries = {}
        for file in sorted(path.glob("*.pub")):
            try:
                entries[file.stem] = (file.read_text(encoding="ascii"), str(file))
            except (OSError, UnicodeDecodeError) as e:
                raise KeyFileError(f"{file}: {e}") from None
    else:
        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        except OSError as e:
            raise KeyFileError(f"{path}: {e.strerror}") from None
        except (yaml.YAMLError, UnicodeDecodeError) as e:
            raise KeyFileError(f"{path}: not YAML ({e})") from None
        if not isinstance(doc, Mapping):
            raise KeyFileError(f"{path}: must map signer ids to base64 public keys")
        entries = {str(k): (v, f"{path}: {k}") for k, v in doc.items()}
    keys = {}
    for signer_id, (text, where) in entries.items():
        try:
            check_signer_id(signer_id)
        except KeyFileError as e:
            raise KeyFileError(f"{where}: {e}") from None
        keys[signer_id] = parse_public_key(text, where)
    return keys


@dataclasses.dataclass(frozen=True)
class DevKeys:
    private_key: pathlib.Path
    signer_id: str
    trusted: pathlib.Path  # a folder holding only this key's .pub


DEV_KEYS_DIR = pathlib.Path("runs/dev_keys")  # under runs/, which git ignores


def ensure_dev_keys(directory: str | os.PathLike = DEV_KEYS_DIR, signer_id: str = "dev") -> DevKeys:
    """A development key pair for the demo, made on first use and reused after. The trusted
    public key always follows the private key: one made anew (the old one deleted) would
    otherwise sign every demo order BAD_SIGNATURE under the old key."""
    directory = pathlib.Path(directory)
    private_path = directory / f"{signer_id}.pem"
    if not private_path.exists():
        check_signer_id(signer_id)
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        write_private_key(generate_key(), private_path)
    trusted = directory / "trusted"
    trusted.mkdir(exist_ok=True)
    public_path = trusted / f"{signer_id}.pub"
    public = public_key_text(load_private_key(private_path)) + "\n"
    if not public_path.exists() or public_path.read_text(encoding="ascii", errors="replace") != public:
        public_path.write_text(public, encoding="ascii")
    return DevKeys(private_path, signer_id, trusted)
