"""Crash-safe dose ledger: what was asked, what was planned, what each device delivered.

Every change is one SQLite transaction in WAL mode with synchronous=FULL, so after a power
cut or a killed process the ledger holds either the whole change or none of it.

Dose life cycle, keyed by dose_id "<prescription_id>/<item>/<packet>/<part>":

    planned --dispatch()--> dispatched --record()--> done | failed

A dose still `dispatched` after a restart went to a device but its result never reached the
ledger. `unresolved()` lists those; the master sends each again under the same dose_id, and the
device answers a dose_id it has run from its journal with that run's outcome instead of
dispensing it twice (master_node.dispatcher.Dispatcher.resume). A `failed` dose is final; a
make-up dose gets a new part number.
"""
import dataclasses
import json
import sqlite3
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterable, Mapping

# DoseRecord.outcome, as dispense_msgs/msg/DoseRecord.msg numbers them.
OUTCOME_OK = 0
OUTCOME_OUT_OF_TOLERANCE = 1
OUTCOME_FAILED = 2
OUTCOME_CANCELLED = 3
OUTCOMES = (OUTCOME_OK, OUTCOME_OUT_OF_TOLERANCE, OUTCOME_FAILED, OUTCOME_CANCELLED)

PRESCRIPTION_STATES = ("queued", "accepted", "rejected", "in_progress", "done", "failed")


class LedgerError(Exception):
    """A change the dose life cycle does not allow, or a reference to an unknown row."""


class DatabaseFileError(Exception):
    """A database file that cannot be opened or is damaged; the message names it."""


@dataclasses.dataclass
class DoseRecord:
    """One weighed dose: the audit record (mirrors dispense_msgs/msg/DoseRecord.msg)."""

    dose_id: str
    prescription_id: str
    item_index: int
    packet_index: int
    medicine: str
    container: str
    device: str
    target_g: float
    measured_g: float
    tolerance_g: float
    within_tolerance: bool
    outcome: int
    true_g: float | None = None  # simulation ground truth; None on a real cell
    container_tag: str = ""
    lot: str = ""
    grasps: int = 0
    discharge_time_s: float = 0.0
    fine_from_s: float = 0.0
    device_time_s: float = 0.0
    start: float = 0.0
    end: float = 0.0
    error_code: int = 0
    error_text: str = ""


