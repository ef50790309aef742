"""sard's own byte stream for a TCP or serial autopilot link, feeding MAVSDK's ``raw://`` as
`UdpLink` does for UDP.

On TCP and serial MAVSDK used to own the connection, and sard knew nothing of it: no loss
counter, no HEARTBEAT ``system_status`` of sard's own, no single-peer rule on ``tcpin``, a
device that was not there at start-up was a usage error, and the vehicle's system id took a
second MAVSDK instance to learn. Now sard owns the stream, cuts it into CRC-valid frames
(`FrameReader`) and hands only those to the loss counter, the discovery and MAVSDK: one path for
every link (`sard.telemetry.identity`). What MAVSDK sends goes to the autopilot only.

- ``tcpout://HOST:PORT``: connects; refused or lost, it connects again (0.5 s, doubling to 5 s),
  so an autopilot or router that starts after sard, or restarts, is found again without a new
  MAVSDK. Nagle is off, and a peer gone without a word is given up after 10 s (`_tcp_options`).
- ``tcpin://HOST:PORT``: listens; the first client is the peer; while it is connected every
  other client is refused at once, counted and logged (`foreign`, as ``udpin``'s second source).
- ``serial:///dev/X:BAUD`` / ``serial_flowcontrol://``: the device opened raw, 8N1, at BAUD, with
  RTS/CTS for the second, and locked (``flock``, as pyserial's ``exclusive``: two readers of one
  port each get half the frames). A device that is missing or vanishes (a USB autopilot
  unplugged; a udev ``/dev/serial/by-id`` link re-made) is opened again on the same schedule.
- Bytes that are not part of a CRC-valid frame are dropped and counted (``junk``), never given
  to MAVSDK; MAVSDK's bytes beyond `MAX_PENDING` waiting to leave (a stalled serial line, flow
  control held) are dropped, counted (``unsent``).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import fcntl
import os
import socket
import stat
import termios
from collections.abc import Callable
from urllib.parse import urlsplit

import structlog

from sard.config.linkurl import serial_device
from sard.errors import UsageError
from sard.telemetry.seqloss import MAX_FRAME, SequenceLoss, frame_at
from sard.telemetry.udplink import LinkCounters, fmt_addr

log = structlog.get_logger("sard.telemetry")

RETRY_S = (0.5, 5.0)
"""First and longest wait before connecting (opening) again: doubling from one to the other."""
DEAD_PEER_S = 10.0
"""A TCP peer whose bytes stay unacknowledged (or keepalives unanswered) this long is gone."""
MAX_PENDING = 64 * 1024
"""MAVSDK's bytes allowed to wait for the wire; more are dropped (``unsent``)."""


class FrameReader:
    """Cuts a byte stream into CRC-valid MAVLink frames, however the bytes were split.

    Holds at most one frame's worth of bytes between calls (`MAX_FRAME`); a magic byte whose
    "frame" fails its CRC is junk and the search goes on from the next byte, so a frame that
    starts inside garbage is still found.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.junk = 0
        """Bytes dropped: not part of a CRC-valid frame."""

    def feed(self, chunk: bytes, on_frame: Callable[[int, int, int], None] | None = None) -> bytes:
        """The complete frames ``chunk`` finished, concatenated (b"" for none); ``on_frame``
        gets each one's (system, component, seq)."""
        buf = self._buf
        buf += chunk
        out = bytearray()
        i, n = 0, len(buf)
        while i < n:
            if buf[i] not in (0xFD, 0xFE):
                i += 1
                self.junk += 1
                continue
            frame = frame_at(buf, i)
            if isinstance(frame, int):
                if frame > 0:
                    break  # truncated: wait for the rest
                i += 1
                self.junk += 1
                continue
            out += buf[i : frame.end]
            if on_frame is not None:
                on_frame(frame.system, frame.component, frame.seq)
            i = frame.end
        del buf[:i]
        if len(buf) > MAX_FRAME:  # cannot happen for a truncated frame; a guard all the same
            self.reset()
        return bytes(out)

    def reset(self) -> None:
        """Drop a partial frame (the connection it came on is gone); the count stays."""
        self.junk += len(self._buf)
        self._buf.clear()


class _Stream(asyncio.Protocol):
    """One connection (a TCP socket, a serial device's read or write side) of a `StreamLink`."""

    def __init__(self, link: StreamLink, where: str, *, accepted: bool = False) -> None:
        self.link = link
        self.where = where
        self.accepted = accepted
        """A ``tcpin`` client: its address and the link's peer are known once connected."""
        self.lost: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self.transport: asyncio.WriteTransport | None = None
        """Where MAVSDK's bytes are written (a serial device's write side)."""
        self.transports: list[asyncio.BaseTransport] = []

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transports.append(transport)
        if isinstance(transport, asyncio.WriteTransport):
            self.transport = transport
        if self.accepted:
            self.where = fmt_addr(transport.get_extra_info("peername")) or "?"
            _tcp_options(self)
            self.link.up(self)

    def close(self) -> None:
        for transport in self.transports:
            transport.close()

    def data_received(self, data: bytes) -> None:
        self.link.received(data)

    def eof_received(self) -> bool:
        return False  # close: the autopilot (or router) is gone

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.lost.done():
            self.lost.set_result(None)


