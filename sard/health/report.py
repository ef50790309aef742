"""Health as a list of named checks; the daemon's `/healthz` and `sard health` share this shape."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

Level = Literal["ok", "degraded", "failed"]


@dataclass(frozen=True, slots=True)
class Check:
    """One check's outcome; ``reason`` says why when it is not ok."""

    name: str
    level: Level
    reason: str = ""

    @classmethod
    def ok(cls, name: str, reason: str = "") -> Check:
        return cls(name, "ok", reason)

    @classmethod
    def degraded(cls, name: str, reason: str) -> Check:
        return cls(name, "degraded", reason)

    @classmethod
    def failed(cls, name: str, reason: str) -> Check:
        return cls(name, "failed", reason)


@dataclass(frozen=True, slots=True)
class HealthReport:
    """All checks; the status is the worst level among them."""

    checks: tuple[Check, ...]

    @property
    def status(self) -> Level:
        levels = {c.level for c in self.checks}
        if "failed" in levels:
            return "failed"
        return "degraded" if "degraded" in levels else "ok"

    @property
    def healthy(self) -> bool:
        """Degraded still counts as healthy: sard works, with a reason to look (outbox full)."""
        return self.status != "failed"

    def problems(self) -> list[str]:
        return [f"{c.name}: {c.reason}" for c in self.checks if c.level != "ok"]

    def to_json(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "healthy": self.healthy,
            "checks": [asdict(c) for c in self.checks],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> HealthReport:
        checks = tuple(
            Check(str(c["name"]), c["level"], str(c.get("reason", ""))) for c in data["checks"]
        )
        return cls(checks)
