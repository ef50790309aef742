"""Where sard keeps its state: the outbox database, the operator's alert files, the model store.

Resolution order (first that is set wins):

1. ``service.state_dir`` from the config;
2. ``$STATE_DIRECTORY`` (systemd ``StateDirectory=sard``; when systemd lists several
   directories separated by ``:`` the first is used);
3. ``$XDG_DATA_HOME/sard``, else ``~/.local/share/sard`` (the XDG default).
"""

from __future__ import annotations

import os
from pathlib import Path

OUTBOX_DB = "outbox.sqlite3"
ALERTS_DIR = "alerts"


def resolve_state_dir(configured: str | None = None) -> Path:
    """Return the state directory (not created); see the module docstring for the order."""
    if configured:
        return Path(configured).expanduser()
    systemd = os.environ.get("STATE_DIRECTORY", "")
    first = systemd.split(":")[0].strip()
    if first:
        return Path(first)
    xdg = os.environ.get("XDG_DATA_HOME", "").strip()
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".local" / "share"
    return base / "sard"


def outbox_path(state_dir: Path) -> Path:
    """The SQLite outbox inside ``state_dir``."""
    return state_dir / OUTBOX_DB


def alerts_dir(state_dir: Path) -> Path:
    """The folder of the operator's copies: ``<alert id>.json`` and ``<alert id>.jpg``."""
    return state_dir / ALERTS_DIR
