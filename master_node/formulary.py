"""The formulary: medicines, incompatibility rules, the cells' containers and their stock.

An SQLite database seeded from the pharmacist-readable YAML files in master_node/data/.
Reference data (medicines, aliases, rules) is read from the YAML at every start, so a corrected
dose range takes effect at the next start, and is kept in memory: every intake resolves every
rule's names, and doing that through SQL was most of the validation's time.

Containers carry live stock, and the database is the record of what each holds and what was
dispensed from it, so stock and lots change only by `decrement()`, `refill()` and `reassign()`,
never by a start. The cell files are still what the devices and the simulator read, so every
start compares them with the database: a container new in the files is added, stocked as its
file says; a container's low-stock threshold and colour ranges follow its file; a container
whose identity (cell, form, medicine, tag, capacity, shelf and slot) differs from its record, or
that no file has any more, keeps the formulary from starting, since it would be dispensed,
recorded and checked against the rules as what it no longer is. The refusal names each one;
`Formulary.reassign` records such a change deliberately.
"""
import dataclasses
import datetime
import difflib
import json
import math
import pathlib
import time
import unicodedata
from typing import Callable

import yaml

from claw_cell_node.calibration import METHODS as CLAW_METHODS, model_from_dict
from dispense_common.ledger import open_database, transaction
from dispense_common.times import minute

DATA_DIR = pathlib.Path(__file__).resolve().parent / "data"
HERB_QUEUE = "claw_cell"  # the herb cell's claw, as its namespace and the master's queue name

LOT_SEPARATOR = ", "  # between the lots a container may hold (Formulary.refill)
FORMS = ("granules", "raw_herbs")
# Pharmacopoeia toxicity grades, mildest first.
TOXICITY = ("none", "有小毒", "有毒", "有大毒")
RULE_FAMILIES = ("十八反", "十九畏")
TOXICITY_ENGLISH = {"none": "not toxic", "有小毒": "slightly toxic", "有毒": "toxic",
                    "有大毒": "highly toxic"}


class FormularyError(Exception):
    """Bad formulary data or a stock operation the formulary refuses."""


def normalise_name(name: str) -> str:
    """Fold a medicine name for look-up: width, case, accents, spaces and punctuation.

    'Dang Gui', 'dang-gui', 'DāngGuī' and 'ＤＡＮＧＧＵＩ' all become 'danggui'. Chinese
    characters pass through unchanged; traditional and simplified forms are separate aliases.
    """
    decomposed = unicodedata.normalize("NFKD", name)
    kept = (ch for ch in decomposed if unicodedata.category(ch)[0] not in "MPZC")
    return unicodedata.normalize("NFC", "".join(kept)).casefold()


@dataclasses.dataclass(frozen=True)
class Medicine:
    code: str
    english: str
    zh_hant: str
    zh_hans: str
    pinyin: str
    latin: str
    forms: tuple[str, ...]
    dose_min_g: float
    dose_max_g: float
    dose_source: str
    toxicity: str
    granule_ratio: float | None
    note: str

    @property
    def toxicity_rank(self) -> int:
        return TOXICITY.index(self.toxicity)

    @property
    def label(self) -> str:
        """How reasons name the medicine: '川楝子 Szechwan Chinaberry'."""
        return f"{self.zh_hant} {self.english}"


@dataclasses.dataclass(frozen=True)
class Rule:
    """An incompatible pair of groups (十八反 / 十九畏)."""

    id: str
    family: str
    title: str
    a: tuple[str, ...]
    b: tuple[str, ...]
    source: str


@dataclasses.dataclass(frozen=True)
class Container:
    """A gallipot (powder cell) or a drawer (herb cell), with its stock at reading time."""

    id: str  # "shelf_1/slot_3" or "drawer_2"; "<namespace>/shelf_1/slot_3" in a namespaced cell
    cell: str
    form: str
    medicine_code: str
    tag: str
    shelf: int | None
    slot: int | None
    capacity_g: float
    stock_g: float
    low_threshold_g: float
    lot: str
    hsv: tuple | None  # herb drawers: ((lo, hi), ...) HSV boxes for the vision
    # The earliest expiry date (YYYY-MM-DD) of the lots it holds that have one recorded, "" when
    # none has (a container seeded by a cell file without one); Formulary.refill keeps it.
    expires: str = ""

    @property
    def low(self) -> bool:
        return self.stock_g <= self.low_threshold_g

    def expired(self, today: datetime.date) -> bool:
        """A lot may be dispensed through its expiry date, not after it."""
        return bool(self.expires) and today.isoformat() > self.expires

    def expiry_text(self, today: datetime.date) -> str:
        """'shelf_1/slot_3 (GP-S1-3) holds lot L-3, which expires on 2027-01-05', for messages."""
        verb = "expired" if self.expired(today) else "expires"
        return f"{self.id} ({self.tag}) holds lot {self.lot}, which {verb} on {self.expires}"

    @property
    def queue(self) -> str:
        """The device that serves it, as the master names its queue (and, with a leading '/',
        the device's namespace): its shelf's weigher, or its cell's claw."""
        prefix = self.id.rpartition("/")[0]  # "[ns/]shelf_N" of a gallipot, "[ns]" of a drawer
        if self.shelf is not None:
            return prefix
        return f"{prefix}/{HERB_QUEUE}" if prefix else HERB_QUEUE


