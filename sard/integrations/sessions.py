"""The per-session record: every confirmed person's latest fix and the flight path of one flight.

``<state>/sessions/<session id>.json``, written atomically (temp file, fsync, rename) by the
daemon's session log (`sard.service.sessionlog`) while the flight goes on, and read back by
``sard session list`` / ``sard session export``. `SessionRecord` is the bounded state in
memory: one entry per track (its latest located update, the number of updates), at most
`MAX_PERSONS` tracks; the path sampled at most once per `PATH_INTERVAL_S`, and when it reaches
`MAX_RECORD_PATH` points every other point is dropped and the interval doubles, so a flight of
any length keeps its whole path at an even, coarser resolution. At most `MAX_SESSIONS` records
are kept (the oldest removed).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sard.integrations.mapfiles import MapExport, MapPerson, PathPoint

SESSIONS_DIR = "sessions"
VERSION = 1
MAX_PERSONS = 1000
MAX_RECORD_PATH = 2000
PATH_INTERVAL_S = 1.0
MAX_SESSIONS = 500
MAX_RECORD_BYTES = 16 * 1024 * 1024
"""A record bigger than this is not read (a record of the bounds above is ~300 kB)."""


def sessions_dir(state_dir: Path) -> Path:
    return state_dir / SESSIONS_DIR


@dataclass(slots=True)
class SessionRecord:
    """One session's persons and path (see the module docstring for the bounds)."""

    session: str
    kind: str
    started_at: float
    ended_at: float | None = None
    model: str | None = None
    persons: dict[int, MapPerson] = field(default_factory=dict)
    path: list[PathPoint] = field(default_factory=list)
    path_interval_s: float = PATH_INTERVAL_S
    persons_dropped: int = 0
    unlocated_updates: int = 0

    def person(self, person: MapPerson) -> None:
        """A confirmed, located update of a track: it replaces the track's previous one."""
        old = self.persons.get(person.track_id)
        if old is None and len(self.persons) >= MAX_PERSONS:
            self.persons_dropped += 1
            return
        updates = 1 if old is None else old.updates + 1
        self.persons[person.track_id] = _with_updates(person, updates)

    def waypoint(self, point: PathPoint) -> bool:
        """The vehicle's position; kept if ``path_interval_s`` after the last one kept."""
        last = self.path[-1].at if self.path else None
        if point.at is not None and last is not None and point.at - last < self.path_interval_s:
            return False
        self.path.append(point)
        if len(self.path) >= MAX_RECORD_PATH:
            self.path = self.path[::2]
            self.path_interval_s *= 2
        return True

    def export(self) -> MapExport:
        persons = sorted(self.persons.values(), key=lambda p: p.track_id)
        return MapExport(self.session, persons, list(self.path))

    def to_json(self) -> bytes:
        doc = {
            "version": VERSION,
            "session": self.session,
            "kind": self.kind,
            "started_at": self.started_at,
            "ended_at": self.ended_at,
            "model": self.model,
            "persons": [_person_json(p) for p in self.export().persons],
            "persons_dropped": self.persons_dropped,
            "unlocated_updates": self.unlocated_updates,
            "path_interval_s": self.path_interval_s,
            "path": [
                [pt.at, _num(pt.lat_deg), _num(pt.lon_deg), _num(pt.alt_m)] for pt in self.path
            ],
        }
        return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()

    @classmethod
    def from_json(cls, data: bytes) -> SessionRecord:
        """The record in ``data``; `ValueError` (with the reason) when it is not one."""
        try:
            doc = json.loads(data)
            if not isinstance(doc, dict) or doc.get("version") != VERSION:
                raise ValueError(f"not a version-{VERSION} session record")
            rec = cls(str(doc["session"]), str(doc["kind"]), float(doc["started_at"]),
                      _opt(doc.get("ended_at")), doc.get("model"))  # fmt: skip
            for p in doc["persons"][:MAX_PERSONS]:
                drone = p.get("drone")
                rec.persons[int(p["track"])] = MapPerson(
                    int(p["track"]), float(p["lat"]), float(p["lon"]), float(p["sigma_m"]),
                    float(p["confidence"]), _opt(p.get("seen_at")), None,
                    None if drone is None else (_f(drone[0]), _f(drone[1]), _f(drone[2])),
                    int(p.get("updates", 1)),
                )  # fmt: skip
            rec.path = [PathPoint(_f(lat), _f(lon), _f(alt), _opt(at))
                        for at, lat, lon, alt in doc["path"][:MAX_RECORD_PATH]]  # fmt: skip
            rec.persons_dropped = int(doc.get("persons_dropped", 0))
            rec.unlocated_updates = int(doc.get("unlocated_updates", 0))
        except (KeyError, TypeError, IndexError, ValueError) as err:  # JSONDecodeError too
            raise ValueError(f"not a session record: {err}") from err
        return rec


def record_path(state_dir: Path, session: str) -> Path:
    return sessions_dir(state_dir) / f"{session}.json"


def write_record(state_dir: Path, record: SessionRecord) -> Path:
    """Write ``record`` atomically (blocking: call it on a thread); `OSError` as raised."""
    folder = sessions_dir(state_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = record_path(state_dir, record.session)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(record.to_json())
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_record(path: Path) -> SessionRecord:
    """The record at ``path``; `ValueError` when it is too big or not a record, `OSError`."""
    if path.stat().st_size > MAX_RECORD_BYTES:
        raise ValueError(f"over {MAX_RECORD_BYTES // 2**20} MiB")
    return SessionRecord.from_json(path.read_bytes())


def list_records(state_dir: Path) -> list[Path]:
    """The session records in ``state_dir``, oldest first (the ids are time-ordered)."""
    folder = sessions_dir(state_dir)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.glob("*.json") if not p.name.startswith("."))


def prune_records(state_dir: Path, keep: int = MAX_SESSIONS) -> int:
    """Remove the oldest records beyond ``keep``; how many were removed."""
    old = list_records(state_dir)[:-keep] if keep > 0 else list_records(state_dir)
    for p in old:
        p.unlink(missing_ok=True)
    return len(old)


def _with_updates(p: MapPerson, updates: int) -> MapPerson:
    return MapPerson(p.track_id, p.lat_deg, p.lon_deg, p.sigma_m, p.confidence, p.seen_at,
                     p.video_t_s, p.drone, updates)  # fmt: skip


def _person_json(p: MapPerson) -> dict[str, Any]:
    return {
        "track": p.track_id, "lat": p.lat_deg, "lon": p.lon_deg, "sigma_m": p.sigma_m,
        "confidence": p.confidence, "seen_at": p.seen_at, "updates": p.updates,
        "drone": None if p.drone is None else [_num(v) for v in p.drone],
    }  # fmt: skip


def _num(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _f(v: Any) -> float:
    return math.nan if v is None else float(v)


def _opt(v: Any) -> float | None:
    return None if v is None else float(v)
