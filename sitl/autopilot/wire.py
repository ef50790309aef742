"""The fake autopilot's wires: UDP as a radio or SITL's UDP port, TCP as SITL's serial-over-TCP
port, a pseudo-terminal as a serial cable. `Link` frames and delays; a wire only moves bytes.

- ``udpout://HOST:PORT`` / ``udpin://HOST:PORT``: a UDP socket sending to HOST:PORT, or bound
  there and answering whoever sent last.
- ``tcpin://HOST:PORT``: a listening socket (PORT 0: any free port, `port` says which), as
  ArduPilot SITL's 5760; one client at a time, a newer one replaces the older.
- ``tcpout://HOST:PORT``: connects to a listening peer, and again 0.2 s after it is lost.
- ``pty://PATH``: a pseudo-terminal pair in raw mode; PATH is a symlink to its slave end (what
  sard opens, as udev's ``/dev/serial/by-id`` links), re-pointed to a new pair by `reopen` (a
  USB autopilot unplugged and plugged in again).
"""

from __future__ import annotations

import contextlib
import os
import socket
import struct
import time
import tty
from collections.abc import Iterator
from typing import Literal, Protocol

Scheme = Literal["udpout", "udpin", "tcpin", "tcpout", "pty"]
SCHEMES: tuple[Scheme, ...] = ("udpout", "udpin", "tcpin", "tcpout", "pty")
RECONNECT_S = 0.2
BIND_RETRY_S = 2.0


class Wire(Protocol):
    """What `Link` needs of a transport; non-blocking throughout."""

    def open(self) -> None: ...
    def close(self) -> None: ...
    def fds(self) -> list[int]:
        """What to wait on for `receive`."""
        ...

    def receive(self) -> Iterator[bytes]:
        """Whatever has arrived, until nothing is waiting."""
        ...

    def send(self, data: bytes) -> bool:
        """False when the bytes could not go (no peer yet, a full buffer)."""
        ...

    @property
    def port(self) -> int: ...
    @property
    def source_port(self) -> int: ...


def parse_url(url: str) -> tuple[Scheme, str, int]:
    """``(scheme, host or path, port)``; ``scheme:HOST:PORT`` works too. `ValueError` otherwise."""
    for scheme in SCHEMES:
        if scheme == "pty" and url.startswith("pty://") and len(url) > 6:
            return scheme, url[6:], 0
        for sep in ("://", ":"):
            prefix = scheme + sep
            if scheme != "pty" and url.startswith(prefix):
                host, _, port = url[len(prefix) :].rpartition(":")
                if not port.isdigit():
                    break
                return scheme, host or "127.0.0.1", int(port)
    raise ValueError(
        f"unsupported connection {url!r}: use udpout://HOST:PORT, udpin://HOST:PORT, "
        "tcpin://HOST:PORT, tcpout://HOST:PORT or pty://PATH"
    )


def make_wire(url: str) -> tuple[Scheme, Wire]:
    scheme, where, port = parse_url(url)
    wire: Wire
    if scheme in ("udpin", "udpout"):
        wire = UdpWire(scheme == "udpin", where, port)
    elif scheme == "tcpin":
        wire = TcpServerWire(where, port)
    elif scheme == "tcpout":
        wire = TcpClientWire(where, port)
    else:
        wire = PtyWire(where)
    return scheme, wire


class UdpWire:
    def __init__(self, listen: bool, host: str, port: int) -> None:
        self._listen, self._host, self._port = listen, host, port
        self._sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self._listen:
            sock.bind((self._host, self._port))
            self._peer = None
        else:
            sock.bind((self._host, 0))
            self._peer = (self._host, self._port)
        sock.setblocking(False)
        self._sock = sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def fds(self) -> list[int]:
        return [] if self._sock is None else [self._sock.fileno()]

    def receive(self) -> Iterator[bytes]:
        while self._sock is not None:
            try:
                data, addr = self._sock.recvfrom(65535)
            except BlockingIOError:
                return
            if self._listen:
                self._peer = addr
            yield data

    def send(self, data: bytes) -> bool:
        sock, peer = self._sock, self._peer
        if sock is None or peer is None:
            return False
        try:
            sock.sendto(data, peer)
        except OSError:  # nobody listening yet (ECONNREFUSED on loopback), a full buffer
            return False
        return True

    @property
    def port(self) -> int:
        return self._port

    @property
    def source_port(self) -> int:
        return 0 if self._sock is None else int(self._sock.getsockname()[1])


