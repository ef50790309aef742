"""TAK peers for the tests, on loopback: a TCP CoT server that reads events with pytak's own
receive side (`pytak.RXWorker.readcot`, what a TAK server does with a client's stream), and a
UDP listener for the SA multicast group (joined on 127.0.0.1 only) or a unicast port.

FreeTAKServer (PyPI ``freetakserver``) installs but is no peer a test can start and stop: see
docs/integrations.md.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import ssl as _ssl
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from types import TracebackType
from typing import Self

import pytak


@dataclass(frozen=True, slots=True)
class CotEvent:
    """One received event, the fields the tests read."""

    uid: str
    type: str
    how: str
    time: str
    start: str
    stale: str
    lat: float
    lon: float
    hae: float
    ce: float
    le: float
    callsign: str | None
    remarks: str | None
    course: float | None

    @classmethod
    def parse(cls, data: bytes) -> CotEvent:
        root = ET.fromstring(data)
        point = root.find("point")
        assert root.tag == "event" and point is not None, data
        contact = root.find("detail/contact")
        track = root.find("detail/track")
        return cls(
            uid=root.attrib["uid"], type=root.attrib["type"], how=root.attrib["how"],
            time=root.attrib["time"], start=root.attrib["start"], stale=root.attrib["stale"],
            lat=float(point.attrib["lat"]), lon=float(point.attrib["lon"]),
            hae=float(point.attrib["hae"]), ce=float(point.attrib["ce"]),
            le=float(point.attrib["le"]),
            callsign=None if contact is None else contact.attrib.get("callsign"),
            remarks=root.findtext("detail/remarks"),
            course=None if track is None else float(track.attrib["course"]),
        )  # fmt: skip


class CotServer:
    """A TAK server's CoT port on 127.0.0.1 (TCP; ``ssl`` for TLS): every event any client
    sends lands in ``events``. `stop` closes the port and drops every client (a server down);
    `start` opens the same port again."""

    def __init__(self, port: int = 0, *, ssl: _ssl.SSLContext | None = None) -> None:
        self.port = port
        self.ssl = ssl
        self.events: list[CotEvent] = []
        self.connections = 0
        self._server: asyncio.Server | None = None
        self._clients: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task[None]] = set()

    @property
    def url(self) -> str:
        return f"{'tls' if self.ssl else 'tcp'}://127.0.0.1:{self.port}"

    async def start(self) -> None:
        self._server = await asyncio.start_server(
            self._client, "127.0.0.1", self.port, ssl=self.ssl
        )
        self.port = self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
        for writer in list(self._clients):
            writer.close()  # the reader sees EOF: each client's task ends by itself
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._server is not None:
            await self._server.wait_closed()
            self._server = None

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        self._clients.add(writer)
        self.connections += 1
        rx = pytak.RXWorker(asyncio.Queue(), None, reader)
        try:
            while not reader.at_eof():
                data = await rx.readcot()
                if data:
                    self.events.append(CotEvent.parse(data))
        except (ConnectionError, _ssl.SSLError):
            pass  # the client went away mid-event: what a server sees of a drone lost
        finally:
            self._clients.discard(writer)
            self._tasks.discard(task)
            writer.close()

    def of(self, uid_prefix: str) -> list[CotEvent]:
        return [e for e in self.events if e.uid.startswith(uid_prefix)]

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.stop()


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, events: list[CotEvent]) -> None:
        self.events = events

    def datagram_received(self, data: bytes, addr: tuple[str | object, int]) -> None:
        self.events.append(CotEvent.parse(data))


class CotListener:
    """UDP CoT on 127.0.0.1: ``group`` (e.g. ATAK's 239.2.3.1) joined on the loopback
    interface only, or unicast to ``127.0.0.1:port``."""

    def __init__(self, port: int, group: str | None = None) -> None:
        self.port, self.group = port, group
        self.events: list[CotEvent] = []
        self._transport: asyncio.DatagramTransport | None = None

    async def __aenter__(self) -> Self:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((self.group or "127.0.0.1", self.port))
        if self.group is not None:
            membership = socket.inet_aton(self.group) + socket.inet_aton("127.0.0.1")
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        sock.setblocking(False)
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _Datagrams(self.events), sock=sock
        )
        return self

    async def __aexit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._transport is not None:
            with contextlib.suppress(OSError):
                sock = self._transport.get_extra_info("socket")
                if self.group is not None and sock is not None:
                    membership = struct.pack("4s4s", socket.inet_aton(self.group),
                                             socket.inet_aton("127.0.0.1"))  # fmt: skip
                    sock.setsockopt(socket.IPPROTO_IP, socket.IP_DROP_MEMBERSHIP, membership)
            self._transport.close()