@dataclasses.dataclass(frozen=True)
class Policy:
    """Dosing limits (master_node/data/policy.yaml states the source of each)."""

    toxic_multiple: float
    other_multiple: float
    granule_ratio_default: float
    granule_doses_per_day: int
    max_doses: int
    max_items: int
    min_amount_g: float
    absurd_amount_g: float
    max_dose_total_g: dict
    max_order_total_g: dict
    combination_level: str
    override_level: str
    jin_g: float  # grams in the jin that the traditional units (liang, qian, ...) are parts of
    expiry_warning_days: int  # a prescription from a lot this near its expiry date is warned of it


def load_policy(data_dir: pathlib.Path = DATA_DIR) -> Policy:
    doc = _read_yaml(pathlib.Path(data_dir) / "policy.yaml")
    limits = doc["limits"]
    policy = Policy(
        toxic_multiple=float(doc["hard_max"]["toxic_multiple"]),
        other_multiple=float(doc["hard_max"]["other_multiple"]),
        granule_ratio_default=float(doc["granules"]["ratio_default"]),
        granule_doses_per_day=int(doc["granules"]["doses_per_day"]),
        max_doses=int(limits["max_doses"]),
        max_items=int(limits["max_items"]),
        min_amount_g=float(limits["min_amount_g"]),
        absurd_amount_g=float(limits["absurd_amount_g"]),
        max_dose_total_g={form: float(limits["max_dose_total_g"][form]) for form in FORMS},
        max_order_total_g={form: float(limits["max_order_total_g"][form]) for form in FORMS},
        combination_level=doc["toxic"]["combination_level"],
        override_level=doc["toxic"]["override_level"],
        jin_g=float(doc["units"]["jin_g"]),
        expiry_warning_days=int(doc["lots"]["expiry_warning_days"]),
    )
    # Divisors of the per-dose limits (safety.per_dose_limits) and bounds of every amount.
    for name in ("toxic_multiple", "other_multiple", "granule_ratio_default", "granule_doses_per_day",
                 "max_doses", "max_items", "absurd_amount_g"):
        if not getattr(policy, name) > 0:
            raise FormularyError(f"policy.yaml: {name} must be positive, not {getattr(policy, name)!r}")
    if not 0 <= policy.min_amount_g < policy.absurd_amount_g:
        raise FormularyError(f"policy.yaml: limits.min_amount_g {policy.min_amount_g!r} must lie from 0 up to "
                             f"absurd_amount_g {policy.absurd_amount_g!r}")
    if policy.expiry_warning_days < 0:
        raise FormularyError("policy.yaml: lots.expiry_warning_days must not be negative")
    if not 400 <= policy.jin_g <= 700:  # the jins in use: 500 g, 600 g (Taiwan), 604.79 g (Hong Kong)
        raise FormularyError(f"policy.yaml: a jin of {policy.jin_g:g} g is no jin in use (500, 600 or 604.79 g)")
    for level in (policy.combination_level, policy.override_level):
        if level not in TOXICITY:
            raise FormularyError(f"policy.yaml: unknown toxicity {level!r}")
    return policy


_CLAW_CALIBRATIONS = """
CREATE TABLE IF NOT EXISTS claw_calibrations (
    herb_code TEXT NOT NULL, method TEXT NOT NULL, params TEXT NOT NULL, updated REAL NOT NULL,
    PRIMARY KEY (herb_code, method)
);
"""
_SCHEMA = f"""
-- Reference data lived here before it was kept in memory; a stale copy would mislead a reader.
-- discharge_states was never written: each shelf keeps what it learns (shelf_weigher_node).
DROP TABLE IF EXISTS medicines;
DROP TABLE IF EXISTS aliases;
DROP TABLE IF EXISTS rules;
DROP TABLE IF EXISTS discharge_states;
CREATE TABLE IF NOT EXISTS containers (
    id TEXT PRIMARY KEY, cell TEXT NOT NULL, form TEXT NOT NULL, medicine_code TEXT NOT NULL,
    tag TEXT NOT NULL, shelf INTEGER, slot INTEGER, capacity_g REAL NOT NULL,
    stock_g REAL NOT NULL, low_threshold_g REAL NOT NULL, lot TEXT NOT NULL, hsv TEXT,
    retired REAL, expires TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS stock_moves (
    id INTEGER PRIMARY KEY AUTOINCREMENT, container TEXT NOT NULL REFERENCES containers(id),
    kind TEXT NOT NULL, grams REAL NOT NULL, stock_after REAL NOT NULL, lot TEXT NOT NULL,
    operator TEXT NOT NULL, dose_id TEXT UNIQUE, time REAL NOT NULL, expires TEXT NOT NULL DEFAULT '',
    reason TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS container_changes (
    id INTEGER PRIMARY KEY AUTOINCREMENT, container TEXT NOT NULL REFERENCES containers(id),
    was TEXT NOT NULL, now TEXT, operator TEXT NOT NULL, reason TEXT NOT NULL, time REAL NOT NULL
);
{_CLAW_CALIBRATIONS}
"""
# How each kind of stock move changes the book: its grams out, in, signed already (a count), or
# none (a reassignment sets the stock the cell file gives).
_MOVE_SIGN = {"dispense": -1.0, "discard": -1.0, "retire": -1.0, "refill": 1.0, "count": 1.0, "reassign": 0.0}
# What a container is, as against what it holds: a record that differs from its file in any of
# these is not the container the devices and the simulator see.
IDENTITY = ("cell", "form", "medicine_code", "tag", "capacity_g", "shelf", "slot")


