"""A tiny Standard Webhooks receiver on loopback, for tests and the demo.

It verifies each request's signature (``standardwebhooks``), records the attempts and the
deliveries it accepted (ids, payloads, images), and can be programmed to fail: answer a status
(503, 410, 429 …, with an optional ``Retry-After``) for the next N requests or for a while, or
hang on a request (to kill a sender mid-delivery). It answers 2xx again for an id it already
accepted — as a receiver should, deduplicating on ``webhook-id``.

Demo: ``SARD_WEBHOOK_SECRET=whsec_… python -m sitl.receiver --port 8788`` logs one line
per delivery.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import time
from collections import deque
from dataclasses import dataclass, field
from email.parser import BytesParser
from email.policy import HTTP
from typing import Any, Self

import structlog
from aiohttp import web
from standardwebhooks.webhooks import Webhook, WebhookVerificationError

log = structlog.get_logger("sitl.receiver")
LOOPBACK = frozenset({"127.0.0.1", "::1", "localhost"})


@dataclass(frozen=True, slots=True)
class Attempt:
    """One request as seen: its webhook-id, arrival (monotonic s) and the status answered."""

    id: str | None
    received_at: float
    status: int
    signature_ok: bool


@dataclass(frozen=True, slots=True)
class Delivery:
    """A request accepted with 2xx: its id, payload (the alert JSON) and JPEG if any."""

    id: str
    timestamp: int
    received_at: float
    payload: dict[str, Any]
    image: bytes | None
    content_type: str


@dataclass(slots=True)
class _Fault:
    status: int
    retry_after: str | None
    remaining: int | None = None  # requests left, or None = until ``until``
    until: float | None = None
    hang: bool = False


@dataclass
class _Log:
    attempts: list[Attempt] = field(default_factory=list)
    deliveries: list[Delivery] = field(default_factory=list)


def parse_body(body: bytes, content_type: str) -> tuple[dict[str, Any], bytes | None]:
    """The alert JSON and its JPEG from a JSON (base64 image) or multipart/form-data body."""
    if content_type.startswith("multipart/"):
        msg = BytesParser(policy=HTTP).parsebytes(
            f"Content-Type: {content_type}\r\n\r\n".encode() + body
        )
        doc: dict[str, Any] | None = None
        image: bytes | None = None
        for part in msg.iter_parts():
            name = part.get_param("name", header="content-disposition")
            data = part.get_payload(decode=True)
            if not isinstance(data, bytes):
                continue
            if name == "alert":
                doc = json.loads(data)
            elif name == "image":
                image = data
        if doc is None:
            raise ValueError("multipart body without an 'alert' part")
        return doc, image
    doc = json.loads(body)
    img = doc.get("image")
    if isinstance(img, dict) and img.get("encoding") == "base64":
        return doc, base64.b64decode(img["data"], validate=True)
    return doc, None


class Receiver:
    """``async with Receiver(secret) as rx:`` then POST to ``rx.url``."""

    def __init__(
        self, secret: str, *, host: str = "127.0.0.1", port: int = 0, path: str = "/webhook"
    ) -> None:
        if host not in LOOPBACK:
            raise ValueError("the test receiver binds loopback only")
        self._webhook = Webhook(secret)
        self._host, self._port, self._path = host, port, path
        self._faults: deque[_Fault] = deque()
        self._log = _Log()
        self._changed = asyncio.Event()
        self._release = asyncio.Event()
        self._runner: web.AppRunner | None = None
        self.url = ""

    def __repr__(self) -> str:
        return f"Receiver(url={self.url!r})"

    @property
    def attempts(self) -> list[Attempt]:
        return list(self._log.attempts)

    @property
    def deliveries(self) -> list[Delivery]:
        return list(self._log.deliveries)

    def delivered_ids(self) -> list[str]:
        return [d.id for d in self._log.deliveries]

    # -- fault programming -------------------------------------------------------------------

    def fail_next(self, status: int, times: int = 1, *, retry_after: str | None = None) -> None:
        """Answer ``status`` to the next ``times`` requests."""
        self._faults.append(_Fault(status, retry_after, remaining=times))

    def fail_for(self, status: int, seconds: float, *, retry_after: str | None = None) -> None:
        """Answer ``status`` to every request for the next ``seconds``."""
        self._faults.append(_Fault(status, retry_after, until=time.monotonic() + seconds))

    def hang_next(self, times: int = 1) -> None:
        """Hold the next ``times`` requests without answering (until `stop` or `release`)."""
        self._release.clear()
        self._faults.append(_Fault(503, None, remaining=times, hang=True))

    def release(self) -> None:
        """Let hung requests finish (answering 503)."""
        self._release.set()

    def clear_faults(self) -> None:
        self._faults.clear()

    def _take_fault(self) -> _Fault | None:
        now = time.monotonic()
        while self._faults:
            fault = self._faults[0]
            if fault.remaining is not None and fault.remaining > 0:
                fault.remaining -= 1
                if fault.remaining == 0:
                    self._faults.popleft()
                return fault
            if fault.until is not None and now < fault.until:
                return fault
            self._faults.popleft()
        return None

    # -- waiting -----------------------------------------------------------------------------

    async def wait_for(
        self, deliveries: int = 1, *, attempts: int = 0, within_s: float = 10.0
    ) -> None:
        """Wait until at least this many deliveries and attempts arrived (TimeoutError else)."""
        async with asyncio.timeout(within_s):
            while len(self._log.deliveries) < deliveries or len(self._log.attempts) < attempts:
                self._changed.clear()
                await self._changed.wait()

    # -- server ------------------------------------------------------------------------------

    async def _handle(self, request: web.Request) -> web.StreamResponse:
        received = time.monotonic()
        body = await request.read()
        msg_id = request.headers.get("webhook-id")
        try:
            self._webhook.verify(body, dict(request.headers), json_parse=False)
        except WebhookVerificationError as err:
            return self._answer(
                Attempt(msg_id, received, 401, False),
                web.json_response({"error": str(err)}, status=401),
            )
        assert msg_id is not None
        fault = self._take_fault()
        if fault is not None:
            if fault.hang:
                self._record(Attempt(msg_id, received, 0, True))
                await self._release.wait()
                return web.Response(status=503)
            headers = {"Retry-After": fault.retry_after} if fault.retry_after else None
            return self._answer(
                Attempt(msg_id, received, fault.status, True),
                web.Response(status=fault.status, headers=headers),
            )
        try:
            payload, image = parse_body(body, request.headers.get("Content-Type", ""))
        except (ValueError, KeyError) as err:
            return self._answer(
                Attempt(msg_id, received, 400, True),
                web.json_response({"error": str(err)}, status=400),
            )
        ts = int(request.headers["webhook-timestamp"])
        self._log.deliveries.append(
            Delivery(msg_id, ts, received, payload, image, request.headers.get("Content-Type", ""))
        )
        log.info(
            "receiver_delivery",
            alert=msg_id,
            session=payload.get("session_id"),
            fix=payload.get("fix"),
            image_bytes=len(image) if image else 0,
        )
        return self._answer(Attempt(msg_id, received, 204, True), web.Response(status=204))

    def _record(self, attempt: Attempt) -> None:
        self._log.attempts.append(attempt)
        self._changed.set()

    def _answer(self, attempt: Attempt, response: web.Response) -> web.Response:
        self._record(attempt)
        return response

    async def start(self) -> str:
        app = web.Application(client_max_size=64 * 1024 * 1024)
        app.router.add_post(self._path, self._handle)
        self._runner = web.AppRunner(app, access_log=None, shutdown_timeout=1.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self._host, self._port)
        await site.start()
        port = int(self._runner.addresses[0][1])
        self._port = port
        self.url = f"http://{self._host}:{port}{self._path}"
        return self.url

    async def stop(self) -> None:
        self._release.set()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()


async def _serve(host: str, port: int, secret: str) -> None:
    async with Receiver(secret, host=host, port=port) as rx:
        log.info("receiver_listening", url=rx.url)
        await asyncio.Event().wait()


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.receiver`` — the demo receiver; the secret from the env."""
    from sard.config.secrets import read_secret
    from sard.logs import configure_logging

    parser = argparse.ArgumentParser(description="Standard Webhooks test receiver (loopback)")
    parser.add_argument("--host", default="127.0.0.1", choices=sorted(LOOPBACK))
    parser.add_argument("--port", type=int, default=8788)
    args = parser.parse_args(argv)
    secret = read_secret("webhook_secret")
    if secret is None:
        parser.error("set $SARD_WEBHOOK_SECRET (whsec_…)")
    configure_logging()
    try:
        asyncio.run(_serve(args.host, args.port, secret.get_secret_value()))
    except KeyboardInterrupt:
        return 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