class StreamLink:
    """The link's byte stream: frames in → the loss counter and ``receive``; see the module doc.

    ``receive`` is MAVSDK's ``pass_received_raw_bytes`` (discovery's before it); `send` is what
    MAVSDK's raw-bytes callback calls, from any thread.
    """

    def __init__(
        self, url: str, receive: Callable[[bytes], None], counter: SequenceLoss | None
    ) -> None:
        self.url = url
        self.scheme = urlsplit(url).scheme
        self._receive = receive
        self._counter = counter
        self._reader = FrameReader()
        self._loop = asyncio.get_running_loop()
        self._out: _Stream | None = None  # where MAVSDK's bytes go now
        self._peer: str | None = None
        self._connections = 0
        self._foreign = 0
        self._foreign_from: str | None = None
        self._foreign_at: float | None = None
        self._unsent = 0
        self._error: str | None = None
        self._task: asyncio.Task[None] | None = None
        self._server: asyncio.Server | None = None
        self._closing = False

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        """Listen (``tcpin``: `UsageError` if it cannot bind) or start connecting (the rest)."""
        if self.scheme == "tcpin":
            host, port = _host_port(self.url)
            try:
                self._server = await self._loop.create_server(self._accept, host, port)
            except OSError as err:
                raise UsageError(f"cannot open {self.url}: {err.strerror or err}") from None
        else:
            self._task = asyncio.create_task(self._keep_connected(), name="telemetry.stream")

    async def aclose(self) -> None:
        self._closing = True
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self._server is not None:
            self._server.close()
        if self._out is not None:
            self._out.close()
        if self._server is not None:
            await self._server.wait_closed()

    def deliver_to(self, receive: Callable[[bytes], None]) -> None:
        """Hand the frames to ``receive`` from now on (discovery first, then MAVSDK)."""
        self._receive = receive

    # ------------------------------------------------------------------ bytes in
    def received(self, data: bytes) -> None:
        count = None if self._counter is None else self._counter.add
        frames = self._reader.feed(data, count)
        if frames:
            self._receive(frames)

    # ------------------------------------------------------------------ bytes out
    def send(self, data: bytes) -> None:
        """Queue MAVSDK's bytes for the autopilot (thread-safe; dropped while disconnected)."""
        if self._loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop closed between check and call
            self._loop.call_soon_threadsafe(self._write, data)

    def _write(self, data: bytes) -> None:
        out = None if self._out is None else self._out.transport
        if out is None or out.is_closing():
            return
        if out.get_write_buffer_size() + len(data) > MAX_PENDING:
            self._unsent += len(data)
            return
        out.write(data)

    # ------------------------------------------------------------------ connecting
    async def _keep_connected(self) -> None:
        wait = RETRY_S[0]
        while True:
            try:
                stream = await self._connect()
            except OSError as err:
                error = f"cannot open {self._where()}: {err.strerror or err}"
                if error != self._error:
                    log.warning("link_stream_unavailable", url=self.url, error=error)
                self._error = error
                await asyncio.sleep(wait)
                wait = min(2 * wait, RETRY_S[1])
                continue
            self._out = stream
            self.up(stream)
            up_at = self._loop.time()
            try:
                await stream.lost
            finally:
                stream.close()
            self._down(stream)
            if self._loop.time() - up_at >= RETRY_S[1]:
                wait = RETRY_S[0]  # it was a working link: try again at once
                continue
            await asyncio.sleep(wait)  # one that drops at once (a flapping USB port) backs off
            wait = min(2 * wait, RETRY_S[1])

    async def _connect(self) -> _Stream:
        if self.scheme == "tcpout":
            host, port = _host_port(self.url)
            _, stream = await self._loop.create_connection(
                lambda: _Stream(self, f"{host}:{port}"), host, port
            )
            _tcp_options(stream)
            return stream
        return await self._open_serial()

    async def _open_serial(self) -> _Stream:
        device, baud = _device_baud(self.url)
        fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            if not stat.S_ISCHR(os.fstat(fd).st_mode) or not os.isatty(fd):
                raise OSError(errno.ENOTTY, "not a serial device")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise OSError(errno.EBUSY, "in use by another program (flock)") from None
            raw_serial(fd, baud, flow=self.scheme == "serial_flowcontrol")
            write_fd = os.dup(fd)
        except BaseException:
            os.close(fd)
            raise
        # one stream to the link, both sides its transports: lost when either side is
        stream = _Stream(self, device)
        loop = self._loop
        try:
            await loop.connect_write_pipe(lambda: stream, os.fdopen(write_fd, "wb", buffering=0))
        except BaseException:
            os.close(write_fd)
            os.close(fd)
            raise
        try:
            await loop.connect_read_pipe(lambda: stream, os.fdopen(fd, "rb", buffering=0))
        except BaseException:
            os.close(fd)
            stream.close()
            raise
        return stream

    def _accept(self) -> asyncio.Protocol:
        """``tcpin``: a client; the peer if there is none, else refused (`_Refused`)."""
        if self._out is not None:
            return _Refused(self)
        self._out = stream = _Stream(self, "?", accepted=True)  # taken: a second in this tick
        stream.lost.add_done_callback(lambda _: self._down(stream))
        return stream

    def up(self, stream: _Stream) -> None:
        """``stream`` is the link's now (connected, opened or accepted)."""
        self._connections += 1
        self._peer, self._error = stream.where, None
        self._reader.reset()
        log.info("link_peer", url=self.url, peer=stream.where, connections=self._connections)

    def _down(self, stream: _Stream) -> None:
        if self._out is stream:
            self._out = None
            if not self._closing:
                log.warning("link_stream_lost", url=self.url, peer=stream.where)

    def refused(self, where: str) -> None:
        self._foreign += 1
        self._foreign_from, self._foreign_at = where, self._loop.time()
        log.warning("link_foreign_source", url=self.url, addr=where, peer=self._peer)

    # ------------------------------------------------------------------ state
    def counters(self) -> LinkCounters:
        age = None if self._foreign_at is None else self._loop.time() - self._foreign_at
        return LinkCounters(
            self._peer, max(0, self._connections - 1), self._foreign, self._foreign_from, age,
            oversized=0, junk=self._reader.junk, unsent=self._unsent,
            error=None if self._out is not None else self._error,
        )  # fmt: skip

    def _where(self) -> str:
        return _device_baud(self.url)[0] if self.scheme != "tcpout" else self.url


