"""The pilot's marking switch: an RC channel that must be high for sard to mark.

`SARD_MARK` is the ground station's switch. A pilot flying without one, or who wants the last
word, names a switch channel in ``mavlink.mark_rc_channel``: RC_CHANNELS, the autopilot's report
of its receiver, must then show that channel at ``mark_rc_min_pwm`` or above. A report older
than `RC_STALE_S`, none at all, a channel the receiver does not have or one marked unused
refuses marking as surely as a low switch: what sard cannot see is off.
"""

from __future__ import annotations

from sard.telemetry.raw import Raw

RC_STALE_S = 2.0
"""RC_CHANNELS is asked for at 2 Hz: four missed reports and the switch counts as unknown."""
UNUSED_PWM = (0, 65535)
"""RC_CHANNELS' "not present" (0 past ``chancount``) and "unused" (UINT16_MAX)."""


def rc_refusal(
    rc: tuple[float, Raw | None] | None, channel: int, min_pwm: int, now: float
) -> str | None:
    """Why the switch on ``channel`` does not allow marking now (None: it does); ``rc`` is the
    hub's latest RC_CHANNELS and when it arrived, on the clock of ``now``."""
    if rc is None:
        return f"no RC_CHANNELS from the autopilot: RC channel {channel} unknown"
    at, raw = rc
    if now - at > RC_STALE_S:
        return f"RC_CHANNELS {now - at:.1f} s old: RC channel {channel} unknown"
    if raw is None:
        return f"an unreadable RC_CHANNELS: RC channel {channel} unknown"
    count, value = raw.fields.get("chancount"), raw.fields.get(f"chan{channel}_raw")
    beyond = isinstance(count, int) and not isinstance(count, bool) and channel > count
    if beyond or not isinstance(value, int) or isinstance(value, bool) or value in UNUSED_PWM:
        return f"RC channel {channel} is not among the receiver's ({count} channels)"
    if value < min_pwm:
        return f"RC channel {channel} at {value} µs, below {min_pwm}"
    return None
