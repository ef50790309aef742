"""Secrets come from the environment or systemd's credentials directory, never from the TOML.

A secret named ``webhook_secret`` is read from ``$SARD_WEBHOOK_SECRET`` or from the file
``$CREDENTIALS_DIRECTORY/webhook_secret`` (systemd ``LoadCredential=webhook_secret:…``).
It is returned as a `SecretStr` so that logging or printing it shows ``**********``.
"""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import SecretStr

from sard.errors import ConfigError


def read_secret(name: str) -> SecretStr | None:
    """Return the secret ``name`` or None when neither source defines it."""
    env_value = os.environ.get(f"SARD_{name.upper()}")
    if env_value:
        return SecretStr(env_value.strip())
    cred_dir = os.environ.get("CREDENTIALS_DIRECTORY")
    if cred_dir:
        path = Path(cred_dir) / name
        try:
            return SecretStr(path.read_text(encoding="utf-8").strip())
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as err:
            raise ConfigError(f"credential {name}", [f"cannot read {path}: {err}"]) from err
    return None
