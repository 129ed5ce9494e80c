"""The patient store: an embedded SQLite database (stdlib ``sqlite3``, WAL, synchronous=FULL).

Patients are pseudonymous (an id the clinic chooses, never a name). Sessions point to their
recordings; fitted parameters (gravity, mouth point, EMG) are versioned per patient with their fit
score; reports are stored with their files; therapist accounts hold slow-KDF password hashes.
The schema is versioned (``PRAGMA user_version``) with forward migrations; a database of a newer
schema than this code knows is refused with a clear message, and every open runs an integrity
check. Every write is one transaction: a process killed mid-write leaves the last committed state.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from controller import validate
from controller.errors import ExoError, InputError

SCHEMA_VERSION = 2
PATIENT_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{1,31}$")
KDF_ITERATIONS = 200_000  # PBKDF2-HMAC-SHA256 (docs/decisions.md)

MIGRATIONS = {
    1: """
    CREATE TABLE patients (
        id TEXT PRIMARY KEY, side TEXT NOT NULL CHECK (side IN ('right', 'left')),
        height_m REAL NOT NULL, mass_kg REAL NOT NULL, upper_arm_m REAL NOT NULL, forearm_m REAL NOT NULL,
        device_height_m REAL NOT NULL, notes TEXT NOT NULL DEFAULT '', created_s REAL NOT NULL);
    CREATE TABLE sessions (
        id INTEGER PRIMARY KEY AUTOINCREMENT, patient_id TEXT NOT NULL REFERENCES patients(id),
        started_s REAL NOT NULL, ended_s REAL, device TEXT NOT NULL, recording_path TEXT NOT NULL,
        status TEXT NOT NULL DEFAULT 'open', summary TEXT NOT NULL DEFAULT '{}');
    CREATE TABLE fitted_params (
        id INTEGER PRIMARY KEY AUTOINCREMENT, patient_id TEXT NOT NULL REFERENCES patients(id),
        kind TEXT NOT NULL CHECK (kind IN ('gravity', 'mouth', 'emg')), version INTEGER NOT NULL,
        params TEXT NOT NULL, score REAL, accepted INTEGER NOT NULL DEFAULT 0, created_s REAL NOT NULL,
        source_session INTEGER REFERENCES sessions(id), UNIQUE (patient_id, kind, version));
    CREATE TABLE reports (
        id INTEGER PRIMARY KEY AUTOINCREMENT, patient_id TEXT NOT NULL REFERENCES patients(id),
        session_id INTEGER REFERENCES sessions(id), kind TEXT NOT NULL, path TEXT NOT NULL,
        summary TEXT NOT NULL DEFAULT '{}', created_s REAL NOT NULL);
    """,
    2: """
    CREATE TABLE therapists (
        username TEXT PRIMARY KEY, role TEXT NOT NULL CHECK (role IN ('therapist', 'admin')),
        salt BLOB NOT NULL, pw_hash BLOB NOT NULL, iterations INTEGER NOT NULL, created_s REAL NOT NULL);
    CREATE TABLE sign_in_attempts (username TEXT NOT NULL, at_s REAL NOT NULL, ok INTEGER NOT NULL);
    CREATE INDEX sign_in_by_user ON sign_in_attempts (username, at_s);
    """,
}


class StoreError(ExoError):
    """The store cannot be opened or is damaged; the message says what to do."""


@dataclass(frozen=True)
class Patient:
    id: str
    side: str
    height_m: float
    mass_kg: float
    upper_arm_m: float
    forearm_m: float
    device_height_m: float
    notes: str = ""
    created_s: float = 0.0


NOTES_MAX_CHARS = 2000
USERNAME = re.compile(r"^[a-z][a-z0-9_.-]{1,31}$")
USERNAME_RULE = "2-32 lower-case letters, digits, '_', '.', '-', starting with a letter"
PASSWORD_MAX_CHARS = 1024
SIGN_IN_AUDIT_S = 30 * 86400.0  # sign-in attempts kept 30 days
SIGN_IN_AUDIT_ROWS = 100_000  # and at most this many
PATIENT_RANGES = {"height_m": (1.0, 2.3, " m"), "mass_kg": (25, 250, " kg"), "upper_arm_m": (0.2, 0.4, " m"),
                  "forearm_m": (0.18, 0.36, " m"), "device_height_m": (0.6, 1.1, " m")}


class Store:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        try:
            self.db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=10)
        except sqlite3.Error as e:
            raise StoreError(f"{self.path}: cannot open the patient store ({e})") from None
        self.db.row_factory = sqlite3.Row
        try:
            self.db.execute("PRAGMA foreign_keys = ON")
            mode = self.db.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        except sqlite3.DatabaseError as e:
            self.db.close()
            raise StoreError(f"{self.path}: the patient store is not a database or is damaged ({e}); "
                             "restore it from a backup") from None
        if mode.lower() != "wal":
            raise StoreError(f"{self.path}: WAL journaling is not available on this file system")
        self.db.execute("PRAGMA synchronous = FULL")
        self._check_integrity()
        self._migrate()

    # ------------------------------------------------------------------ schema
    def _check_integrity(self) -> None:
        try:
            result = self.db.execute("PRAGMA integrity_check").fetchone()[0]
        except sqlite3.DatabaseError as e:
            raise StoreError(f"{self.path}: the patient store is not a database or is damaged ({e}); "
                             "restore it from a backup") from None
        if result != "ok":
            raise StoreError(f"{self.path}: integrity check failed ({result}); restore it from a backup")

    @property
    def version(self) -> int:
        return int(self.db.execute("PRAGMA user_version").fetchone()[0])

    def _migrate(self) -> None:
        v = self.version
        if v > SCHEMA_VERSION:
            raise StoreError(f"{self.path}: the patient store has schema version {v}, newer than this software "
                             f"understands (version {SCHEMA_VERSION}); update exo-clinic, or open the store with the "
                             "version that wrote it")
        for target in range(v + 1, SCHEMA_VERSION + 1):
            with self._tx():  # one transaction per migration: all of it or none
                for stmt in MIGRATIONS[target].split(";"):
                    if stmt.strip():
                        self.db.execute(stmt)
                self.db.execute(f"PRAGMA user_version = {target}")

    class _Tx:
        def __init__(self, store):
            self.store = store

        def __enter__(self):
            self.store._lock.acquire()
            try:
                self.store.db.execute("BEGIN IMMEDIATE")
            except sqlite3.OperationalError as e:  # another program holds the write lock past the timeout
                self.store._lock.release()
                raise StoreError(f"{self.store.path}: the patient store is locked by another program ({e}); "
                                 "nothing was written: close the other program (or wait) and try again") from None
            return self.store.db

        def __exit__(self, exc_type, exc, tb):
            try:
                self.store.db.execute("COMMIT" if exc_type is None else "ROLLBACK")
            finally:
                self.store._lock.release()
            return False

    def _tx(self):
        return Store._Tx(self)

    def close(self) -> None:
        self.db.close()

    # ------------------------------------------------------------------ patients
    def add_patient(self, patient_id: str, side: str, height_m: float, mass_kg: float, upper_arm_m: float,
                    forearm_m: float, device_height_m: float, notes: str = "") -> Patient:
        if not isinstance(patient_id, str) or not PATIENT_ID.match(patient_id):
            raise InputError("patient id", f"is {patient_id!r}",
                             "2-32 letters, digits, '_', '.', '-' (a pseudonym, never a name)")
        validate.choice(side, "side", ("right", "left"))
        values = {"height_m": height_m, "mass_kg": mass_kg, "upper_arm_m": upper_arm_m, "forearm_m": forearm_m,
                  "device_height_m": device_height_m}
        checked = {k: validate.scalar(v, k, *PATIENT_RANGES[k]) for k, v in values.items()}
        notes = "" if notes is None else str(notes)
        if len(notes) > NOTES_MAX_CHARS:
            raise InputError("notes", f"is {len(notes):,} characters long", f"at most {NOTES_MAX_CHARS:,} characters")
        p = Patient(id=patient_id, side=side, notes=notes, created_s=time.time(), **checked)
        with self._tx() as db:
            if db.execute("SELECT 1 FROM patients WHERE id = ?", (patient_id,)).fetchone():
                raise InputError("patient id", f"{patient_id!r} already exists", "a new pseudonymous id")
            db.execute("INSERT INTO patients VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                       (p.id, p.side, p.height_m, p.mass_kg, p.upper_arm_m, p.forearm_m, p.device_height_m,
                        p.notes, p.created_s))
        return p

    def patient(self, patient_id: str) -> Patient:
        row = self.db.execute("SELECT * FROM patients WHERE id = ?", (patient_id,)).fetchone()
        if row is None:
            raise InputError("patient id", f"{patient_id!r} is not in the store", "an id from 'exo-clinic patient list'")
        return Patient(**dict(row))

    def patients(self) -> list[Patient]:
        return [Patient(**dict(r)) for r in self.db.execute("SELECT * FROM patients ORDER BY id")]

    # ------------------------------------------------------------------ sessions
    def open_session(self, patient_id: str, device: str, recording_path: str) -> int:
        self.patient(patient_id)
        with self._tx() as db:
            cur = db.execute("INSERT INTO sessions (patient_id, started_s, device, recording_path) VALUES (?, ?, ?, ?)",
                             (patient_id, time.time(), device, str(recording_path)))
            return int(cur.lastrowid)

    def close_session(self, session_id: int, status: str = "closed", summary: dict | None = None) -> None:
        with self._tx() as db:
            db.execute("UPDATE sessions SET ended_s = ?, status = ?, summary = ? WHERE id = ?",
                       (time.time(), status, json.dumps(summary or {}), session_id))

    def session(self, session_id: int) -> dict:
        row = self.db.execute("SELECT * FROM sessions WHERE id = ?", (session_id,)).fetchone()
        if row is None:
            raise InputError("session", f"{session_id!r} is not in the store", "a session id")
        d = dict(row)
        d["summary"] = json.loads(d["summary"])
        return d

    def sessions(self, patient_id: str | None = None) -> list[dict]:
        q = "SELECT * FROM sessions" + (" WHERE patient_id = ?" if patient_id else "") + " ORDER BY id"
        rows = self.db.execute(q, (patient_id,) if patient_id else ())
        return [dict(r) | {"summary": json.loads(r["summary"])} for r in rows]

    # ------------------------------------------------------------------ fitted parameters
    def add_fit(self, patient_id: str, kind: str, params: dict, score: float | None,
                source_session: int | None = None) -> int:
        validate.choice(kind, "kind", ("gravity", "mouth", "emg"))
        self.patient(patient_id)
        with self._tx() as db:
            v = db.execute("SELECT COALESCE(MAX(version), 0) + 1 FROM fitted_params WHERE patient_id = ? AND kind = ?",
                           (patient_id, kind)).fetchone()[0]
            db.execute("INSERT INTO fitted_params (patient_id, kind, version, params, score, created_s, source_session)"
                       " VALUES (?, ?, ?, ?, ?, ?, ?)",
                       (patient_id, kind, v, json.dumps(params), score, time.time(), source_session))
            return int(v)

    def accept_fit(self, patient_id: str, kind: str, version: int) -> None:
        with self._tx() as db:
            if not db.execute("SELECT 1 FROM fitted_params WHERE patient_id = ? AND kind = ? AND version = ?",
                              (patient_id, kind, version)).fetchone():
                raise InputError("version", f"{version} of {kind} for {patient_id} does not exist", "a stored version")
            db.execute("UPDATE fitted_params SET accepted = (version = ?) WHERE patient_id = ? AND kind = ?",
                       (version, patient_id, kind))

    def fits(self, patient_id: str, kind: str | None = None) -> list[dict]:
        q = "SELECT * FROM fitted_params WHERE patient_id = ?" + (" AND kind = ?" if kind else "") + " ORDER BY kind, version"
        rows = self.db.execute(q, (patient_id, kind) if kind else (patient_id,))
        return [dict(r) | {"params": json.loads(r["params"]), "accepted": bool(r["accepted"])} for r in rows]

    def accepted_fit(self, patient_id: str, kind: str) -> dict | None:
        for f in self.fits(patient_id, kind):
            if f["accepted"]:
                return f
        return None

    # ------------------------------------------------------------------ reports
    def add_report(self, patient_id: str, session_id: int | None, kind: str, path: str, summary: dict) -> int:
        with self._tx() as db:
            cur = db.execute("INSERT INTO reports (patient_id, session_id, kind, path, summary, created_s) "
                             "VALUES (?, ?, ?, ?, ?, ?)", (patient_id, session_id, kind, str(path),
                                                          json.dumps(summary), time.time()))
            return int(cur.lastrowid)

    def reports(self, patient_id: str | None = None) -> list[dict]:
        q = "SELECT * FROM reports" + (" WHERE patient_id = ?" if patient_id else "") + " ORDER BY id"
        rows = self.db.execute(q, (patient_id,) if patient_id else ())
        return [dict(r) | {"summary": json.loads(r["summary"])} for r in rows]

    # ------------------------------------------------------------------ therapists
    def add_therapist(self, username: str, password: str, role: str = "therapist") -> None:
        if not isinstance(username, str) or not USERNAME.match(username):
            raise InputError("username", f"is {username[:40]!r}" if isinstance(username, str) else "is not text",
                             USERNAME_RULE)
        if not isinstance(password, str) or len(password) < 10:
            raise InputError("password", "is shorter than 10 characters", "at least 10 characters")
        validate.choice(role, "role", ("therapist", "admin"))
        salt = os.urandom(16)
        digest = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, KDF_ITERATIONS)
        with self._tx() as db:
            if db.execute("SELECT 1 FROM therapists WHERE username = ?", (username,)).fetchone():
                raise InputError("username", f"{username!r} already exists", "a new username")
            db.execute("INSERT INTO therapists VALUES (?, ?, ?, ?, ?, ?)",
                       (username, role, salt, digest, KDF_ITERATIONS, time.time()))

    def verify_therapist(self, username: str, password: str):
        """The account's role if the password is right, else None. No account is ever locked (a
        stranger could lock a therapist out): the UI slows down the connection and the source of
        wrong attempts instead (``clinic_ui.access.SignInThrottle``); every attempt is audited."""
        now = time.time()
        # bounded before anything is stored or hashed: a stranger's 1 MB "username" grew the store
        if not isinstance(username, str) or not USERNAME.match(username):
            raise InputError("username", "is not a username", USERNAME_RULE)
        if not isinstance(password, str) or len(password) > PASSWORD_MAX_CHARS:
            raise InputError("password", "is too long", f"at most {PASSWORD_MAX_CHARS:,} characters")
        with self._lock:  # called from the UI's threads as well as the server's; the KDF runs unlocked
            row = self.db.execute("SELECT * FROM therapists WHERE username = ?", (username,)).fetchone()
        ok = False
        if row is not None:
            digest = hashlib.pbkdf2_hmac("sha256", str(password).encode(), row["salt"], row["iterations"])
            ok = hmac.compare_digest(digest, row["pw_hash"])
        else:
            hashlib.pbkdf2_hmac("sha256", b"x", b"0" * 16, KDF_ITERATIONS)  # same time for unknown users
        with self._tx() as db:  # the store's own audit of sign-ins, bounded in time and size
            db.execute("INSERT INTO sign_in_attempts VALUES (?, ?, ?)", (username, now, int(ok)))
            db.execute("DELETE FROM sign_in_attempts WHERE at_s < ?", (now - SIGN_IN_AUDIT_S,))
            db.execute("DELETE FROM sign_in_attempts WHERE rowid <= (SELECT MAX(rowid) FROM sign_in_attempts) - ?",
                       (SIGN_IN_AUDIT_ROWS,))
        return row["role"] if ok else None

    def therapists(self) -> list[str]:
        return [r[0] for r in self.db.execute("SELECT username FROM therapists ORDER BY username")]