class _TcpConnection:
    """One TCP connection's byte moving, shared by the server and the client wire."""

    conn: socket.socket | None = None

    def _recv(self) -> Iterator[bytes]:
        while self.conn is not None:
            try:
                data = self.conn.recv(65536)
            except BlockingIOError:
                return
            except OSError:
                data = b""
            if not data:  # the peer closed
                self._drop()
                return
            yield data

    def send(self, data: bytes) -> bool:
        if self.conn is None:
            return False
        try:
            sent = self.conn.send(data)
        except BlockingIOError:
            return False
        except OSError:
            self._drop()
            return False
        return sent == len(data)  # a partial send tears a frame: counted as not sent

    def _drop(self) -> None:
        """Gone as a rebooted autopilot's stack goes: a reset, no FIN_WAIT left on the port
        (which would keep a restarted listener from binding it again)."""
        if self.conn is not None:
            with contextlib.suppress(OSError):
                self.conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            self.conn.close()
            self.conn = None


class TcpServerWire(_TcpConnection):
    def __init__(self, host: str, port: int) -> None:
        self._host, self._port = host, port
        self._server: socket.socket | None = None

    def open(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        # After a `reopen` the old sockets may live on for a moment: the fake's own thread can
        # be in select() on them, and the kernel keeps a file select holds past its close().
        deadline = time.monotonic() + BIND_RETRY_S
        while True:
            try:
                server.bind((self._host, self._port))
                break
            except OSError:
                if time.monotonic() > deadline:
                    server.close()
                    raise
                time.sleep(0.02)
        server.listen(4)
        server.setblocking(False)
        self._port = server.getsockname()[1]  # port 0 asked for any: the same one after a reopen
        self._server = server

    def close(self) -> None:
        self._drop()
        if self._server is not None:
            with contextlib.suppress(OSError):
                self._server.shutdown(socket.SHUT_RD)  # stops listening now, select or not
            self._server.close()
            self._server = None

    def fds(self) -> list[int]:
        return [s.fileno() for s in (self._server, self.conn) if s is not None]

    def receive(self) -> Iterator[bytes]:
        if self._server is not None:
            with contextlib.suppress(BlockingIOError):
                conn, _ = self._server.accept()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._drop()
                self.conn = conn
        yield from self._recv()

    @property
    def port(self) -> int:
        return self._port

    @property
    def source_port(self) -> int:
        return self._port


class TcpClientWire(_TcpConnection):
    def __init__(self, host: str, port: int) -> None:
        self._host, self._port = host, port
        self._next_try = 0.0
        self._opened = False

    def open(self) -> None:
        self._opened = True
        self._connect()

    def close(self) -> None:
        self._opened = False
        self._drop()

    def _connect(self) -> None:
        if not self._opened or self.conn is not None or time.monotonic() < self._next_try:
            return
        self._next_try = time.monotonic() + RECONNECT_S
        conn = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            conn.settimeout(0.5)
            conn.connect((self._host, self._port))
        except OSError:
            conn.close()
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn = conn

    def fds(self) -> list[int]:
        self._connect()
        return [] if self.conn is None else [self.conn.fileno()]

    def receive(self) -> Iterator[bytes]:
        yield from self._recv()

    def send(self, data: bytes) -> bool:
        self._connect()
        return super().send(data)

    @property
    def port(self) -> int:
        return self._port

    @property
    def source_port(self) -> int:
        return 0 if self.conn is None else int(self.conn.getsockname()[1])


class PtyWire:
    def __init__(self, path: str) -> None:
        self.path = path
        self._master: int | None = None
        self._slave: int | None = None

    def open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo of what sard writes, no line discipline on the way
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = f"{self.path}.new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)  # atomically: sard never sees the link half-made

    def close(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None

    def fds(self) -> list[int]:
        return [] if self._master is None else [self._master]

    def receive(self) -> Iterator[bytes]:
        while self._master is not None:
            try:
                data = os.read(self._master, 65536)
            except (BlockingIOError, OSError):  # EIO: nobody has the slave open
                return
            if not data:
                return
            yield data

    def send(self, data: bytes) -> bool:
        if self._master is None:
            return False
        try:
            return os.write(self._master, data) == len(data)
        except OSError:
            return False

    @property
    def port(self) -> int:
        return 0

    @property
    def source_port(self) -> int:
        return 0
