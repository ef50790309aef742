"""`BootClock`: an autopilot's ``time_boot_ms`` → the companion's `time.monotonic()`.

Pure, no I/O. Every message a pose is built from (GLOBAL_POSITION_INT, ATTITUDE[_QUATERNION],
GIMBAL_DEVICE_ATTITUDE_STATUS, MOUNT_ORIENTATION) carries the sender's ``time_boot_ms``: when
it *measured* the sample, not when sard heard of it. For one sample, ``arrival − boot`` is the
clock offset plus that sample's transport delay (serialisation, radio, router, MAVSDK's queue);
the delay is never negative, so the *smallest* ``arrival − boot`` over recent samples is the
offset plus the least delay seen, and ``boot + that minimum`` is the sample's own time on the
monotonic clock, late by only the link's minimum one-way delay (a millisecond or two on a
serial or loopback link; it cannot be seen from one direction, and TIMESYNC's round trip would
only bound it). A delayed or jittery sample keeps its own time instead of its arrival's.

- Drift: the minimum is taken over the last ``window_s`` of arrivals, so an autopilot crystal
  that runs fast or slow (≤ 100 ppm) moves the estimate along; it lags by at most
  ``window_s × drift`` (≤ 2 ms for 20 s at 100 ppm).
- Reboot: ``time_boot_ms`` going back by more than ``reorder_s`` (a reordered datagram goes back
  by milliseconds) starts the estimate afresh from the new boot's samples.
- Never in the future: a mapped time is never later than its own sample's arrival.
- One bad timestamp moves nothing: a sample whose offset lies more than ``step_s`` below the
  minimum in force (a ``time_boot_ms`` ahead of the truth: a sender's bug, a forged or mangled
  message with a valid CRC) would shift every later sample that far into the past — poses
  stale for a whole window. Such a step is taken only once ``confirm`` samples agree on it
  (within ``step_s``); until then the sample is stamped on its arrival and counted
  (`suspect`). A real step down (the link's queue drained) is confirmed within a few samples.
"""

from __future__ import annotations

import math
from collections import deque

WINDOW_S = 20.0
REORDER_S = 2.0
STEP_S = 0.1
CONFIRM = 3
BOOT_MS_WRAP = 1 << 32


class BootClock:
    """One sender's ``time_boot_ms`` mapped onto the monotonic clock (see the module doc)."""

    def __init__(
        self,
        *,
        window_s: float = WINDOW_S,
        reorder_s: float = REORDER_S,
        step_s: float = STEP_S,
        confirm: int = CONFIRM,
    ) -> None:
        self.window_s = window_s
        self.reorder_s = reorder_s
        self.step_s = step_s
        self.confirm = confirm
        self._steps: deque[tuple[float, float]] = deque(maxlen=64)
        """(arrival, offset) of recent samples that would step the minimum down: unconfirmed."""
        self.suspect = 0
        self._mins: deque[tuple[float, float]] = deque()
        """(arrival, offset), offsets strictly increasing: the front is the window's minimum."""
        self._last_boot_s = -math.inf
        self.reboots = 0
        self.samples = 0

    @property
    def offset_s(self) -> float | None:
        """monotonic − boot time (s), least delay included; ``None`` before the first sample."""
        return self._mins[0][1] if self._mins else None

    def observe(self, boot_ms: int, arrival: float) -> float:
        """Take one sample (its ``time_boot_ms`` and monotonic arrival); return its own time on
        the monotonic clock. Non-finite or negative inputs are returned as the arrival."""
        if not (math.isfinite(arrival) and 0 <= boot_ms < BOOT_MS_WRAP):
            return arrival
        boot_s = boot_ms / 1000.0
        if boot_s < self._last_boot_s - self.reorder_s:
            self._mins.clear()  # a new boot: the old offset means nothing now
            self._steps.clear()
            self.reboots += 1
            self._last_boot_s = boot_s
        self._last_boot_s = max(self._last_boot_s, boot_s)
        offset = arrival - boot_s
        self.samples += 1
        if self._mins and offset < self._mins[0][1] - self.step_s:
            self._steps.append((arrival, offset))
            agree = [
                (a, o)
                for a, o in self._steps
                if a >= arrival - self.window_s and abs(o - offset) <= self.step_s
            ]
            if len(agree) < self.confirm:
                self.suspect += 1
                return arrival  # boot + the minimum in force would lie after the arrival
            self._steps.clear()
            for a, o in sorted(agree):
                self._push(a, o)
        self._push(arrival, offset)
        return boot_s + self._mins[0][1]

    def _push(self, arrival: float, offset: float) -> None:
        while self._mins and self._mins[-1][1] >= offset:
            self._mins.pop()
        self._mins.append((arrival, offset))
        while self._mins[0][0] < arrival - self.window_s:
            self._mins.popleft()
