"""One signed webhook attempt, and what to do next: the delivery policy in small pure functions.

Signing follows Standard Webhooks: ``webhook-id`` is the alert id (the same on every retry and
after restarts, so receivers deduplicate on it), ``webhook-timestamp`` is the Unix time of this
attempt, ``webhook-signature`` is ``v1,<base64 HMAC-SHA256 of "id.timestamp.body">``.

Outcomes: 2xx delivered; 410 Gone disables the endpoint; 408, 425, 429 and 5xx (and connection
errors and timeouts) retry; any other status (other 4xx, a redirect that is not followed) is a
*rejection*: the alert stays queued and is retried with backoff while health says why — a flight
has one alert, and a receiver's 401 for a clock that NTP has not set yet, or a moved endpoint,
must not lose it for good. Redirects are followed only with 307/308 (they keep the method and
body) and only to the same origin (scheme, host, port), at most `MAX_REDIRECTS` hops, so the
signed alert never goes to a host the operator did not configure. Retries wait ``Retry-After``
when the server sends it (seconds or an HTTP-date), else an exponential backoff with jitter
between ``retry_initial_s`` and ``retry_max_s``.

What a receiver answers is read up to `MAX_RESPONSE_BYTES` and the rest discarded with the
connection (a 1 GB body took RSS to 2.1 GB). Reasons never carry the URL's path or query (they
are often credentials): `scrub` replaces them.
"""

from __future__ import annotations

import base64
import binascii
import math
from dataclasses import dataclass
from datetime import UTC, datetime
from email.utils import parsedate_to_datetime
from typing import Literal
from urllib.parse import urlsplit

import aiohttp
from pydantic import SecretStr
from standardwebhooks.webhooks import Webhook
from yarl import URL

from sard.config.secrets import read_secret
from sard.errors import ConfigError

RETRY_STATUSES = frozenset({408, 425, 429})
MAX_RETRY_AFTER_S = 86400.0
MAX_RESPONSE_BYTES = 4096
MAX_REDIRECTS = 3
OutcomeKind = Literal["delivered", "retry", "rejected", "disabled"]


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


NO_SECRET = (
    "needs a signing secret: set $SARD_WEBHOOK_SECRET or the systemd credential webhook_secret"
)


def webhook_signer(secret: SecretStr | None = None) -> Signer:
    """The signer of the configured webhook: ``secret``, else the one `read_secret` finds.

    One rule for `AlertService` and `sard.service.preflight`, so `sard check` refuses exactly
    what the daemon would refuse at start: no secret, or one that is not a Standard Webhooks key.
    """
    secret = secret if secret is not None else read_secret("webhook_secret")
    if secret is None:
        raise ConfigError("alerts.webhook_url", [NO_SECRET])
    return Signer(secret)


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
    return Outcome("rejected", status, f"HTTP {status}: rejected by the receiver", retry_after_s)


def same_origin(a: URL, b: URL) -> bool:
    return (a.scheme, a.host, a.port) == (b.scheme, b.host, b.port)


def scrub(text: str, url: str) -> str:
    """``text`` with the webhook URL's path and query replaced (see the module doc)."""
    parsed = URL(url)
    for full in {url, str(parsed), parsed.human_repr()}:
        text = text.replace(full, redact_url(url))
    for part in {parsed.raw_path_qs, parsed.path_qs, parsed.raw_query_string, parsed.query_string}:
        if len(part.strip("/?")) > 0:
            text = text.replace(part, "/…")
    return text


def redact_url(url: str) -> str:
    """``scheme://host[:port]/…``: webhook paths and queries often are credentials (Slack…)."""
    parts = urlsplit(url)
    host = parts.hostname or "?"
    port = f":{parts.port}" if parts.port else ""
    rest = "/…" if parts.path.strip("/") or parts.query else "/"
    return f"{parts.scheme}://{host}{port}{rest}"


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
    """POST once (following same-origin 307/308); every network failure becomes a retry outcome
    (never raised), and no reason carries the URL's path or query."""
    headers = signer.headers(msg_id, body, now_s)
    headers["Content-Type"] = content_type
    headers["User-Agent"] = "sard-alerts/1"
    try:
        return await _post(http, URL(url), headers, body, now_s)
    except TimeoutError:
        return Outcome("retry", None, "timeout")
    except (aiohttp.ClientError, OSError, ValueError) as err:
        return Outcome("retry", None, scrub(f"{type(err).__name__}: {err}", url))


async def _post(
    http: aiohttp.ClientSession, url: URL, headers: dict[str, str], body: bytes, now_s: float
) -> Outcome:
    origin = url
    for _ in range(MAX_REDIRECTS + 1):
        async with http.post(url, data=body, headers=headers, allow_redirects=False) as resp:
            await resp.content.read(MAX_RESPONSE_BYTES)
            if not resp.content.at_eof():
                resp.close()  # the rest is discarded with the connection, never read
            location = resp.headers.get("Location")
            retry_after = parse_retry_after(resp.headers.get("Retry-After"), now_s)
            if not 300 <= resp.status < 400:
                return classify(resp.status, retry_after)
        target = url.join(URL(location)) if location else None
        if resp.status not in (307, 308) or target is None or not same_origin(target, origin):
            where = "nowhere" if target is None else redact_url(str(target))
            return Outcome(
                "rejected",
                resp.status,
                f"HTTP {resp.status}: redirect to {where} not followed (only 307/308 to the "
                "same origin are)",
                retry_after,
            )
        url = target
    return Outcome(
        "rejected", resp.status, f"HTTP {resp.status}: more than {MAX_REDIRECTS} redirects"
    )
