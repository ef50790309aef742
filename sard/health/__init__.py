"""Health checks, the `/healthz` and `/metrics` endpoint, and systemd notify."""

from sard.health.lag import measure_loop_lag
from sard.health.metrics import Metrics
from sard.health.notify import Notifier, watchdog_on_progress
from sard.health.report import Check, HealthReport
from sard.health.server import serve_health

__all__ = [
    "Check",
    "HealthReport",
    "Metrics",
    "Notifier",
    "measure_loop_lag",
    "serve_health",
    "watchdog_on_progress",
]
