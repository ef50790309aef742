"""The start-up validations of `sard run`, as one function `sard check` calls too.

`preflight` answers, without starting anything (no socket kept, no thread, no state lock):
is the webhook's signing secret there and well-formed, does the model resolve and open in
ONNX Runtime (not run), does a file camera source exist and open, does the link URL parse
(and a ``udpin`` host belong to this machine; a MAVProxy spelling is a warning saying the
MAVSDK URL it was read as), do the ``[geo] dem`` files open, do ``[tak]``'s TLS files and
``[mqtt]``'s CA bundle load.
`sard run` calls it before loading the model, so a config `sard check` passes is one the
daemon starts with, and the reverse.

A problem is an *error* when the daemon could never work with it (it exits 2), a *warning*
when it may resolve itself later: a ``/dev/video*`` or serial device not plugged in yet, an
RTSP camera not answering yet, a ``mavlink`` source whose stream is announced only once the
link runs (the reader and the link keep retrying). Each is one line that
starts with the config key it is about.

It blocks (file checks, a model load, a short TCP probe): from async code, on a thread.
"""

from __future__ import annotations

import socket
import ssl
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from pydantic import SecretStr

from sard.alerts.sender import webhook_signer
from sard.camera import make_source
from sard.camera.source import CameraUnavailable, redact
from sard.config import SardConfig
from sard.config.linkurl import serial_device
from sard.detect.detector import Detector
from sard.errors import ConfigError, SardError
from sard.geo.dem import open_dem
from sard.telemetry.udplink import udp_endpoint

RTSP_PROBE_S = 1.0
"""How long `preflight` waits for an RTSP camera's TCP port before warning it is not up."""


@dataclass(frozen=True, slots=True)
class Findings:
    """What `preflight` found: ``errors`` stop the daemon (exit 2), ``warnings`` do not."""

    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors


Say = Callable[[str], None]


def preflight(config: SardConfig, *, secret: SecretStr | None = None) -> Findings:
    """Every start-up validation of `sard run` (see the module doc); ``secret`` overrides the
    webhook secret from the environment or credentials, as `build_service`'s does."""
    found = Findings()
    error, warn = found.errors.append, found.warnings.append
    _secret(config, secret, error)
    _model(config, error)
    _camera(config, error, warn)
    _link(config, error, warn)
    _terrain(config, error)
    _tak(config, error)
    _mqtt(config, error, warn)
    _marking(config, warn)
    return found


def _lines(err: ConfigError) -> list[str]:
    return [f"{err.source}: {line}" for line in err.errors]


def _secret(config: SardConfig, secret: SecretStr | None, error: Say) -> None:
    if config.alerts.webhook_url is None:
        return
    try:
        webhook_signer(secret)
    except ConfigError as err:
        for line in _lines(err):
            error(line)


def _model(config: SardConfig, error: Say) -> None:
    """Resolved and opened (manifest, providers, input size), but no frame run."""
    try:
        Detector.from_config(config.detect, config.camera.kind, warm_up=False)
    except SardError as err:
        reason = str(err)
        error(reason if reason.startswith("detect.") else f"detect.model: {reason}")


def _camera(config: SardConfig, error: Say, warn: Say) -> None:
    src = config.camera.source
    key = "camera.source"
    try:
        source = make_source(config.camera)  # a missing file or folder, an unknown scheme
    except SardError as err:
        error(f"{key}: {err}")
        return
    if source.kind == "mavlink":
        warn(
            f"{key}: mavlink: the stream URI comes from the camera's VIDEO_STREAM_INFORMATION "
            "once the link is up (not checked here)"
        )
    elif source.kind == "v4l2":
        if not Path(src).exists():
            warn(f"{key}: {src} is not present (yet): sard waits for the device")
    elif source.kind == "rtsp":
        url = urlsplit(src)
        try:
            port = url.port or 554
        except ValueError:
            port = 0
        if not url.hostname or not port:
            error(f"{key}: {redact(src)}: expected rtsp://HOST[:PORT]/PATH")
            return
        try:
            socket.create_connection((url.hostname, port), RTSP_PROBE_S).close()
        except OSError as err:
            why = err.strerror or type(err).__name__
            warn(f"{key}: {redact(src)} not answering ({why}): sard keeps retrying")
    else:  # a video file or an image folder: it opens now, or it never will
        try:
            source.open()
        except CameraUnavailable as err:
            error(f"{key}: {err}")
        finally:
            source.close()


