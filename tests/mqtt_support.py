"""A real Mosquitto broker for the tests: started by the test on a free loopback port with a
config of its own (``listener PORT 127.0.0.1``, anonymous, persistence in the test's folder),
stopped after it; never the system service. Skips where the Debian package is missing."""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import aiomqtt
import pytest

MOSQUITTO = shutil.which("mosquitto") or (
    "/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").exists() else None
)


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class Mosquitto:
    """One broker process; `stop` and `start` again keep its port and its persisted sessions
    (an outage the clients live through)."""

    def __init__(self, folder: Path, extra: str = "allow_anonymous true\n") -> None:
        if MOSQUITTO is None:
            pytest.skip("mosquitto not installed (apt-get install mosquitto)")
        self.port = free_tcp_port()
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self.conf = folder / "mosquitto.conf"
        self.conf.write_text(
            f"listener {self.port} 127.0.0.1\n{extra}persistence true\n"
            f"persistence_location {folder}/\nlog_dest file {folder}/mosquitto.log\n"
            "log_type all\nuser root\n",  # started as root: no change of user
            encoding="utf-8",
        )
        self._proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        assert MOSQUITTO is not None
        quiet = subprocess.DEVNULL
        self._proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)], stdin=quiet,
                                      stdout=quiet, stderr=quiet)  # fmt: skip
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited {self._proc.returncode}: {self.log()}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not listen within 10 s")

    def stop(self) -> None:
        """SIGTERM (it saves its persistent sessions) and wait."""
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            proc.wait(10)

    def log(self) -> str:
        path = self.folder / "mosquitto.log"
        return path.read_text("utf-8", "replace")[-4000:] if path.exists() else ""


def running_broker(folder: Path, extra: str = "allow_anonymous true\n") -> Iterator[Mosquitto]:
    broker = Mosquitto(folder, extra)
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()


class Collector:
    """A real MQTT subscriber (aiomqtt) that keeps what it hears; with ``identifier`` its
    session is persistent (clean_session false, QoS 1): the broker keeps what comes for it
    while it is away, through a broker restart too. It reconnects by itself."""

    def __init__(self, port: int, topics: tuple[str, ...], identifier: str | None = None) -> None:
        self.port = port
        self.topics = topics
        self.identifier = identifier
        self.messages: list[tuple[str, bytes, bool]] = []
        """(topic, payload, retain) in arrival order."""
        self.subscribed = 0
        self._task: asyncio.Task[None] | None = None

    def on(self, topic: str) -> list[bytes]:
        return [p for t, p, _ in self.messages if t == topic]

    async def _run(self) -> None:
        while True:
            client = aiomqtt.Client(
                "127.0.0.1", self.port, identifier=self.identifier,
                clean_session=False if self.identifier else None, timeout=5.0,
            )  # fmt: skip
            try:
                async with client:
                    for t in self.topics:
                        await client.subscribe(t, qos=1)
                    self.subscribed += 1
                    async for m in client.messages:
                        assert isinstance(m.payload, bytes)
                        self.messages.append((m.topic.value, m.payload, m.retain))
            except aiomqtt.MqttError:
                await asyncio.sleep(0.2)

    async def __aenter__(self) -> Collector:
        self._task = asyncio.create_task(self._run(), name="mqtt collector")
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self._task is not None
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


def tls_and_users(folder: Path, user: str, password: str) -> str:
    """A CA, a server certificate for 127.0.0.1 and a password file: the broker's config lines
    for a TLS listener that refuses anonymous clients (``folder/ca.pem`` is the CA)."""
    folder.mkdir(parents=True, exist_ok=True)

    def run(*argv: str) -> None:
        subprocess.run(argv, cwd=folder, check=True, capture_output=True, timeout=60)

    run("openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key",
        "-out", "ca.pem", "-days", "2", "-subj", "/CN=sard-test-ca")  # fmt: skip
    run("openssl", "req", "-newkey", "rsa:2048", "-nodes", "-keyout", "server.key",
        "-out", "server.csr", "-subj", "/CN=127.0.0.1")  # fmt: skip
    (folder / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n", encoding="utf-8")
    run("openssl", "x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
        "-CAcreateserial", "-out", "server.pem", "-days", "2", "-extfile", "san.ext")  # fmt: skip
    run("mosquitto_passwd", "-c", "-b", "passwd", user, password)
    return (
        f"certfile {folder}/server.pem\nkeyfile {folder}/server.key\n"
        f"allow_anonymous false\npassword_file {folder}/passwd\n"
    )
