"""What a test can break in the fake autopilot: each fault is a deadline or a setting.

The wire (`link`) asks `lost()` for every datagram, the streams ask `heartbeat_paused()`,
`gps_ok()` and `bad_value()` for every message; keeping the state here lists in one place
everything a fault test can inject. A reboot is a fault too, but it touches every part of the
fake, so `FakeAutopilot.reboot` coordinates it (`silence` is its share here).
"""

from __future__ import annotations

import math
import random
import time
from typing import Literal

Corruption = Literal["nan", "inf", "absurd"]
CorruptTarget = Literal["attitude", "position", "gimbal"]

CORRUPT_VALUES: dict[Corruption, float] = {"nan": math.nan, "inf": math.inf, "absurd": 1e6}
"""The value a corrupted stream carries in place of its angles (position: see `streams`)."""


class Faults:
    """The injected faults of one fake autopilot; deadlines are `time.monotonic()` seconds."""

    def __init__(self, seed: int = 0) -> None:
        self._rng = random.Random(seed)
        """Draws `drop_fraction`'s losses: one seed, one sequence of lost datagrams."""
        self.drop_fraction = 0.0
        """Fraction of datagrams dropped, in both directions."""
        self.blackhole_until = 0.0
        self.silent_until = 0.0
        """A rebooting autopilot's radio is off until then."""
        self.heartbeats_paused_until = 0.0
        self.gps_lost_until = 0.0
        self.corruption: dict[CorruptTarget, Corruption] = {}
        self.terrain_offset_m = 0.0
        """Added to TERRAIN_REPORT's terrain height (the ground's true AMSL height)."""
        self.rc_pwm: dict[int, int] = dict.fromkeys(range(1, 9), 1500)
        """The pilot's transmitter, channel → µs, as RC_CHANNELS says it (not a fault: the
        fake's one knob for a switch; channels 1–8, all centred, until a test moves one)."""

    def pause_heartbeats(self, seconds: float) -> None:
        self.heartbeats_paused_until = time.monotonic() + seconds

    def blackhole(self, seconds: float) -> None:
        self.blackhole_until = time.monotonic() + seconds

    def silence(self, seconds: float) -> None:
        self.silent_until = time.monotonic() + seconds

    def gps_loss(self, seconds: float) -> None:
        self.gps_lost_until = time.monotonic() + seconds

    def corrupt(self, target: CorruptTarget, kind: Corruption | None) -> None:
        if kind is None:
            self.corruption.pop(target, None)
        else:
            self.corruption[target] = kind

    def lost(self, now: float) -> bool:
        """Whether a datagram sent or received at ``now`` is lost "in the air"."""
        if now < self.blackhole_until or now < self.silent_until:
            return True
        return self.drop_fraction > 0 and self._rng.random() < self.drop_fraction

    def heartbeat_paused(self, now: float) -> bool:
        return now < self.heartbeats_paused_until

    def gps_ok(self, now: float) -> bool:
        return now >= self.gps_lost_until

    def corrupted(self, target: CorruptTarget) -> bool:
        return target in self.corruption

    def bad_value(self, target: CorruptTarget) -> float | None:
        """The value ``target``'s angles carry while corrupted, ``None`` while it is sound."""
        kind = self.corruption.get(target)
        return None if kind is None else CORRUPT_VALUES[kind]