class Formulary:
    def __init__(self, path: str = ":memory:", data_dir: pathlib.Path = DATA_DIR,
                 clock: Callable[[], float] = time.time):
        self._open(path, data_dir, clock)
        with transaction(self._db):
            self._agree_with_files()
            self._check_containers()

    def _open(self, path: str, data_dir: pathlib.Path, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._path = path
        self._data_dir = pathlib.Path(data_dir)
        self.policy = load_policy(self._data_dir)
        medicines = _load_medicines(self._data_dir / "medicines.yaml")
        rules = _load_rules(self._data_dir / "incompatibilities.yaml")
        self._medicines = {med.code: med for med, _ in medicines}
        self._aliases = _aliases(medicines)
        self._rules = sorted(rules, key=lambda r: r.id)
        self._layout, self._packets = _load_cells(self._data_dir)
        self._db = open_database(path)
        self._db.executescript(f"BEGIN; {_SCHEMA} COMMIT;")
        with transaction(self._db):
            self._migrate()

    @classmethod
    def reassign(cls, path: str, container_ids: list[str], operator: str, reason: str,
                 data_dir: pathlib.Path = DATA_DIR, clock: Callable[[], float] = time.time) -> list[str]:
        """Record a deliberate change of containers, which a start refuses to take from the
        cell files: each one's record becomes what its file now says (another medicine in a
        gallipot: identity, stock and lot from the file), or, for one that no file has any
        more, it is retired (out of service, no stock). Its refills and doses stay on record,
        and so does the change itself (changes(): what it was, what it is, who, why, when), a
        stock move of kind "reassign" or "retire". Several at once for containers that trade
        tags. Run it with the master stopped and nothing of these containers left to
        dispense: a dose planned for the old medicine would be dispensed from the new one.
        Returns one line per container saying what changed."""
        formulary = cls.__new__(cls)  # opened without the start's comparison, which refuses
        formulary._open(path, data_dir, clock)
        try:
            with transaction(formulary._db):
                done = [formulary._reassign(cid, operator, reason) for cid in container_ids]
                formulary._check_containers()
            return done
        finally:
            formulary.close()

    def close(self) -> None:
        self._db.close()

    # --- medicines -----------------------------------------------------------------------

    def lookup(self, name: str) -> Medicine | None:
        """The medicine a prescriber's name, code, pinyin, Latin or Chinese name means."""
        code = self._aliases.get(normalise_name(name))
        return self._medicines[code] if code else None

    def suggest(self, name: str, limit: int = 3) -> list[Medicine]:
        """Medicines whose names are close to a name the formulary does not know."""
        key = normalise_name(name)
        if not key or len(key) > 64:  # SequenceMatcher is quadratic; long input is not a name
            return []
        codes = []
        for alias in difflib.get_close_matches(key, list(self._aliases), n=4 * limit, cutoff=0.6):
            if self._aliases[alias] not in codes:
                codes.append(self._aliases[alias])
        return [self.medicine(code) for code in codes[:limit]]

    def medicine(self, code: str) -> Medicine:
        return self._medicines[code]

    def medicines(self) -> list[Medicine]:
        return [self._medicines[code] for code in sorted(self._medicines)]

    def rules(self) -> list[Rule]:
        return list(self._rules)

    def rule_codes(self, names: tuple[str, ...]) -> set[str]:
        """Codes of the formulary medicines a rule group names (unknown names are skipped)."""
        return {m.code for m in map(self.lookup, names) if m is not None}

    # --- containers and stock ------------------------------------------------------------

    def containers(self, medicine_code: str | None = None, form: str | None = None) -> list[Container]:
        query, args = "SELECT * FROM containers WHERE retired IS NULL", []
        if medicine_code is not None:
            query += " AND medicine_code = ?"
            args.append(medicine_code)
        if form is not None:
            query += " AND form = ?"
            args.append(form)
        return [_container_from_row(r) for r in self._db.execute(query + " ORDER BY id", args)]

    def container(self, container_id: str) -> Container:
        """A container by id, also a retired one (a dose sent to it before may still end)."""
        row = self._db.execute("SELECT * FROM containers WHERE id = ?", (container_id,)).fetchone()
        if row is None:
            raise KeyError(container_id)
        return _container_from_row(row)

    def packets(self, cell: str) -> int | None:
        """How many packets a herb cell fills at once (its turntable's holders); None for a
        powder cell, whose bowl takes every dose."""
        return self._packets.get(cell)

    def stock(self, container_id: str) -> float:
        return self.container(container_id).stock_g

    def decrement(self, container_id: str, grams: float, dose_id: str) -> float:
        """Take a dispensed dose off the book stock; returns the stock left.

        Keyed by dose_id: recording the same dose twice (a retry after a restart) takes it off
        once. Book stock never goes below zero; a negative book would only mean the container
        held more than recorded."""
        if not (math.isfinite(grams) and grams >= 0):
            raise FormularyError(f"{container_id}: cannot take {grams!r} g off the stock")
        with transaction(self._db):
            if self._db.execute("SELECT 1 FROM stock_moves WHERE dose_id = ?", (dose_id,)).fetchone():
                return self.stock(container_id)
            left = max(0.0, self.stock(container_id) - grams)
            self._move(self.container(container_id), "dispense", grams, left, "", dose_id)
        return left

    def refill(self, container_id: str, grams: float, lot: str, operator: str, expires: str,
               medicine_code: str | None = None, emptied: bool = False) -> Container:
        """Add stock from a lot; records lot, its expiry date (YYYY-MM-DD, from its label), grams,
        operator and time. Powder poured on top of what is left mixes with it, so until the
        container has been emptied its lot names every lot it may hold ("LOT-1, LOT-2"), and so do
        the records of the doses taken from it, and it expires with the earliest of them.

        `emptied`: the operator emptied the container before pouring (to take out an expired or
        spoilt lot), so what the book says it held is written off (a stock move of kind
        "discard") and only the new lot is in it. A lot past its expiry date is refused."""
        with transaction(self._db):
            box = self._stocked(container_id, medicine_code)
            if not (math.isfinite(grams) and grams > 0):
                raise FormularyError(f"{container_id}: refill of {grams!r} g; it must be positive")
            if not lot.strip() or not operator.strip():
                raise FormularyError(f"{container_id}: a refill needs a lot and an operator")
            if LOT_SEPARATOR in lot:
                raise FormularyError(f"{container_id}: lot {lot!r} contains {LOT_SEPARATOR!r}, which "
                                     "separates the lots a container holds")
            expires = parse_expiry(expires, f"{container_id}: lot {lot!r}")
            if expires < self.today().isoformat():
                raise FormularyError(f"{container_id}: lot {lot} expired on {expires}; it may not go "
                                     "into the cell")
            kept = 0.0 if emptied else box.stock_g
            after = kept + grams
            if after > box.capacity_g + 1e-9:
                raise FormularyError(
                    f"{container_id}: {grams:g} g on top of {kept:g} g exceeds its "
                    f"{box.capacity_g:g} g capacity")
            if emptied and box.stock_g > 0.0:
                self._move(box, "discard", box.stock_g, 0.0, operator, None)
                box = dataclasses.replace(box, stock_g=0.0)
            held = [] if box.stock_g <= 0.0 else box.lot.split(LOT_SEPARATOR)
            lots = held if lot in held else held + [lot]
            dates = [expires] + ([box.expires] if held and box.expires else [])
            self._db.execute("UPDATE containers SET lot = ?, expires = ? WHERE id = ?",
                             (LOT_SEPARATOR.join(lots), min(dates), container_id))
            self._move(dataclasses.replace(box, lot=lot, expires=expires), "refill", grams, after, operator, None)
        return self.container(container_id)

    def count(self, container_id: str, grams: float, operator: str, reason: str,
              medicine_code: str | None = None) -> float:
        """An operator's stock count: the container holds `grams`, whatever the book said (a
        drawer the camera took for empty, a gallipot whose powder had bridged, a stock take). The
        book is set to it by a stock move of kind "count" whose grams are the difference (more
        found: positive), with the operator's reason. The lots and the expiry date stay: what is
        counted is what was there. Returns the book's stock before."""
        with transaction(self._db):
            box = self._stocked(container_id, medicine_code)
            if not operator.strip():
                raise FormularyError(f"{container_id}: a stock count needs an operator")
            if not reason.strip():
                raise FormularyError(f"{container_id}: a stock count needs a reason")
            if not (math.isfinite(grams) and 0.0 <= grams <= box.capacity_g + 1e-9):
                raise FormularyError(f"{container_id}: a count of {grams!r} g; it holds 0 to "
                                     f"{box.capacity_g:g} g")
            self._move(box, "count", grams - box.stock_g, grams, operator, None, reason)
        return box.stock_g

    def _stocked(self, container_id: str, medicine_code: str | None) -> Container:
        """The container an operator's stock change is for: in service, and holding
        `medicine_code` when the operator named one."""
        try:
            box = self.container(container_id)
        except KeyError:
            raise FormularyError(f"the formulary has no container {container_id!r}") from None
        if self._retired(container_id):
            raise FormularyError(f"{container_id} is retired: no cell file has it")
        if medicine_code is not None and medicine_code != box.medicine_code:
            raise FormularyError(f"{container_id} holds {box.medicine_code}, not {medicine_code}")
        return box

    def refills(self, container_id: str | None = None) -> list[dict]:
        query = ("SELECT container, grams, stock_after, lot, expires, operator, time FROM stock_moves"
                 " WHERE kind = 'refill'")
        args = ()
        if container_id is not None:
            query += " AND container = ?"
            args = (container_id,)
        return [dict(r) for r in self._db.execute(query + " ORDER BY id", args)]

    def stock_card(self, container_id: str, last: int = 0) -> list[dict]:
        """The container's stock card: each move of its book stock, oldest first (the latest
        `last` only, unless 0), with `change_g` signed (+ into the book, - out of it; 0 for a
        reassignment, whose `stock_after` is what the cell file set). KeyError for a container
        the formulary never had."""
        self.container(container_id)
        rows = self._db.execute(  # SQLite's LIMIT -1: no limit
            "SELECT * FROM (SELECT id, kind, grams, stock_after, lot, expires, operator, dose_id, reason, time"
            " FROM stock_moves WHERE container = ? ORDER BY id DESC LIMIT ?) ORDER BY id", (container_id, last or -1))
        return [dict(r, change_g=_MOVE_SIGN[r["kind"]] * r["grams"]) for r in rows]

    def today(self) -> datetime.date:
        """The pharmacy's date, by the formulary's clock (the day a lot's expiry is judged by)."""
        return datetime.date.fromtimestamp(self._clock())

    def low_stock(self) -> list[Container]:
        return [_container_from_row(r) for r in self._db.execute(
            "SELECT * FROM containers WHERE retired IS NULL AND stock_g <= low_threshold_g ORDER BY id")]

    def changes(self, container_id: str | None = None) -> list[dict]:
        """The containers' recorded changes (reassign): was and now as Container fields (now
        None for a retired one), operator, reason, time."""
        query, args = "SELECT container, was, now, operator, reason, time FROM container_changes", ()
        if container_id is not None:
            query, args = query + " WHERE container = ?", (container_id,)
        return [dict(r, was=json.loads(r["was"]), now=json.loads(r["now"]) if r["now"] else None)
                for r in self._db.execute(query + " ORDER BY id", args)]

    # --- learned device state ------------------------------------------------------------

    def get_claw_calibration(self, herb_code: str, method: str | None = None) -> tuple[str, dict] | None:
        """(method, params) of the claw width model for a herb by that method, or, with no
        method named, the one stored last; None if there is none."""
        query, args = "SELECT method, params FROM claw_calibrations WHERE herb_code = ?", [herb_code]
        if method is not None:
            query += " AND method = ?"
            args.append(method)
        row = self._db.execute(query + " ORDER BY updated DESC, rowid DESC LIMIT 1", args).fetchone()
        return (row["method"], json.loads(row["params"])) if row else None

    def set_claw_calibration(self, herb_code: str, method: str, params: dict) -> None:
        """Store a herb's model for one method; the other methods' models stay."""
        self.medicine(herb_code)
        with transaction(self._db):
            self._db.execute(
                "INSERT OR REPLACE INTO claw_calibrations (herb_code, method, params, updated)"
                " VALUES (?, ?, ?, ?)", (herb_code, method, json.dumps(params), self._clock()))

    # --- internals -----------------------------------------------------------------------

    def _move(self, box: Container, kind, grams, after, operator, dose_id, reason="") -> None:
        """Set the stock of `box` to `after` and record the move of its lot (and expiry)."""
        self._db.execute("UPDATE containers SET stock_g = ? WHERE id = ?", (after, box.id))
        self._db.execute(
            "INSERT INTO stock_moves (container, kind, grams, stock_after, lot, operator, dose_id,"
            " time, expires, reason) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (box.id, kind, grams, after, box.lot, operator, dose_id, self._clock(), box.expires, reason))

    def _migrate(self) -> None:
        """Bring a database of an earlier version to this schema, keeping what it holds."""
        columns = {r["name"] for r in self._db.execute("PRAGMA table_info(containers)")}
        if "retired" not in columns:
            self._db.execute("ALTER TABLE containers ADD COLUMN retired REAL")
        if "expires" not in columns:  # lots recorded before expiry dates were: none known
            self._db.execute("ALTER TABLE containers ADD COLUMN expires TEXT NOT NULL DEFAULT ''")
        moves = {r["name"] for r in self._db.execute("PRAGMA table_info(stock_moves)")}
        if "expires" not in moves:
            self._db.execute("ALTER TABLE stock_moves ADD COLUMN expires TEXT NOT NULL DEFAULT ''")
        if "reason" not in moves:  # moves recorded before stock counts were: none gave one
            self._db.execute("ALTER TABLE stock_moves ADD COLUMN reason TEXT NOT NULL DEFAULT ''")
        keys = [r["name"] for r in self._db.execute("PRAGMA table_info(claw_calibrations)") if r["pk"]]
        if keys == ["herb_code"]:
            # One row per herb: each row is kept under the method it was stored for (its
            # method column, else the method its model names).
            rows = self._db.execute("SELECT * FROM claw_calibrations").fetchall()
            self._db.execute("DROP TABLE claw_calibrations")
            self._db.execute(_CLAW_CALIBRATIONS)
            for row in rows:
                method = row["method"] or json.loads(row["params"]).get("method", "")
                self._db.execute("INSERT INTO claw_calibrations VALUES (?, ?, ?, ?)",
                                 (row["herb_code"], method, row["params"], row["updated"]))

    def _agree_with_files(self) -> None:
        """Add the containers new in the cell files, let the others' thresholds and colour ranges
        follow them, and refuse a record that is not what its file (or no file) says."""
        stored = {row["id"]: row for row in self._db.execute("SELECT * FROM containers")}
        problems = []
        for cid, (source, box) in self._layout.items():
            row = stored.get(cid)
            if row is None:
                self._insert(box)
            elif row["retired"] is not None:
                problems.append(f"{cid}: {source} has it ({_describe(box)}); the database has it "
                                f"retired since {minute(row['retired'])}")
            elif differences := _differences(box, _container_from_row(row)):
                problems.append(f"{cid}: " + "; ".join(
                    f"{field} {theirs!r} in {source}, {ours!r} in the database"
                    for field, theirs, ours in differences))
            else:
                self._db.execute("UPDATE containers SET low_threshold_g = ?, hsv = ? WHERE id = ?",
                                 (box.low_threshold_g, _hsv_json(box), cid))
        for cid, row in stored.items():
            if cid not in self._layout and row["retired"] is None:
                problems.append(f"{cid}: in the database ({_describe(_container_from_row(row))}, "
                                f"{row['stock_g']:g} g) but in no cell file")
        if problems:
            raise FormularyError(
                f"the cell files in {self._data_dir} disagree with the formulary database "
                f"{self._path} on {len(problems)} container(s):\n  " + "\n  ".join(problems) + "\n"
                "The database records what each container holds and what was dispensed from it; "
                "the devices and the simulator read the files. If a file is wrong, correct it. If "
                "the container was changed (another medicine in it, taken out of the cell), "
                "record the change with the master stopped and nothing left to dispense from it: "
                "python -m dispense_tools.cli reassign-container CONTAINER... --operator ID "
                "--reason TEXT --state-dir DIR --data-dir DIR (Formulary.reassign). It takes the "
                "container's identity and stock from its file, or retires one that no file has, "
                "and keeps its refills and history. Do not delete the database: that loses them.")

    def _reassign(self, container_id: str, operator: str, reason: str) -> str:
        if not operator.strip() or not reason.strip():
            raise FormularyError(f"{container_id}: a reassignment needs an operator and a reason")
        row = self._db.execute("SELECT * FROM containers WHERE id = ?", (container_id,)).fetchone()
        if row is None:
            raise FormularyError(f"{container_id} is not in the formulary database {self._path}; a "
                                 "container new in the cell files is added at the next start")
        was = _container_from_row(row)
        source, box = self._layout.get(container_id, (None, None))
        if box is None:
            if row["retired"] is not None:
                raise FormularyError(f"{container_id} was retired on {minute(row['retired'])} already")
            self._db.execute("UPDATE containers SET retired = ? WHERE id = ?", (self._clock(), container_id))
            self._move(was, "retire", was.stock_g, 0.0, operator, None)
            change = f"{container_id} retired ({_describe(was)}, {was.stock_g:g} g of lot {was.lot})"
        else:
            if row["retired"] is None and not _differences(box, was):
                raise FormularyError(f"{container_id} is already what {source} says; stock is added "
                                     "with a refill")
            # The same medicine still in it (a new tag, another capacity): what is left of it is
            # the database's record, not the file's seed figure.
            if row["retired"] is None and box.medicine_code == was.medicine_code:
                box = dataclasses.replace(box, stock_g=was.stock_g, lot=was.lot, expires=was.expires)
            if box.stock_g > box.capacity_g:
                raise FormularyError(f"{container_id} holds {box.stock_g:g} g by the database, more than the "
                                     f"{box.capacity_g:g} g {source} gives it")
            self._db.execute(
                "UPDATE containers SET cell = ?, form = ?, medicine_code = ?, tag = ?, shelf = ?,"
                " slot = ?, capacity_g = ?, low_threshold_g = ?, lot = ?, hsv = ?, retired = NULL,"
                " expires = ? WHERE id = ?", (box.cell, box.form, box.medicine_code, box.tag, box.shelf,
                                              box.slot, box.capacity_g, box.low_threshold_g, box.lot,
                                              _hsv_json(box), box.expires, container_id))
            self._move(box, "reassign", box.stock_g, box.stock_g, operator, None)
            change = (f"{container_id}: {_describe(was)}, {was.stock_g:g} g -> {_describe(box)}, "
                      f"{box.stock_g:g} g of lot {box.lot} ({source})")
        self._db.execute(
            "INSERT INTO container_changes (container, was, now, operator, reason, time)"
            " VALUES (?, ?, ?, ?, ?, ?)",
            (container_id, json.dumps(dataclasses.asdict(was)),
             json.dumps(dataclasses.asdict(box)) if box else None, operator, reason, self._clock()))
        return change

    def _retired(self, container_id: str) -> bool:
        row = self._db.execute("SELECT retired FROM containers WHERE id = ?", (container_id,)).fetchone()
        return row is not None and row["retired"] is not None

    def _insert(self, box: Container) -> None:
        self._db.execute(
            "INSERT INTO containers (id, cell, form, medicine_code, tag, shelf, slot,"
            " capacity_g, stock_g, low_threshold_g, lot, hsv, expires) VALUES"
            " (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (box.id, box.cell, box.form, box.medicine_code, box.tag, box.shelf, box.slot,
             box.capacity_g, box.stock_g, box.low_threshold_g, box.lot, _hsv_json(box), box.expires))

    def _check_containers(self) -> None:
        tags = set()
        for box in self.containers():
            try:
                med = self.medicine(box.medicine_code)
            except KeyError:
                raise FormularyError(f"{box.id}: unknown medicine {box.medicine_code}") from None
            if box.form not in med.forms:
                raise FormularyError(f"{box.id}: {med.code} is not supplied as {box.form}")
            if box.tag in tags:
                raise FormularyError(f"{box.id}: tag {box.tag} is used twice")
            tags.add(box.tag)


def claw_calibration_params(method: str, params_json: str, coefficients, r_squared: float) -> dict:
    """The claw width model to store from a ClawCalibration's fields: its params_json, or for the
    paper's eq. 2 (least squares, refinement) its coefficients w = a g + b alone. Raises
    ValueError naming the problem for one the claw cell could not load
    (claw_cell_node.calibration.model_from_dict): stored, it would fail every packet of the herb."""
    if method not in CLAW_METHODS:
        raise ValueError(f"unknown claw calibration method {method!r} (methods: {', '.join(CLAW_METHODS)})")
    if params_json:
        try:
            params = json.loads(params_json)
        except json.JSONDecodeError as exc:
            raise ValueError(f"params_json is not JSON: {exc}") from None
    elif method in ("least_squares", "refinement") and len(coefficients) == 2:
        params = {"method": method, "a": float(coefficients[0]), "b": float(coefficients[1]), "r2": r_squared}
    else:
        raise ValueError(f"a {method} calibration needs its model in params_json")
    if not isinstance(params, dict) or params.get("method") != method:
        raise ValueError(f"params_json is not a {method} model (its method: "
                         f"{params.get('method') if isinstance(params, dict) else None!r})")
    try:
        model_from_dict(params)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"params_json is no {method} model the claw cell can use: {exc!r}") from None
    return params