class _Refused(asyncio.Protocol):
    """A second ``tcpin`` client while the peer is connected: closed at once, counted."""

    def __init__(self, link: StreamLink) -> None:
        self._link = link

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._link.refused(fmt_addr(transport.get_extra_info("peername")) or "?")
        transport.close()


def raw_serial(fd: int, baud: int, *, flow: bool) -> None:
    """``fd`` as a raw 8N1 line at ``baud`` (a termios rate: `UsageError` otherwise), RTS/CTS
    flow control on or off; no echo, no line editing, no CR/LF translation, no modem lines."""
    speed = getattr(termios, f"B{baud}", None)
    if not isinstance(speed, int):
        raise UsageError(f"serial baud {baud}: not a rate this system's termios has")
    try:
        iflag, oflag, cflag, lflag, _, _, cc = termios.tcgetattr(fd)
    except termios.error as err:
        raise OSError(*err.args) from None
    iflag &= ~(
        termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
        | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY
    )  # fmt: skip
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
    cflag |= termios.CS8 | termios.CLOCAL | termios.CREAD | (termios.CRTSCTS if flow else 0)
    cc[termios.VMIN], cc[termios.VTIME] = 1, 0
    try:
        termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])
    except termios.error as err:  # a tty that refuses the settings: an OSError like the rest
        raise OSError(*err.args) from None


def _tcp_options(stream: _Stream) -> None:
    """No Nagle (a command's few bytes go at once); and a peer that vanished without a FIN
    (a router powered off, a Wi-Fi bridge out of range) is given up after `DEAD_PEER_S` of
    unacknowledged bytes or keepalive silence, instead of TCP's ~15 min, so sard connects
    again (``tcpout``) or takes the next client (``tcpin``)."""
    sock = None if stream.transport is None else stream.transport.get_extra_info("socket")
    if sock is None:
        return
    with contextlib.suppress(OSError, AttributeError):  # the TCP_* names are Linux's
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_USER_TIMEOUT, int(DEAD_PEER_S * 1000))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_KEEPIDLE, 2)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_KEEPINTVL, 2)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_KEEPCNT, int(DEAD_PEER_S / 2))


def _host_port(url: str) -> tuple[str, int]:
    parts = urlsplit(url)
    if parts.hostname is None or parts.port is None:  # the config checked it: a guard
        raise UsageError(f"cannot open {url}: expected {parts.scheme}://HOST:PORT")
    return parts.hostname, parts.port


def _device_baud(url: str) -> tuple[str, int]:
    device, _, baud = (serial_device(url) or "").rpartition(":")
    return device, int(baud or 0)


async def open_stream_link(
    url: str, receive: Callable[[bytes], None], counter: SequenceLoss | None
) -> StreamLink:
    """The link's stream, listening or connecting (`StreamLink.start`)."""
    link = StreamLink(url, receive, counter)
    await link.start()
    return link