def _terrain(config: SardConfig, error: Say) -> None:
    """``[geo] dem``: every file and directory there and readable, a datum the daemon can use."""
    try:
        dem = open_dem(config.geo)
    except ConfigError as err:
        for line in err.errors:
            error(f"{err.source}: {line}")
        return
    if dem is not None:
        dem.close()


def _link(config: SardConfig, error: Say, warn: Say) -> None:
    url = config.telemetry.connect
    key = "telemetry.connect"
    if config.telemetry.connect_note is not None:  # a MAVProxy spelling: say what it became
        warn(f"{key}: {config.telemetry.connect_note}")
    if (device_baud := serial_device(url)) is not None:  # DEVICE:BAUD is the config's to check
        device = device_baud.rpartition(":")[0]
        if not Path(device).exists():
            warn(f"{key}: {device} is not present (yet): sard waits for the autopilot")
        return
    try:
        endpoint = udp_endpoint(url)
    except SardError as err:
        error(f"{key}: {err}")
        return
    parts = urlsplit(url)
    if endpoint is not None and endpoint[0] == "udpin":
        host, kind = endpoint[1], socket.SOCK_DGRAM
    elif parts.scheme == "tcpin" and parts.hostname:
        host, kind = parts.hostname, socket.SOCK_STREAM
    else:
        return
    # Bind the host on a free port: an address not of this machine fails as the daemon's
    # bind would, and the daemon's own port (maybe in use by a running sard) is not touched.
    try:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, kind) as probe:
            probe.bind((host, 0))
    except OSError as err:
        error(f"{key}: cannot listen on {host}: {err.strerror or err}")


def _tak(config: SardConfig, error: Say) -> None:
    """``[tak]`` on: the TLS certificate and key load, the CA too; a multicast interface is an
    address of this machine (the daemon would send nothing otherwise)."""
    tak = config.tak
    if not tak.enabled:
        return
    if tak.scheme == "tls":
        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        try:
            ctx.load_cert_chain(tak.tls_client_cert or "", tak.tls_client_key or "")
        except (OSError, ValueError) as err:  # missing file, not PEM, key of another cert
            error(f"tak.tls_client_cert: cannot load {tak.tls_client_cert} with "
                  f"{tak.tls_client_key}: {getattr(err, 'strerror', None) or err}")  # fmt: skip
        if tak.tls_ca_file is not None:
            try:
                ctx.load_verify_locations(tak.tls_ca_file)
            except (OSError, ValueError) as err:
                error(f"tak.tls_ca_file: cannot load {tak.tls_ca_file}: "
                      f"{getattr(err, 'strerror', None) or err}")  # fmt: skip
    if tak.multicast_interface is not None:
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind((tak.multicast_interface, 0))
        except OSError as err:
            error(f"tak.multicast_interface: {tak.multicast_interface} is not an address of "
                  f"this machine: {err.strerror or err}")  # fmt: skip


def _mqtt(config: SardConfig, error: Say, warn: Say) -> None:
    """``[mqtt]`` on: a CA bundle given for TLS loads (the publisher would otherwise fail at
    its first connection, in flight); one given without ``tls`` is said to be unused."""
    mqtt = config.mqtt
    if not mqtt.enabled or mqtt.ca_file is None:
        return
    if not mqtt.tls:
        warn(f"mqtt.ca_file: {mqtt.ca_file} is not used: mqtt.tls is false")
        return
    try:
        ssl.create_default_context(cafile=mqtt.ca_file)
    except (OSError, ValueError, ssl.SSLError) as err:
        error(f"mqtt.ca_file: cannot load {mqtt.ca_file}: {getattr(err, 'strerror', None) or err}")


def _marking(config: SardConfig, warn: Say) -> None:
    """An RC marking switch with marking off is configured for nothing: said, so that a pilot
    does not trust a switch that does not act (`sard.mavlink.rcswitch`)."""
    m = config.mavlink
    if m.mark_rc_channel is not None and m.rc_switch is None:
        warn(f'mavlink.mark_rc_channel: channel {m.mark_rc_channel} has no effect: mavlink.mark '
             'is "none" (nothing is marked)')  # fmt: skip