def _read_yaml(path: pathlib.Path):
    with open(path, encoding="utf-8") as f:
        return yaml.load(f, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def _load_medicines(path: pathlib.Path) -> list[tuple[Medicine, tuple[str, ...]]]:
    """Medicines with the extra spellings their entries list."""
    out = []
    for entry in _read_yaml(path)["medicines"]:
        code = entry["code"]
        low, high = (float(x) for x in entry["dose_g"])
        med = Medicine(
            code=code, english=entry["english"], zh_hant=entry["zh_hant"],
            zh_hans=entry["zh_hans"], pinyin=entry["pinyin"], latin=entry["latin"],
            forms=tuple(entry["forms"]), dose_min_g=low, dose_max_g=high,
            dose_source=entry["dose_source"], toxicity=entry["toxicity"],
            granule_ratio=float(entry["granule_ratio"]) if "granule_ratio" in entry else None,
            note=entry.get("note") or "")
        if not 0 < low <= high:
            raise FormularyError(f"{code}: dose range {low}-{high} g is not a range")
        if med.toxicity not in TOXICITY:
            raise FormularyError(f"{code}: unknown toxicity {med.toxicity!r}")
        if not set(med.forms) <= set(FORMS):
            raise FormularyError(f"{code}: unknown form in {med.forms}")
        if not med.dose_source.strip():
            raise FormularyError(f"{code}: dose range has no source")
        out.append((med, tuple(entry.get("aliases") or ())))
    return out


def _aliases(medicines: list[tuple[Medicine, tuple[str, ...]]]) -> dict[str, str]:
    """Every accepted spelling, normalised, to its code; a spelling meaning two medicines is
    a data error, because the cell could dispense the wrong one."""
    table: dict[str, str] = {}
    for med, extra in medicines:
        for name in (med.code, med.english, med.zh_hant, med.zh_hans, med.pinyin, med.latin, *extra):
            key = normalise_name(name)
            if table.get(key, med.code) != med.code:
                raise FormularyError(f"name {name!r} means both {table[key]} and {med.code}")
            table[key] = med.code
    return table


def _load_rules(path: pathlib.Path) -> list[Rule]:
    rules = []
    for entry in _read_yaml(path)["rules"]:
        rule = Rule(entry["id"], entry["family"], entry["title"], tuple(entry["a"]),
                    tuple(entry["b"]), entry["source"])
        if ":" in rule.id or not rule.a or not rule.b or rule.family not in RULE_FAMILIES:
            raise FormularyError(f"rule {rule.id!r}: needs an id without ':', a family of "
                                 f"{RULE_FAMILIES} and two groups")
        rules.append(rule)
    return rules


def cell_files(data_dir: pathlib.Path) -> list[pathlib.Path]:
    """The cells' layout files: powder_cell.yaml and herb_cell.yaml, then any further cells of
    a pharmacy (powder_cell_b.yaml, herb_cell_2.yaml, ...), each with its own `cell` name and
    device `namespace`."""
    return sorted(data_dir.glob("powder_cell*.yaml")) + sorted(data_dir.glob("herb_cell*.yaml"))


# assumption: the example cell's turntable has eight packet holders (sim_hardware/claw_firmware.py)
DEFAULT_PACKETS = 8


def cell_packets(doc: dict, name: str) -> int:
    """A herb cell file's packet holders (`packets`); `name` names the file in the error."""
    n = doc.get("packets", DEFAULT_PACKETS)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise FormularyError(f"{name}: packets {n!r} must be a whole number of packet holders, 1 or more")
    return n


def _load_cells(data_dir: pathlib.Path) -> tuple[dict[str, tuple[str, Container]], dict[str, int]]:
    """From the cell files: every container by id, with the name of the file it is in; and each
    herb cell's packet holders, by cell name."""
    layout: dict[str, tuple[str, Container]] = {}
    packets: dict[str, int] = {}
    for path in cell_files(data_dir):
        doc = _read_yaml(path)
        for box in _load_containers(doc):
            if box.id in layout:
                raise FormularyError(f"{box.id} is in both {layout[box.id][0]} and {path.name} of "
                                     f"{data_dir}: give each further cell a namespace of its own")
            layout[box.id] = (path.name, box)
        if doc["form"] == "raw_herbs":
            packets[doc["cell"]] = cell_packets(doc, path.name)
    return layout, packets


def _differences(listed: Container, recorded: Container) -> list[tuple[str, object, object]]:
    """(field, the file's value, the database's value) for each part of the identity that differs."""
    return [(field, getattr(listed, field), getattr(recorded, field)) for field in IDENTITY
            if getattr(listed, field) != getattr(recorded, field)]


def _describe(box: Container) -> str:
    return f"{box.medicine_code}, tag {box.tag}"


def _hsv_json(box: Container) -> str | None:
    return json.dumps(box.hsv) if box.hsv is not None else None


def _load_containers(doc: dict) -> list[Container]:
    cell, form = doc["cell"], doc["form"]
    prefix = doc.get("namespace", "").strip("/")
    prefix = prefix + "/" if prefix else ""
    out = []
    for entry in doc.get("gallipots", []):
        out.append(_container(entry, f"{prefix}shelf_{entry['shelf']}/slot_{entry['slot']}", cell,
                              form, entry["shelf"], entry["slot"], None))
    for entry in doc.get("drawers", []):
        hsv = tuple((tuple(box["lo"]), tuple(box["hi"])) for box in entry["hsv"])
        out.append(_container(entry, prefix + entry["id"], cell, form, None, None, hsv))
    return out


def _container(entry, container_id, cell, form, shelf, slot, hsv) -> Container:
    box = Container(id=container_id, cell=cell, form=form, medicine_code=entry["medicine"],
                    tag=entry["tag"], shelf=shelf, slot=slot,
                    capacity_g=float(entry["capacity_g"]), stock_g=float(entry["stock_g"]),
                    low_threshold_g=float(entry["low_threshold_g"]), lot=entry["lot"], hsv=hsv,
                    expires=parse_expiry(str(entry["expires"]), container_id) if "expires" in entry else "")
    if not 0 <= box.stock_g <= box.capacity_g:
        raise FormularyError(f"{container_id}: stock {box.stock_g} g outside 0..{box.capacity_g} g")
    return box


def _container_from_row(row) -> Container:
    hsv = json.loads(row["hsv"]) if row["hsv"] else None
    return Container(
        id=row["id"], cell=row["cell"], form=row["form"], medicine_code=row["medicine_code"],
        tag=row["tag"], shelf=row["shelf"], slot=row["slot"], capacity_g=row["capacity_g"],
        stock_g=row["stock_g"], low_threshold_g=row["low_threshold_g"], lot=row["lot"],
        hsv=tuple((tuple(lo), tuple(hi)) for lo, hi in hsv) if hsv else None, expires=row["expires"])


def parse_expiry(text: str, what: str) -> str:
    """A lot's expiry date as YYYY-MM-DD; raises FormularyError naming `what` for anything else."""
    try:
        return datetime.date.fromisoformat(text.strip()).isoformat()
    except ValueError:
        raise FormularyError(f"{what}: expiry date {text[:40]!r} is not a date as YYYY-MM-DD") from None
