"""The durable outbox: alerts, sessions and the session log in one SQLite file.

Everything here is synchronous and must run on ONE thread — the alert service's dedicated
single-thread executor — which creates the connection and is the only one to use it. The
database is in WAL mode with ``synchronous=FULL``: a committed alert survives a power cut, and
a ``kill -9`` between "queued" and "delivered" leaves the row queued for the next start.

The one invariant that matters: the alert row and the session's "alerted" mark are written in
one ``BEGIN IMMEDIATE`` transaction, and nothing is sent before it commits. So an alert is
either durable and will be delivered (at least once, always under the same id), or it never
happened and the session is still free to alert.
"""

from __future__ import annotations

import errno
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from sard.alerts.session import Session, SessionKind

AlertState = Literal["queued", "delivered", "failed", "local"]
"""``local``: kept for the operator only (no webhook configured)."""
Policy = Literal["once_per_session", "per_target"]

SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id          TEXT PRIMARY KEY,
    kind        TEXT NOT NULL,
    started_at  REAL NOT NULL,
    ended_at    REAL,
    alerted_id  TEXT
);
CREATE TABLE IF NOT EXISTS alerts (
    id           TEXT PRIMARY KEY,
    session_id   TEXT NOT NULL REFERENCES sessions(id),
    track_id     INTEGER,
    created_at   REAL NOT NULL,
    content_type TEXT NOT NULL,
    body         BLOB NOT NULL,
    state        TEXT NOT NULL CHECK (state IN ('queued', 'delivered', 'failed', 'local')),
    attempts     INTEGER NOT NULL DEFAULT 0,
    last_status  INTEGER,
    last_error   TEXT,
    delivered_at REAL
);
CREATE INDEX IF NOT EXISTS alerts_state ON alerts(state, created_at);
CREATE INDEX IF NOT EXISTS alerts_session ON alerts(session_id, track_id);
CREATE TABLE IF NOT EXISTS session_log (
    id         INTEGER PRIMARY KEY,
    session_id TEXT NOT NULL,
    t          REAL NOT NULL,
    track_id   INTEGER,
    lat        REAL NOT NULL,
    lon        REAL NOT NULL,
    sigma_m    REAL NOT NULL,
    confidence REAL NOT NULL,
    alert_id   TEXT
);
CREATE TABLE IF NOT EXISTS endpoints (
    url         TEXT PRIMARY KEY,
    disabled_at REAL NOT NULL,
    reason      TEXT NOT NULL
);
"""

_STORAGE_CODES = {
    sqlite3.SQLITE_FULL,
    sqlite3.SQLITE_IOERR,
    sqlite3.SQLITE_CANTOPEN,
    sqlite3.SQLITE_READONLY,
    sqlite3.SQLITE_CORRUPT,
    sqlite3.SQLITE_NOTADB,
    sqlite3.SQLITE_BUSY,
    sqlite3.SQLITE_LOCKED,
    sqlite3.SQLITE_PROTOCOL,
}


def storage_problem(err: BaseException) -> str | None:
    """A one-line reason when ``err`` is the disk's fault (full, unwritable, I/O), else None.

    Programming errors (bad SQL, misuse of the connection) return None: they must crash.
    """
    if isinstance(err, sqlite3.Error) and not isinstance(
        err, sqlite3.ProgrammingError | sqlite3.InterfaceError | sqlite3.IntegrityError
    ):
        code = getattr(err, "sqlite_errorcode", None)
        if code is not None and code & 0xFF == sqlite3.SQLITE_FULL:
            return f"disk full (SQLITE_FULL): {err}"
        if code is None or code & 0xFF in _STORAGE_CODES:
            return f"database unavailable: {err}"
        return None
    if isinstance(err, OSError):
        if err.errno == errno.ENOSPC:
            return f"disk full (ENOSPC): {err.strerror or err}"
        return f"storage error: {err}"
    return None


class IncompatibleOutbox(Exception):
    """The file is an SQLite database, but not one this version can use (another schema)."""


def _columns(db: sqlite3.Connection) -> dict[str, set[str]]:
    tables = [r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
    return {t: {r[1] for r in db.execute(f"PRAGMA table_info({t})")} for t in tables}


def _expected_columns() -> dict[str, set[str]]:
    db = sqlite3.connect(":memory:")
    try:
        db.executescript(SCHEMA)
        return _columns(db)
    finally:
        db.close()


EXPECTED_COLUMNS = _expected_columns()
"""What `SCHEMA` creates, read back from SQLite: the one description of the schema."""


def move_aside(path: Path, stamp: str) -> Path:
    """Rename the database and its WAL/SHM files out of the way; the new name of the main file."""
    aside = path.with_name(f"{path.name}.incompatible-{stamp}")
    for suffix in ("-wal", "-shm"):
        side = path.with_name(path.name + suffix)
        if side.exists():
            side.replace(aside.with_name(aside.name + suffix))
    path.replace(aside)
    return aside


@dataclass(slots=True)
class AlertRow:
    """One alert as stored; ``body`` is the exact bytes that are signed and sent.

    ``body`` is None when not loaded: queued rows are loaded without it, and the sender reads
    it (`OutboxStore.body_of`) when it sends, so a long queue does not sit in memory.
    """

    id: str
    session_id: str
    track_id: int | None
    created_at: float
    content_type: str
    body: bytes | None
    state: AlertState = "queued"
    attempts: int = 0
    last_status: int | None = None
    last_error: str | None = None
    delivered_at: float | None = None


def _session(row: tuple[Any, ...]) -> Session:
    kind: SessionKind = "armed" if row[1] == "armed" else "unarmed"
    return Session(str(row[0]), kind, float(row[2]), None if row[3] is None else float(row[3]))


class OutboxStore:
    """The SQLite side of the outbox; call only from the outbox thread."""

    def __init__(self, path: Path, *, max_page_count: int | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._db = sqlite3.connect(path, isolation_level=None, timeout=5.0)
        try:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            found = _columns(self._db)  # before SCHEMA: its indexes fail on another schema
            for table, columns in EXPECTED_COLUMNS.items():
                if table in found and (missing := sorted(columns - found[table])):
                    raise IncompatibleOutbox(f"table {table} lacks {', '.join(missing)}")
            self._db.executescript(SCHEMA)
            if max_page_count is not None:
                self.set_max_page_count(max_page_count)
        except BaseException:
            self._db.close()
            raise

    def close(self) -> None:
        self._db.close()

    def set_max_page_count(self, pages: int) -> int:
        """Cap the file at ``pages`` pages (tests use it to simulate a full disk)."""
        row = self._db.execute(f"PRAGMA max_page_count={int(pages)}").fetchone()
        return int(row[0])

    def page_count(self) -> int:
        return int(self._db.execute("PRAGMA page_count").fetchone()[0])

    # -- sessions ---------------------------------------------------------------------------

    def save_session(self, session: Session) -> None:
        self._db.execute(
            "INSERT INTO sessions(id, kind, started_at, ended_at) VALUES (?, ?, ?, ?) "
            "ON CONFLICT(id) DO UPDATE SET ended_at = excluded.ended_at",
            (session.id, session.kind, session.started_at, session.ended_at),
        )

    def open_session(self) -> Session | None:
        """The most recent session that never ended (a crash or a kill left it open)."""
        row = self._db.execute(
            "SELECT id, kind, started_at, ended_at FROM sessions WHERE ended_at IS NULL "
            "ORDER BY started_at DESC LIMIT 1"
        ).fetchone()
        return None if row is None else _session(row)

    def session(self, session_id: str) -> Session | None:
        """The stored session ``session_id`` (None: no such session)."""
        row = self._db.execute(
            "SELECT id, kind, started_at, ended_at FROM sessions WHERE id = ?", (session_id,)
        ).fetchone()
        return None if row is None else _session(row)

    def suppressed(self, session_id: str, track_id: int | None, policy: Policy) -> bool:
        """Whether an alert for this session (and track, under per_target) already exists."""
        if policy == "once_per_session":
            row = self._db.execute(
                "SELECT alerted_id FROM sessions WHERE id = ?", (session_id,)
            ).fetchone()
            return row is not None and row[0] is not None
        row = self._db.execute(
            "SELECT 1 FROM alerts WHERE session_id = ? AND track_id IS ?", (session_id, track_id)
        ).fetchone()
        return row is not None

    # -- alerts ------------------------------------------------------------------------------

    def insert_alert(
        self,
        row: AlertRow,
        *,
        session_kind: SessionKind,
        session_started_at: float,
        policy: Policy,
    ) -> bool:
        """Queue ``row`` and mark its session alerted, atomically; False if already alerted."""
        if row.body is None:
            raise ValueError("an alert is inserted with its body")
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            db.execute(
                "INSERT OR IGNORE INTO sessions(id, kind, started_at) VALUES (?, ?, ?)",
                (row.session_id, session_kind, session_started_at),
            )
            if self.suppressed(row.session_id, row.track_id, policy):
                db.execute("ROLLBACK")
                return False
            db.execute(
                "INSERT INTO alerts(id, session_id, track_id, created_at, content_type, body, "
                "state, attempts, last_status, last_error, delivered_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    row.id,
                    row.session_id,
                    row.track_id,
                    row.created_at,
                    row.content_type,
                    row.body,
                    row.state,
                    row.attempts,
                    row.last_status,
                    row.last_error,
                    row.delivered_at,
                ),
            )
            db.execute(
                "UPDATE sessions SET alerted_id = COALESCE(alerted_id, ?) WHERE id = ?",
                (row.id, row.session_id),
            )
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
        return True

    def update_alert(self, row: AlertRow) -> None:
        """Persist the delivery state of ``row`` (state, attempts, last status/error)."""
        self._db.execute(
            "UPDATE alerts SET state = ?, attempts = ?, last_status = ?, last_error = ?, "
            "delivered_at = ? WHERE id = ?",
            (row.state, row.attempts, row.last_status, row.last_error, row.delivered_at, row.id),
        )

    def pending(self) -> list[AlertRow]:
        """Every queued alert, oldest first, without its body."""
        rows = self._db.execute(
            "SELECT id, session_id, track_id, created_at, content_type, NULL, state, attempts, "
            "last_status, last_error, delivered_at FROM alerts WHERE state = 'queued' "
            "ORDER BY created_at"
        ).fetchall()
        return [
            AlertRow(
                str(r[0]),
                str(r[1]),
                r[2],
                float(r[3]),
                str(r[4]),
                None,
                r[6],
                int(r[7]),
                r[8],
                r[9],
                r[10],
            )
            for r in rows
        ]

    def body_of(self, alert_id: str) -> bytes | None:
        """The stored body of an alert (None: no such alert)."""
        row = self._db.execute("SELECT body FROM alerts WHERE id = ?", (alert_id,)).fetchone()
        return None if row is None else bytes(row[0])

    def get_alert(self, alert_id: str) -> AlertRow | None:
        rows = self._db.execute(
            "SELECT id, session_id, track_id, created_at, content_type, body, state, attempts, "
            "last_status, last_error, delivered_at FROM alerts WHERE id = ?",
            (alert_id,),
        ).fetchall()
        return (
            AlertRow(
                str(r[0]),
                str(r[1]),
                r[2],
                float(r[3]),
                str(r[4]),
                bytes(r[5]),
                r[6],
                int(r[7]),
                r[8],
                r[9],
                r[10],
            )
            if (r := rows[0] if rows else None)
            else None
        )

    def counts(self) -> dict[str, int]:
        """Number of alerts per state."""
        rows = self._db.execute("SELECT state, COUNT(*) FROM alerts GROUP BY state").fetchall()
        return {str(state): int(n) for state, n in rows}

    # -- session log -------------------------------------------------------------------------

    def log_person(
        self,
        *,
        session_id: str,
        t: float,
        track_id: int | None,
        lat: float,
        lon: float,
        sigma_m: float,
        confidence: float,
        alert_id: str | None,
    ) -> None:
        self._db.execute(
            "INSERT INTO session_log(session_id, t, track_id, lat, lon, sigma_m, confidence, "
            "alert_id) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (session_id, t, track_id, lat, lon, sigma_m, confidence, alert_id),
        )

    def session_log(self, session_id: str) -> list[tuple[int | None, str | None]]:
        """``(track_id, alert_id)`` of every person logged in the session, in order."""
        rows = self._db.execute(
            "SELECT track_id, alert_id FROM session_log WHERE session_id = ? ORDER BY id",
            (session_id,),
        ).fetchall()
        return [(r[0], r[1]) for r in rows]

    # -- endpoint ----------------------------------------------------------------------------

    def endpoint_disabled(self, url: str) -> str | None:
        row = self._db.execute("SELECT reason FROM endpoints WHERE url = ?", (url,)).fetchone()
        return None if row is None else str(row[0])

    def disable_endpoint(self, url: str, t: float, reason: str) -> None:
        self._db.execute(
            "INSERT OR REPLACE INTO endpoints(url, disabled_at, reason) VALUES (?, ?, ?)",
            (url, t, reason),
        )

    def enable_endpoint(self, url: str) -> None:
        self._db.execute("DELETE FROM endpoints WHERE url = ?", (url,))
