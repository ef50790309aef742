"""Autopilot link URLs: MAVSDK's, and MAVProxy/pymavlink spellings read as MAVSDK's.

Integrators copy ``--master`` strings from MAVProxy and ArduPilot's companion-computer pages.
`read_link_url` takes either and returns the MAVSDK URL sard connects with, plus a note saying
what a MAVProxy spelling was read as (`sard check` and `sard run` print it, one line). The
pymavlink meanings (``mavutil.mavlink_connection``) are kept: ``udp:`` and a bare
``HOST:PORT`` *listen* (like ``udpin:``), ``udpout:`` sends, ``tcp:`` connects out,
``tcpin:`` listens; a serial device is ``/dev/X,BAUD`` (pymavlink) or ``/dev/X:BAUD``
(MAVProxy's ``link add``), and alone it gets MAVProxy's default baud.
"""

from __future__ import annotations

import termios
from urllib.parse import urlsplit

SERIAL_SCHEMES = ("serial://", "serial_flowcontrol://")
"""MAVSDK's serial links: without and with RTS/CTS hardware flow control."""
MAVSDK_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", *SERIAL_SCHEMES)

RATES = "e.g. 57600, 115200, 460800, 921600, 1500000"
MAVPROXY_BAUD = 57600
"""MAVProxy's ``--baudrate`` default: what ``--master=/dev/ttyACM0`` alone runs at."""

_PREFIXES = {
    "udpin:": ("udpin", "MAVProxy's udpin: listens"),
    "udpout:": ("udpout", "MAVProxy's udpout: sends"),
    "udp:": ("udpin", "MAVProxy's udp: listens"),
    "tcpin:": ("tcpin", "MAVProxy's tcpin: listens"),
    "tcp:": ("tcpout", "MAVProxy's tcp: connects out"),
}
_UNSUPPORTED = ("udpbcast:", "mcast:", "uds:", "unix:", "ws:", "wss:", "wsserver:")

EXPECTED = (
    "use udpin://HOST:PORT (listen), udpout://HOST:PORT (send), tcpin://, tcpout://, "
    "serial:///dev/DEVICE:BAUD or serial_flowcontrol:///dev/DEVICE:BAUD (MAVProxy's udp:, "
    "udpin:, udpout:, tcp:, tcpin:HOST:PORT and /dev/DEVICE[,BAUD] are read as these)"
)


def read_link_url(text: str) -> tuple[str, str | None]:
    """``(MAVSDK URL, note)``: the note is None for a MAVSDK URL, else says what a MAVProxy
    spelling was read as. ValueError (one line) for anything else."""
    if text.startswith(MAVSDK_SCHEMES):
        return _checked(text), None
    if "://" in text:  # e.g. MAVSDK's udp://, which never connects bound to a host (link.md)
        raise ValueError(EXPECTED)
    for prefix in _UNSUPPORTED:
        if text.startswith(prefix):
            raise ValueError(f"{text}: MAVProxy's {prefix} has no MAVSDK equivalent; {EXPECTED}")
    for prefix, (scheme, why) in _PREFIXES.items():
        if text.startswith(prefix):
            url = _checked(f"{scheme}://{text.removeprefix(prefix)}", text)
            return url, f"{text} read as {url} ({why})"
    if text.startswith("/"):
        url, why = _serial(text)
        return url, f"{text} read as {url} ({why})"
    if text.count(":") == 1:  # pymavlink: a bare HOST:PORT is udp:
        url = _checked(f"udpin://{text}", text)
        return url, f"{text} read as {url} (pymavlink's bare HOST:PORT listens, as udp:)"
    raise ValueError(EXPECTED)


def _serial(text: str) -> tuple[str, str]:
    device, comma, baud = text.rpartition(",")
    if comma:
        why = "pymavlink's DEVICE,BAUD"
    else:
        device, colon, baud = text.rpartition(":")
        why = "MAVProxy's DEVICE:BAUD"
        if not colon or not baud.isdigit():  # a device alone (by-path names hold colons)
            device, baud = text, str(MAVPROXY_BAUD)
            why = f"no baud given: MAVProxy's default {MAVPROXY_BAUD}; USB ports ignore it"
    return _checked(f"serial://{device}:{baud}", text), why


def serial_device(url: str) -> str | None:
    """``DEVICE:BAUD`` of a serial link URL (either scheme), None for any other URL."""
    for scheme in SERIAL_SCHEMES:
        if url.startswith(scheme):
            return url.removeprefix(scheme)
    return None


def _checked(url: str, given: str | None = None) -> str:
    """``url`` if it is well formed; the error names what was ``given`` (default ``url``)."""
    given = given or url
    if (device_baud := serial_device(url)) is not None:
        device, _, baud = device_baud.rpartition(":")
        if not device or not baud.isdigit() or int(baud) == 0:
            scheme = url.partition("://")[0]
            raise ValueError(f"{given}: expected {scheme}:///dev/DEVICE:BAUD")
        if not isinstance(getattr(termios, f"B{int(baud)}", None), int):
            raise ValueError(f"{given}: {int(baud)} is not a serial rate this system has ({RATES})")
        return url
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None or port == 0:
        raise ValueError(f"{given}: expected HOST:PORT with a port in 1…65535")
    return url
