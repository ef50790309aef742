"""`[tak]`: Cursor-on-Target to ATAK/WinTAK/iTAK — SA multicast or a TAK server. Off by default:
nothing is sent anywhere until ``enabled`` is set (docs/integrations.md)."""

from __future__ import annotations

import ipaddress
from urllib.parse import urlsplit

from pydantic import Field, field_validator, model_validator

from sard.config.base import Section

SCHEMES = ("udp", "udp+wo", "tcp", "tls")
"""pytak's transports: UDP (unicast or multicast; ``+wo`` write-only), TCP and TLS."""
COT_TYPE = r"^[abtrcuxy](-[A-Za-z0-9]{1,8}){1,12}$"
"""A CoT type: the atom/bits letter and up to 12 dash-separated parts (``a-f-A-M-F-Q``)."""


class TakConfig(Section):
    """Where the CoT events go and what they are; TLS needs a client certificate and key."""

    enabled: bool = Field(False, description="Send Cursor-on-Target events at all.")
    url: str = Field(
        "udp+wo://239.2.3.1:6969",
        max_length=300,
        description="`udp+wo://GROUP:PORT` (ATAK's SA multicast group is 239.2.3.1:6969), "
        "`udp://HOST:PORT` (unicast), `tcp://HOST:8087` or `tls://HOST:8089` (a TAK server).",
    )
    callsign: str = Field(
        "sard",
        min_length=1,
        max_length=40,
        pattern=r"^[A-Za-z0-9._-]+$",
        description="The drone's callsign on the map; also the start of every event's `uid`.",
    )
    person_type: str = Field(
        "b-m-p-s-m",
        max_length=80,
        pattern=COT_TYPE,
        description="CoT type of a found person (spot map marker; `a-n-G`, `b-r-f-h-c` "
        "(CASEVAC) are alternatives: docs/integrations.md).",
    )
    drone_type: str = Field(
        "a-f-A-M-F-Q",
        max_length=80,
        pattern=COT_TYPE,
        description="CoT type of the drone's own position report (friendly UAV).",
    )
    stale_s: float = Field(
        600.0,
        ge=10,
        le=86400,
        description="A person's marker is stale (greyed) this long after its last update (s).",
    )
    person_interval_s: float = Field(
        1.0,
        ge=0,
        le=60,
        description="At most one event per person this often (s; 0 = every frame it is seen).",
    )
    drone_interval_s: float = Field(
        2.0, ge=0.2, le=60, description="The drone's position event every this many seconds."
    )
    queue_size: int = Field(
        256,
        ge=1,
        le=10000,
        description="Events kept while the server is unreachable (the newest per marker; the "
        "oldest marker's dropped and counted past this).",
    )
    multicast_interface: str | None = Field(
        None,
        max_length=45,
        description="IPv4 address of the interface multicast leaves by (none = the route's).",
    )
    multicast_ttl: int = Field(
        1, ge=0, le=32, description="Multicast TTL (1 = the local network only)."
    )
    tls_client_cert: str | None = Field(
        None, max_length=4096, description="PEM client certificate for `tls://` (required)."
    )
    tls_client_key: str | None = Field(
        None, max_length=4096, description="PEM private key of that certificate (unencrypted)."
    )
    tls_ca_file: str | None = Field(
        None, max_length=4096, description="PEM CA of the TAK server (none = the system's CAs)."
    )
    tls_verify: bool = Field(
        True, description="Verify the server's certificate and host name (`tls://`)."
    )
    retry_interval_s: float = Field(
        1.0, gt=0, le=60, description="Reconnect delay to a TAK server, first 5 in a minute (s)."
    )
    retry_max_s: float = Field(
        30.0, gt=0, le=600, description="Reconnect delay cap, doubling past 5 a minute (s)."
    )

    @field_validator("url")
    @classmethod
    def _url(cls, value: str) -> str:
        parts = urlsplit(value)
        if parts.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {', '.join(SCHEMES)}: {value!r}")
        try:
            port = parts.port
        except ValueError as err:
            raise ValueError(f"bad port in {value!r}") from err
        if not parts.hostname or not port:
            raise ValueError(f"needs HOST:PORT: {value!r}")
        if parts.path not in ("", "/") or parts.query or parts.fragment:
            raise ValueError(f"only SCHEME://HOST:PORT: {value!r}")
        return value

    @field_validator("multicast_interface")
    @classmethod
    def _interface(cls, value: str | None) -> str | None:
        if value is not None:
            try:
                ipaddress.IPv4Address(value)
            except ValueError as err:
                raise ValueError(f"not an IPv4 address: {value!r} ({err})") from err
        return value

    @model_validator(mode="after")
    def _tls(self) -> TakConfig:
        if urlsplit(self.url).scheme == "tls" and not (
            self.tls_client_cert and self.tls_client_key
        ):
            raise ValueError("tls:// needs tls_client_cert and tls_client_key (TAK servers ask "
                             "for a client certificate)")  # fmt: skip
        return self

    @property
    def scheme(self) -> str:
        return urlsplit(self.url).scheme

    @property
    def multicast(self) -> bool:
        """The URL's host is a multicast group (the SA group)."""
        host = urlsplit(self.url).hostname or ""
        try:
            return ipaddress.ip_address(host).is_multicast
        except ValueError:
            return False
