"""Health checks, the `/healthz` and `/metrics` endpoint, and systemd notify."""
