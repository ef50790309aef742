"""`sard fleet`'s two tasks: the broker subscription (reconnecting) and the local web server
(``/persons`` JSON, ``/`` the map page polling it)."""

from __future__ import annotations

import asyncio
import random
import ssl
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib import resources

import aiomqtt
import structlog
from aiohttp import web
from pydantic import SecretStr

from sard.config.mqtt import MqttConfig
from sard.fleet.state import MAX_PAYLOAD, FleetState
from sard.mqtt.publisher import still_running

log = structlog.get_logger("sard.fleet")

TOPICS = ("sard/+/person", "sard/+/status")


GOODBYE_S = 2.0
"""How long a stop waits for the broker to acknowledge the DISCONNECT."""


async def subscribe(
    config: MqttConfig,
    state: FleetState,
    *,
    password: SecretStr | None = None,
    subscribed: asyncio.Event | None = None,
) -> None:
    """Feed ``state`` from the broker for ever (reconnecting with capped backoff)."""
    tls = (
        await asyncio.to_thread(ssl.create_default_context, cafile=config.ca_file)
        if config.tls
        else None
    )
    backoff = 1.0
    while True:
        client = aiomqtt.Client(
            config.host, config.port, username=config.username,
            password=None if password is None else password.get_secret_value(),
            identifier=config.client_id, protocol=aiomqtt.ProtocolVersion.V5,
            keepalive=config.keepalive_s, tls_context=tls, timeout=10.0,
            max_queued_incoming_messages=10_000,
        )  # fmt: skip
        try:
            async with client:
                try:
                    for t in TOPICS:
                        await client.subscribe(t, qos=1)
                        still_running()
                    log.info("fleet_subscribed", broker=f"{config.host}:{config.port}",
                             topics=TOPICS)  # fmt: skip
                    backoff = 1.0
                    if subscribed is not None:
                        subscribed.set()
                    async for message in client.messages:
                        payload = message.payload
                        if not isinstance(payload, bytes | bytearray) or len(payload) > MAX_PAYLOAD:
                            state.bad += 1
                            continue
                        state.on_message(message.topic.value, bytes(payload))
                except asyncio.CancelledError:
                    client.timeout = GOODBYE_S  # a stop waits this long for the broker, no more
                    raise
        except aiomqtt.MqttError as err:
            task = asyncio.current_task()
            if task is not None and task.cancelling():
                # the goodbye timed out during a stop: stop, do not reconnect
                raise asyncio.CancelledError from err
            log.warning("fleet_broker_lost", broker=f"{config.host}:{config.port}", error=str(err))
        await asyncio.sleep(min(config.retry_max_s, backoff) * (0.5 + random.random() / 2))
        backoff = min(config.retry_max_s, backoff * 2)


def page() -> bytes:
    """The map page (a file read: off the loop)."""
    return resources.files("sard.fleet").joinpath("fleet.html").read_bytes()


def app(state: FleetState, html: bytes) -> web.Application:
    """``/persons`` (the merged list, JSON) and ``/`` (the page)."""

    async def persons(_request: web.Request) -> web.Response:
        return web.json_response(state.document(), headers={"Cache-Control": "no-store"})

    async def index(_request: web.Request) -> web.Response:
        return web.Response(body=html, content_type="text/html", charset="utf-8")

    application = web.Application(client_max_size=1024)
    application.router.add_get("/persons", persons)
    application.router.add_get("/", index)
    return application


@asynccontextmanager
async def serving(state: FleetState, host: str, port: int) -> AsyncIterator[int]:
    """The web server up; yields the port it bound (``port`` 0: any free one)."""
    # a stop closes open connections within GOODBYE_S (aiohttp's default waits 60 s for them)
    runner = web.AppRunner(
        app(state, await asyncio.to_thread(page)), access_log=None, shutdown_timeout=GOODBYE_S
    )
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        await site.start()
        server = site._server
        sockets = getattr(server, "sockets", None) or []
        bound = int(sockets[0].getsockname()[1]) if sockets else port
        log.info("fleet_serving", url=f"http://{host}:{bound}/")
        yield bound
    finally:
        await runner.cleanup()