_RECORD_FIELDS = [f.name for f in dataclasses.fields(DoseRecord)]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS prescriptions (
    id TEXT PRIMARY KEY,
    received TEXT NOT NULL,
    state TEXT NOT NULL,
    reason TEXT NOT NULL DEFAULT '',
    created REAL NOT NULL,
    updated REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS rejections (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    prescription_id TEXT NOT NULL,
    received TEXT NOT NULL,
    reason TEXT NOT NULL,
    time REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS doses (
    dose_id TEXT PRIMARY KEY,
    prescription_id TEXT NOT NULL REFERENCES prescriptions(id),
    seq INTEGER NOT NULL,
    item_index INTEGER NOT NULL,
    packet_index INTEGER NOT NULL,
    part INTEGER NOT NULL,
    medicine TEXT NOT NULL,
    container TEXT NOT NULL,
    target_g REAL NOT NULL,
    tolerance_g REAL NOT NULL,
    goal TEXT NOT NULL,
    state TEXT NOT NULL,
    updated REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS doses_by_state ON doses(state, prescription_id, seq);
CREATE TABLE IF NOT EXISTS dose_transitions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    dose_id TEXT NOT NULL REFERENCES doses(dose_id),
    from_state TEXT NOT NULL,
    to_state TEXT NOT NULL,
    time REAL NOT NULL,
    note TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS dose_records (
    dose_id TEXT PRIMARY KEY REFERENCES doses(dose_id),
    prescription_id TEXT NOT NULL,
    item_index INTEGER NOT NULL,
    packet_index INTEGER NOT NULL,
    medicine TEXT NOT NULL,
    container TEXT NOT NULL,
    device TEXT NOT NULL,
    target_g REAL NOT NULL,
    measured_g REAL NOT NULL,
    tolerance_g REAL NOT NULL,
    within_tolerance INTEGER NOT NULL,
    outcome INTEGER NOT NULL,
    true_g REAL,
    container_tag TEXT NOT NULL,
    lot TEXT NOT NULL,
    grasps INTEGER NOT NULL,
    discharge_time_s REAL NOT NULL,
    fine_from_s REAL NOT NULL DEFAULT 0,
    device_time_s REAL NOT NULL,
    start REAL NOT NULL,
    "end" REAL NOT NULL,
    error_code INTEGER NOT NULL,
    error_text TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS mixing_bowls (
    cell TEXT NOT NULL,
    prescription_id TEXT NOT NULL,
    began REAL NOT NULL,
    ready REAL,
    exchanged REAL,
    operator_id TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (cell, prescription_id)
);
CREATE TABLE IF NOT EXISTS operator_requests (
    request_id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    operator_id TEXT NOT NULL,
    received TEXT NOT NULL,
    accepted INTEGER NOT NULL,
    message TEXT NOT NULL,
    created REAL NOT NULL
);
"""


def open_database(path: str) -> sqlite3.Connection:
    """Open an SQLite file for crash-safe use: WAL journal, fsync on every commit.

    Autocommit mode: writers open their own transactions with `transaction()`. The
    connection may be created in one thread and used in another, but by one at a time.
    A file that is not a database, is damaged or cannot be opened raises DatabaseFileError
    naming it (SQLite's own message does not say which file).
    """
    try:
        db = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
        db.row_factory = sqlite3.Row
        db.execute("PRAGMA journal_mode=WAL")
        db.execute("PRAGMA synchronous=FULL")
        db.execute("PRAGMA foreign_keys=ON")
    except sqlite3.DatabaseError as exc:
        raise DatabaseFileError(
            f"cannot use the database {path}: {exc}. If it is damaged, move it aside and restore it "
            "from a backup (the device journals and the bags hold every dose too); if its folder is "
            "read-only or the disk full, make room or choose a state_dir that can be written") from exc
    return db


@contextmanager
def transaction(db: sqlite3.Connection):
    """One atomic change: committed whole on success, rolled back on any exception. Inside an
    open transaction it is part of that one, which commits (or rolls back) everything."""
    if db.in_transaction:
        yield db
        return
    db.execute("BEGIN IMMEDIATE")
    try:
        yield db
    except BaseException:
        db.execute("ROLLBACK")
        raise
    db.execute("COMMIT")


def _as_mapping(goal: Any) -> dict:
    if dataclasses.is_dataclass(goal):
        return dataclasses.asdict(goal)
    return dict(goal)


class Ledger:
    def __init__(self, path: str, clock: Callable[[], float] = time.time):
        self._clock = clock
        self._db = open_database(path)
        self._db.executescript(f"BEGIN; {_SCHEMA} COMMIT;")
        columns = {row["name"] for row in self._db.execute("PRAGMA table_info(dose_records)")}
        if "fine_from_s" not in columns:  # a ledger made before the switch was recorded
            self._db.execute("ALTER TABLE dose_records ADD COLUMN fine_from_s REAL NOT NULL DEFAULT 0")

    def close(self) -> None:
        self._db.close()

    # --- operator requests (refill, calibrate) ----------------------------------------------

    def atomic(self):
        """Several ledger changes as one transaction: one commit, one fsync."""
        return transaction(self._db)

    def knows_request(self, request_id: str) -> bool:
        row = self._db.execute("SELECT 1 FROM operator_requests WHERE request_id = ?", (request_id,))
        return row.fetchone() is not None

    def add_request(self, request_id: str, kind: str, operator_id: str, received: Mapping,
                    accepted: bool, message: str) -> bool:
        """Keep an operator request and its answer. False (and no change) if the id is known."""
        text = json.dumps(received, ensure_ascii=False, sort_keys=True, default=str)
        with transaction(self._db):
            cur = self._db.execute(
                "INSERT OR IGNORE INTO operator_requests (request_id, kind, operator_id, received,"
                " accepted, message, created) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (request_id, kind, operator_id, text, int(accepted), message, self._clock()))
        return cur.rowcount == 1

    def answer_request(self, request_id: str, accepted: bool, message: str) -> None:
        """The answer to a request kept before it was acted on (add_request)."""
        with transaction(self._db):
            self._db.execute("UPDATE operator_requests SET accepted = ?, message = ? WHERE request_id = ?",
                             (int(accepted), message, request_id))

    def requests(self, kind: str | None = None) -> list[dict]:
        sql, args = "SELECT * FROM operator_requests", ()
        if kind is not None:
            sql, args = sql + " WHERE kind = ?", (kind,)
        return [dict(r) for r in self._db.execute(sql + " ORDER BY created", args)]

    # --- mixing bowls ---------------------------------------------------------------------

    def bowl_begun(self, cell: str, prescription_id: str) -> None:
        """A prescription's first dose is going to a powder cell: the cell's bowl is now its."""
        with transaction(self._db):
            self._db.execute("INSERT OR IGNORE INTO mixing_bowls (cell, prescription_id, began) VALUES (?, ?, ?)",
                             (cell, prescription_id, self._clock()))

    def bowl_unused(self, prescription_id: str) -> bool:
        """No dose of the prescription reached a device after all (each sent one was withdrawn):
        the bowl is not its. False if it had none, or it is ready already."""
        with transaction(self._db):
            cur = self._db.execute("DELETE FROM mixing_bowls WHERE prescription_id = ? AND ready IS NULL",
                                   (prescription_id,))
        return cur.rowcount > 0

    def bowl_ready(self, prescription_id: str) -> str | None:
        """The prescription has ended: its bowl waits to be taken away. Returns the cell it is
        on, or None if no dose of the prescription went to a cell (no bowl holds any of it)."""
        with transaction(self._db):
            self._db.execute("UPDATE mixing_bowls SET ready = ? WHERE prescription_id = ? AND ready IS NULL",
                             (self._clock(), prescription_id))
        row = self._db.execute("SELECT cell FROM mixing_bowls WHERE prescription_id = ? AND exchanged IS NULL",
                               (prescription_id,)).fetchone()
        return row["cell"] if row else None

    def bowl_exchanged(self, cell: str, prescription_id: str, operator_id: str) -> bool:
        """An operator took the bowl away and put a clean one on the lift. False if that bowl
        was not waiting."""
        with transaction(self._db):
            cur = self._db.execute(
                "UPDATE mixing_bowls SET exchanged = ?, operator_id = ? WHERE cell = ? AND prescription_id = ?"
                " AND ready IS NOT NULL AND exchanged IS NULL", (self._clock(), operator_id, cell, prescription_id))
        return cur.rowcount == 1

    def bowls_waiting(self) -> dict[str, str]:
        """Per powder cell, the prescription whose bowl waits to be taken away (the oldest, if
        ever more than one)."""
        waiting: dict[str, str] = {}
        for r in self._db.execute("SELECT cell, prescription_id FROM mixing_bowls"
                                  " WHERE ready IS NOT NULL AND exchanged IS NULL ORDER BY ready"):
            waiting.setdefault(r["cell"], r["prescription_id"])
        return waiting

    def last_exchanges(self) -> list[dict]:
        """Per cell, its latest confirmed bowl (packets) exchange: cell, prescription_id,
        operator_id, exchanged (the ledger's time)."""
        rows = self._db.execute("SELECT cell, prescription_id, operator_id, MAX(exchanged) AS exchanged"
                                " FROM mixing_bowls WHERE exchanged IS NOT NULL GROUP BY cell ORDER BY cell")
        return [dict(r) for r in rows]

    def bowls(self) -> list[dict]:
        return [dict(r) for r in self._db.execute("SELECT * FROM mixing_bowls ORDER BY began")]

    # --- prescriptions -------------------------------------------------------------------

    def knows(self, prescription_id: str) -> bool:
        row = self._db.execute("SELECT 1 FROM prescriptions WHERE id = ?", (prescription_id,))
        return row.fetchone() is not None

    def holds(self, prescription_id: str) -> bool:
        """The id belongs to an order the cell accepted: a rejected one may be sent again."""
        row = self._db.execute("SELECT 1 FROM prescriptions WHERE id = ? AND state != 'rejected'",
                               (prescription_id,))
        return row.fetchone() is not None

    def add_prescription(self, prescription_id: str, received: Mapping, state: str = "queued",
                         reason: str = "") -> bool:
        """Store a prescription as received. An id the ledger holds (holds()) is left as it was
        (False); one rejected before is stored afresh, its earlier rejections kept in
        rejections(). A rejected prescription is added to rejections() too."""
        _check_state(state, PRESCRIPTION_STATES)
        now = self._clock()
        text = json.dumps(received, ensure_ascii=False, sort_keys=True, default=str)
        with transaction(self._db):
            # Stored afresh, not updated in place: the row's place (rowid) is the order the
            # prescriptions came in, which the wall clock can step back on.
            self._db.execute("DELETE FROM prescriptions WHERE id = ? AND state = 'rejected'", (prescription_id,))
            cur = self._db.execute(
                "INSERT OR IGNORE INTO prescriptions (id, received, state, reason, created, updated)"
                " VALUES (?, ?, ?, ?, ?, ?)", (prescription_id, text, state, reason, now, now))
            if cur.rowcount == 1 and state == "rejected":
                self._db.execute("INSERT INTO rejections (prescription_id, received, reason, time)"
                                 " VALUES (?, ?, ?, ?)", (prescription_id, text, reason, now))
        return cur.rowcount == 1

    def rejections(self, prescription_id: str | None = None) -> list[dict]:
        """Every rejection, oldest first, with the prescription as received then."""
        sql, args = "SELECT * FROM rejections", ()
        if prescription_id is not None:
            sql, args = sql + " WHERE prescription_id = ?", (prescription_id,)
        rows = self._db.execute(sql + " ORDER BY id", args)
        return [dict(r, received=json.loads(r["received"])) for r in rows]

    def set_prescription_state(self, prescription_id: str, state: str, reason: str = "") -> None:
        _check_state(state, PRESCRIPTION_STATES)
        with transaction(self._db):
            cur = self._db.execute(
                "UPDATE prescriptions SET state = ?, reason = ?, updated = ? WHERE id = ?",
                (state, reason, self._clock(), prescription_id))
            if cur.rowcount != 1:
                raise LedgerError(f"unknown prescription {prescription_id!r}")

    def prescription(self, prescription_id: str) -> dict | None:
        row = self._db.execute("SELECT * FROM prescriptions WHERE id = ?",
                               (prescription_id,)).fetchone()
        return _prescription_dict(row) if row else None

    def prescriptions(self, state: str | None = None) -> list[dict]:
        """In the order they came (accepted ones by when they were accepted)."""
        if state is None:
            rows = self._db.execute("SELECT * FROM prescriptions ORDER BY rowid")
        else:
            rows = self._db.execute("SELECT * FROM prescriptions WHERE state = ? ORDER BY rowid", (state,))
        return [_prescription_dict(r) for r in rows]

    def for_patient(self, patient: str, within_s: float) -> list[dict]:
        """The prescriptions of `patient` stored in the last `within_s` seconds and not rejected,
        oldest first: id, age_s (seconds since it was stored), and the codes of the medicines
        its doses are of."""
        now = self._clock()
        rows = self._db.execute(
            "SELECT id, created FROM prescriptions WHERE created >= ? AND state != 'rejected'"
            " AND json_extract(received, '$.patient') = ? ORDER BY rowid",
            (now - within_s, patient)).fetchall()
        return [{"id": pid, "age_s": now - created,
                 "medicines": {m for (m,) in self._db.execute(
                     "SELECT DISTINCT medicine FROM doses WHERE prescription_id = ?", (pid,))}}
                for pid, created in rows]

    # --- planned doses -------------------------------------------------------------------

    def add_doses(self, prescription_id: str, goals: Iterable[Any]) -> int:
        """Plan doses (dataclasses or mappings with dose_id, item_index, packet_index, part,
        medicine_code, container, target_g, tolerance_g). A dose_id already planned is left
        as it is, so planning the same prescription again after a restart changes nothing.
        Returns how many doses are new."""
        rows = [_as_mapping(g) for g in goals]
        now = self._clock()
        added = 0
        with transaction(self._db):
            if not self._db.execute("SELECT 1 FROM prescriptions WHERE id = ?",
                                    (prescription_id,)).fetchone():
                raise LedgerError(f"unknown prescription {prescription_id!r}")
            (seq,) = self._db.execute("SELECT COUNT(*) FROM doses WHERE prescription_id = ?",
                                      (prescription_id,)).fetchone()
            for goal in rows:
                cur = self._db.execute(
                    "INSERT OR IGNORE INTO doses (dose_id, prescription_id, seq, item_index,"
                    " packet_index, part, medicine, container, target_g, tolerance_g, goal,"
                    " state, updated) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, 'planned', ?)",
                    (goal["dose_id"], prescription_id, seq, goal["item_index"],
                     goal["packet_index"], goal["part"], goal["medicine_code"],
                     goal["container"], goal["target_g"], goal["tolerance_g"],
                     json.dumps(goal, ensure_ascii=False, sort_keys=True), now))
                if cur.rowcount == 1:
                    self._transition(goal["dose_id"], "", "planned", now, "")
                    seq += 1
                    added += 1
        return added

    def replan(self, prescription_id: str, goals: Iterable[Any], note: str) -> None:
        """Give a prescription's doses new containers (it moved to another cell) before any
        was dispatched; the same dose ids, each move kept as a transition with the note."""
        rows = [_as_mapping(g) for g in goals]
        now = self._clock()
        with transaction(self._db):
            planned = {r[0]: r[1] for r in self._db.execute(
                "SELECT dose_id, state FROM doses WHERE prescription_id = ?", (prescription_id,))}
            if set(planned) != {g["dose_id"] for g in rows} or set(planned.values()) != {"planned"}:
                raise LedgerError(f"{prescription_id}: only a prescription whose doses are all "
                                  "planned, and the same doses, can be planned again")
            for goal in rows:
                self._db.execute(
                    "UPDATE doses SET container = ?, goal = ?, updated = ? WHERE dose_id = ?",
                    (goal["container"], json.dumps(goal, ensure_ascii=False, sort_keys=True), now,
                     goal["dose_id"]))
                self._transition(goal["dose_id"], "planned", "planned", now, note)

    def dispatch(self, dose_id: str) -> bool:
        """planned -> dispatched, just before the goal goes to a device. False if the dose
        is not planned (already sent or finished): then it must not be sent."""
        return self._move(dose_id, "planned", "dispatched", "")

    def record(self, rec: DoseRecord) -> bool:
        """Store a dose's result and close the dose (done, or failed for FAILED/CANCELLED)
        in one transaction. Recording the same dose_id again keeps the first record and
        returns False."""
        if rec.outcome not in OUTCOMES:
            raise LedgerError(f"{rec.dose_id}: unknown outcome {rec.outcome!r}")
        to_state = "done" if rec.outcome in (OUTCOME_OK, OUTCOME_OUT_OF_TOLERANCE) else "failed"
        values = dataclasses.asdict(rec)
        values["within_tolerance"] = int(bool(rec.within_tolerance))
        columns = ", ".join(f'"{name}"' for name in _RECORD_FIELDS)
        marks = ", ".join("?" for _ in _RECORD_FIELDS)
        now = self._clock()
        with transaction(self._db):
            row = self._db.execute("SELECT state FROM doses WHERE dose_id = ?",
                                   (rec.dose_id,)).fetchone()
            if row is None:
                raise LedgerError(f"record for unplanned dose {rec.dose_id!r}")
            cur = self._db.execute(
                # Only a second record of the dose is ignored: OR IGNORE would also drop, unseen,
                # a record that breaks a constraint (a NaN stored as NULL), and the dose with it.
                f"INSERT INTO dose_records ({columns}) VALUES ({marks}) ON CONFLICT(dose_id) DO NOTHING",
                [values[name] for name in _RECORD_FIELDS])
            if cur.rowcount == 0:
                return False
            self._db.execute("UPDATE doses SET state = ?, updated = ? WHERE dose_id = ?",
                             (to_state, now, rec.dose_id))
            self._transition(rec.dose_id, row["state"], to_state, now, rec.error_text)
        return True

    # --- queries the master resumes from -------------------------------------------------

    def pending(self, prescription_id: str | None = None) -> list[dict]:
        """Goals still to send, in planned order."""
        return [json.loads(r["goal"]) for r in self._doses_in("planned", prescription_id)]

    def unresolved(self, prescription_id: str | None = None) -> list[dict]:
        """Goals sent to a device whose result never reached the ledger: the master sends them
        again, first, under the same dose_id (see the module's docstring)."""
        return [json.loads(r["goal"]) for r in self._doses_in("dispatched", prescription_id)]

    def reserved_grams(self) -> dict[str, float]:
        """Grams per container promised to planned or dispatched doses, for stock checks."""
        rows = self._db.execute(
            "SELECT container, SUM(target_g) AS grams FROM doses"
            " WHERE state IN ('planned', 'dispatched') GROUP BY container")
        return {r["container"]: r["grams"] for r in rows}

    def doses(self, prescription_id: str) -> list[dict]:
        rows = self._db.execute(
            "SELECT dose_id, item_index, packet_index, part, medicine, container, target_g,"
            " tolerance_g, state, updated FROM doses WHERE prescription_id = ? ORDER BY seq",
            (prescription_id,))
        return [dict(r) for r in rows]

    def dose_state(self, dose_id: str) -> str | None:
        row = self._db.execute("SELECT state FROM doses WHERE dose_id = ?", (dose_id,)).fetchone()
        return row["state"] if row else None

    def transitions(self, dose_id: str) -> list[dict]:
        rows = self._db.execute(
            "SELECT from_state, to_state, time, note FROM dose_transitions WHERE dose_id = ?"
            " ORDER BY id", (dose_id,))
        return [dict(r) for r in rows]

    def records(self, prescription_id: str | None = None, as_recorded: bool = False) -> list[DoseRecord]:
        """Dose records for reports, in planned order, or in the order they were recorded."""
        query = ("SELECT r.* FROM dose_records r JOIN doses d USING (dose_id)"
                 + (" WHERE r.prescription_id = ?" if prescription_id is not None else "")
                 + (" ORDER BY r.rowid" if as_recorded else " ORDER BY d.prescription_id, d.seq"))
        args = (prescription_id,) if prescription_id is not None else ()
        return [_record_from_row(r) for r in self._db.execute(query, args)]

    def records_with_lot(self, lot: str, separator: str) -> list[tuple[DoseRecord, str, float]]:
        """The records of every dose that weighed anything from a container while it held `lot`
        (a record's lot names each lot its container held, `separator` between them), in the
        order recorded, each with its prescription's patient ("" where it named none) and when
        the ledger stored it (by its own clock; the record's times are its device's)."""
        rows = self._db.execute(
            "SELECT r.*, coalesce(json_extract(p.received, '$.patient'), '') AS patient, d.updated AS recorded"
            " FROM dose_records r JOIN prescriptions p ON p.id = r.prescription_id JOIN doses d USING (dose_id)"
            " WHERE r.measured_g > 0 AND instr(r.lot, ?) > 0 ORDER BY r.rowid", (lot,))
        return [(_record_from_row(r), str(r["patient"]), r["recorded"]) for r in rows
                if lot in r["lot"].split(separator)]

    # --- internals -----------------------------------------------------------------------

    def _doses_in(self, state: str, prescription_id: str | None):
        if prescription_id is None:
            return self._db.execute(
                "SELECT goal FROM doses WHERE state = ? ORDER BY prescription_id, seq", (state,))
        return self._db.execute(
            "SELECT goal FROM doses WHERE state = ? AND prescription_id = ? ORDER BY seq",
            (state, prescription_id))

    def _move(self, dose_id: str, from_state: str, to_state: str, note: str) -> bool:
        now = self._clock()
        with transaction(self._db):
            cur = self._db.execute(
                "UPDATE doses SET state = ?, updated = ? WHERE dose_id = ? AND state = ?",
                (to_state, now, dose_id, from_state))
            if cur.rowcount == 0:
                if self.dose_state(dose_id) is None:
                    raise LedgerError(f"unknown dose {dose_id!r}")
                return False
            self._transition(dose_id, from_state, to_state, now, note)
        return True

    def _transition(self, dose_id: str, from_state: str, to_state: str, now: float,
                    note: str) -> None:
        self._db.execute(
            "INSERT INTO dose_transitions (dose_id, from_state, to_state, time, note)"
            " VALUES (?, ?, ?, ?, ?)", (dose_id, from_state, to_state, now, note))


def _check_state(state: str, allowed: tuple) -> None:
    if state not in allowed:
        raise LedgerError(f"unknown state {state!r}; expected one of {', '.join(allowed)}")


def _prescription_dict(row: sqlite3.Row) -> dict:
    out = dict(row)
    out["received"] = json.loads(out["received"])
    return out


def _record_from_row(row: sqlite3.Row) -> DoseRecord:
    values = {name: row[name] for name in _RECORD_FIELDS}
    values["within_tolerance"] = bool(values["within_tolerance"])
    return DoseRecord(**values)
