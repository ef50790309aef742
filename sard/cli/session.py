"""`sard session` — the daemon's per-session records (``<state>/sessions/``): list them, export one
as GPX, KML or GeoJSON for CalTopo/SARTopo, QGIS or Google Earth (docs/integrations.md).

The state directory is ``--state-dir``, else the config's (``--config``; without it the deployed
/etc/sard/sard.toml when it exists, as `sard health`), else `$STATE_DIRECTORY`, the XDG data dir
and the unit's /var/lib/sard, the first that holds sessions. A running flight can be exported:
the record is rewritten every few seconds. Exit 0 done, 2 unknown session or bad record.
"""

from __future__ import annotations

import argparse
from datetime import UTC, datetime
from pathlib import Path

from sard.alerts.state import resolve_state_dir
from sard.cli.args import add_config
from sard.cli.health import UNIT_STATE_DIR, config_of
from sard.errors import EXIT_OK, InputError
from sard.integrations.mapfiles import FORMATS, SUFFIX, render
from sard.integrations.sessions import (
    SessionRecord,
    list_records,
    read_record,
    record_path,
    sessions_dir,
)
from sard.output import emit_json, emit_line, emit_table, emit_text, emit_warning


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("session", help="list the daemon's sessions, export one as GPX, KML or "
                       "GeoJSON", description=__doc__)  # fmt: skip
    verbs = p.add_subparsers(dest="verb", required=True, metavar="{list,export}")
    ls = verbs.add_parser("list", help="the recorded sessions, oldest first")
    _common(ls)
    ls.add_argument("--json", action="store_true", help="one JSON object per session")
    ls.set_defaults(handler=run_list)
    ex = verbs.add_parser("export", help="one session as a map file")
    _common(ex)
    ex.add_argument("session", metavar="SESSION", help="the session id (`sard session list`), or "
                    "a unique prefix of it; `last` for the newest")  # fmt: skip
    ex.add_argument("--format", choices=FORMATS, required=True, help="the file's format")
    ex.add_argument("--out", type=Path, default=None, metavar="FILE",
                    help="write here (default: stdout)")  # fmt: skip
    ex.set_defaults(handler=run_export)


def _common(p: argparse.ArgumentParser) -> None:
    add_config(p, "the daemon's TOML config, for its state directory")
    p.add_argument("--state-dir", type=Path, default=None, metavar="DIR",
                   help="the daemon's state directory (overrides the config's)")  # fmt: skip


def state_dir_of(args: argparse.Namespace) -> Path:
    if args.state_dir is not None:
        return Path(args.state_dir)
    cfg, _ = config_of(args)
    found = resolve_state_dir(cfg.service.state_dir)
    unit = sessions_dir(UNIT_STATE_DIR).is_dir()
    if cfg.service.state_dir is None and not sessions_dir(found).is_dir() and unit:
        return UNIT_STATE_DIR
    return found


def run_list(args: argparse.Namespace) -> int:
    state = state_dir_of(args)
    rows: list[dict[str, object]] = []
    for path in list_records(state):
        try:
            rec = read_record(path)
        except (OSError, ValueError) as err:
            rows.append({"session": path.stem, "error": str(err)})
            continue
        rows.append({
            "session": rec.session, "kind": rec.kind, "started_at": _iso(rec.started_at),
            "ended_at": _iso(rec.ended_at) if rec.ended_at is not None else "running",
            "persons": len(rec.persons), "path_points": len(rec.path),
        })  # fmt: skip
    if args.json:
        for row in rows:
            emit_json(row)
        return EXIT_OK
    if not rows:
        emit_line(f"no sessions in {sessions_dir(state)}")
        return EXIT_OK
    emit_table(rows, ["session", "kind", "started_at", "ended_at", "persons", "path_points"])
    return EXIT_OK


def run_export(args: argparse.Namespace) -> int:
    state = state_dir_of(args)
    rec = find_session(state, args.session)
    data = render(rec.export(), args.format)
    if args.out is None:
        emit_text(data.decode())
        return EXIT_OK
    out = Path(args.out)
    try:
        out.write_bytes(data)
    except OSError as err:
        raise InputError(f"{out}: cannot write: {err.strerror or err}") from None
    if out.suffix.lower() != SUFFIX[args.format]:
        emit_warning(f"{out} does not end in {SUFFIX[args.format]}")
    return EXIT_OK


def find_session(state: Path, wanted: str) -> SessionRecord:
    """The record of ``wanted`` (an id, a unique prefix, or ``last``); `InputError` if none."""
    records = list_records(state)
    if wanted == "last":
        matches = records[-1:]
    elif record_path(state, wanted) in records:
        matches = [record_path(state, wanted)]
    else:
        matches = [p for p in records if p.stem.startswith(wanted)]
    if not matches:
        raise InputError(f"no session {wanted!r} in {sessions_dir(state)} "
                         f"({len(records)} recorded: see `sard session list`)")  # fmt: skip
    if len(matches) > 1:
        raise InputError(f"{wanted!r} matches {len(matches)} sessions: give more of the id")
    try:
        return read_record(matches[0])
    except (OSError, ValueError) as err:
        raise InputError(f"{matches[0]}: {err}") from None


def _iso(t: float | None) -> str:
    return "" if t is None else datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%d %H:%M:%SZ")
