"""One signed webhook attempt, and what to do next: the delivery policy in small pure functions.

Signing follows Standard Webhooks: ``webhook-id`` is the alert id (the same on every retry and
after restarts, so receivers deduplicate on it), ``webhook-timestamp`` is the Unix time of this
attempt, ``webhook-signature`` is ``v1,<base64 HMAC-SHA256 of "id.timestamp.body">``.

Outcomes: 2xx delivered; 410 Gone disables the endpoint; 408, 425, 429 and 5xx (and connection
errors and timeouts) retry; any other status (other 4xx, and 3xx: redirects are not followed)
gives up on that alert, loudly. Retries wait ``Retry-After`` when the server sends it (seconds
or an HTTP-date), else an exponential backoff with jitter between ``retry_initial_s`` and
``retry_max_s``.
"""

from __future__ import annotations

import base64
import binascii
import math
from dataclasses import dataclass
from datetime import UTC, datetime
from email.utils import parsedate_to_datetime
from typing import Literal

import aiohttp
from pydantic import SecretStr
from standardwebhooks.webhooks import Webhook

from sard.errors import ConfigError

RETRY_STATUSES = frozenset({408, 425, 429})
MAX_RETRY_AFTER_S = 86400.0
OutcomeKind = Literal["delivered", "retry", "disabled", "failed"]


@dataclass(frozen=True, slots=True)
class Outcome:
    """What one attempt gave: the verdict, the HTTP status (None: no response), the reason."""

    kind: OutcomeKind
    status: int | None
    reason: str
    retry_after_s: float | None = None


class Signer:
    """Standard Webhooks v1 signer. It holds the key but never shows it (repr, str, pickling)."""

    __slots__ = ("_webhook",)

    def __init__(self, secret: SecretStr) -> None:
        raw = secret.get_secret_value()
        b64 = raw.removeprefix("whsec_").rstrip("=")
        try:
            key = base64.b64decode(b64 + "=" * (-len(b64) % 4), validate=True)
        except (binascii.Error, ValueError):
            key = b""
        if len(key) < 16:
            raise ConfigError(
                "credential webhook_secret",
                [
                    "must be 'whsec_' + base64 of at least 16 random bytes (Standard Webhooks), "
                    "e.g. "
                    'from: python3 -c "import base64,secrets; '
                    "print('whsec_'+base64.b64encode(secrets.token_bytes(32)).decode())\""
                ],
            )
        self._webhook = Webhook(key)

    def __repr__(self) -> str:
        return "Signer(secret=**********)"

    def __reduce__(self) -> tuple[object, ...]:
        raise TypeError("a Signer holds a secret and cannot be pickled")

    def headers(self, msg_id: str, body: bytes, now_s: float) -> dict[str, str]:
        """The three signature headers for one attempt at wall-clock time ``now_s``."""
        ts = datetime.fromtimestamp(math.floor(now_s), UTC)
        return {
            "webhook-id": msg_id,
            "webhook-timestamp": str(math.floor(now_s)),
            "webhook-signature": self._webhook.sign(msg_id, ts, body),
        }


def parse_retry_after(value: str | None, now_s: float) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta-seconds or HTTP-date), else None."""
    if value is None:
        return None
    text = value.strip()
    if not text:
        return None
    if text.isdigit():
        return min(float(text), MAX_RETRY_AFTER_S)
    try:
        when = parsedate_to_datetime(text)
    except (TypeError, ValueError, IndexError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return min(max(0.0, when.timestamp() - now_s), MAX_RETRY_AFTER_S)


def backoff_s(attempts: int, initial_s: float, max_s: float, rand: float) -> float:
    """Delay after the ``attempts``-th failure: ``initial·2^(n-1)`` capped, "equal jitter".

    ``rand`` in [0, 1) spreads the delay over [d/2, d) so a fleet does not retry in lockstep.
    """
    exp = min(max(attempts - 1, 0), 60)
    delay = min(max_s, initial_s * 2.0**exp)
    return delay / 2.0 + rand * delay / 2.0


def classify(status: int, retry_after_s: float | None) -> Outcome:
    """The verdict for an HTTP status."""
    if 200 <= status < 300:
        return Outcome("delivered", status, f"HTTP {status}")
    if status == 410:
        return Outcome("disabled", status, "HTTP 410 Gone: the receiver retired this endpoint")
    if status >= 500 or status in RETRY_STATUSES:
        return Outcome("retry", status, f"HTTP {status}", retry_after_s)
    return Outcome("failed", status, f"HTTP {status}: rejected by the receiver")


async def attempt(
    http: aiohttp.ClientSession,
    url: str,
    signer: Signer,
    *,
    msg_id: str,
    body: bytes,
    content_type: str,
    now_s: float,
) -> Outcome:
    """POST once; translate every network failure into a retry outcome (never raises them)."""
    headers = signer.headers(msg_id, body, now_s)
    headers["Content-Type"] = content_type
    headers["User-Agent"] = "sard-alerts/1"
    try:
        async with http.post(url, data=body, headers=headers, allow_redirects=False) as resp:
            await resp.read()
            retry_after = parse_retry_after(resp.headers.get("Retry-After"), now_s)
            return classify(resp.status, retry_after)
    except TimeoutError:
        return Outcome("retry", None, "timeout")
    except (aiohttp.ClientError, OSError) as err:
        return Outcome("retry", None, f"{type(err).__name__}: {err}")
