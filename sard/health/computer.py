"""The companion computer's own health, as ONBOARD_COMPUTER_STATUS reports it: uptime, CPU load
per core, RAM, temperatures. Linux's ``/proc`` and ``/sys/class/thermal``; what a machine does not
have (no thermal zones in a container, another OS) reads as unknown, never as an error.

`ComputerProbe.read` does blocking file reads: call it through `asyncio.to_thread`.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

MAX_CORES = 8
"""ONBOARD_COMPUTER_STATUS has room for 8 cores' load and 8 core temperatures."""


@dataclass(frozen=True, slots=True)
class ComputerSample:
    uptime_s: float | None
    cpu_percent: tuple[int, ...]
    """Per core since the previous read, at most `MAX_CORES`; empty before a second read."""
    cpu_total_percent: int | None
    ram_used_mib: int | None
    ram_total_mib: int | None
    temperatures_c: tuple[int, ...]
    """Thermal zones, at most `MAX_CORES`, rounded to whole degrees Celsius."""


class ComputerProbe:
    """Reads the machine's state; keeps the previous CPU counters to turn them into a load."""

    def __init__(self, root: Path = Path("/")) -> None:
        self._root = root
        self._cpu: dict[str, tuple[int, int]] = {}
        """cpuN (and cpu) → (busy, total) jiffies at the previous read."""

    def read(self) -> ComputerSample:
        loads = self._cpu_loads()
        total, used = self._memory()
        cores = tuple(loads[k] for k in sorted(loads, key=_core_index) if k != "cpu")
        return ComputerSample(
            self._uptime(), cores[:MAX_CORES], loads.get("cpu"), used, total,
            self._temperatures(),
        )  # fmt: skip

    def _text(self, relative: str) -> str | None:
        try:
            return (self._root / relative).read_text(encoding="ascii", errors="replace")
        except OSError:
            return None

    def _uptime(self) -> float | None:
        text = self._text("proc/uptime")
        with contextlib.suppress(ValueError, IndexError, AttributeError):
            return float(text.split()[0])  # type: ignore[union-attr]
        return None

    def _cpu_loads(self) -> dict[str, int]:
        text = self._text("proc/stat") or ""
        loads: dict[str, int] = {}
        for line in text.splitlines():
            name, *values = line.split()
            if not name.startswith("cpu") or len(values) < 4:
                continue
            try:
                jiffies = [int(v) for v in values]
            except ValueError:
                continue
            idle = jiffies[3] + (jiffies[4] if len(jiffies) > 4 else 0)  # idle + iowait
            total = sum(jiffies[:8])  # guest time is already in user
            busy = total - idle
            previous = self._cpu.get(name)
            self._cpu[name] = (busy, total)
            if previous is not None and total > previous[1]:
                share = (busy - previous[0]) / (total - previous[1])
                loads[name] = max(0, min(100, round(100 * share)))
        return loads

    def _memory(self) -> tuple[int | None, int | None]:
        fields: dict[str, int] = {}
        for line in (self._text("proc/meminfo") or "").splitlines():
            key, _, rest = line.partition(":")
            with contextlib.suppress(ValueError, IndexError):
                fields[key] = int(rest.split()[0])  # kB
        total, available = fields.get("MemTotal"), fields.get("MemAvailable")
        if total is None or available is None:
            return None, None
        return total // 1024, (total - available) // 1024

    def _temperatures(self) -> tuple[int, ...]:
        out: list[int] = []
        zones = self._root / "sys/class/thermal"
        with contextlib.suppress(OSError):
            for zone in sorted(zones.glob("thermal_zone*"), key=lambda p: _core_index(p.name)):
                text = self._text(str((zone / "temp").relative_to(self._root)))
                with contextlib.suppress(ValueError, AttributeError):
                    out.append(round(int(text.strip()) / 1000))  # type: ignore[union-attr]
                if len(out) == MAX_CORES:
                    break
        return tuple(out)


def _core_index(name: str) -> int:
    digits = "".join(c for c in name if c.isdigit())
    return int(digits) if digits else -1
