"""sard's configuration: a strict pydantic model read from TOML (see docs/config.md)."""

from sard.config.load import format_validation_errors, load_config, parse_config
from sard.config.model import SardConfig
from sard.config.secrets import read_secret

__all__ = ["SardConfig", "format_validation_errors", "load_config", "parse_config", "read_secret"]
