"""`sard demo`: the whole system on loopback against a scene with known truth.

It starts the fake autopilot flying the scenario, a scene camera rendering exactly what that
autopilot's camera sees on the same clock, a webhook receiver verifying Standard Webhooks
signatures, and the real sard service (model from config → `$SARD_MODEL` → the project's model
for the camera kind → model store). It stops after the first alert (plus a short grace to catch
a duplicate) or at a deadline, and reports what happened against the truth.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import math
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import structlog
from pydantic import SecretStr

from sard.alerts.gate import REASONS
from sard.alerts.state import alerts_dir
from sard.camera import CameraUnavailable, FrameReader, Grabbed
from sard.config import SardConfig, parse_config
from sard.detect.store import BUNDLED_MODELS, resolve_model
from sard.errors import ModelError
from sard.service.daemon import Service
from sard.service.wiring import build_service
from sard.track import GroundPoint, ground_distance_m
from sitl.autopilot import FakeAutopilot, Profile, free_udp_port, realistic_profile, wait_for
from sitl.invariants import check_outgoing
from sitl.receiver import Receiver
from sitl.scene import SceneRenderer, SceneSource, SceneSpec, load_scene
from sitl.scene.terrain import has_terrain, write_scene_dem

log = structlog.get_logger("sitl.demo")

SCENARIOS = Path(__file__).with_name("scenarios")
DEFAULT_SCENARIO = "demo"
MAX_FIX_ERROR_M = 3.0
DUPLICATE_GRACE_S = 2.0
SCENE_DEM = "dem.tif"


@dataclass(frozen=True)
class DemoFaults:
    """Faults injected into a demo run (seconds after the service started): for the e2e tests."""

    webhook_503_s: float = 0.0
    """The receiver answers 503 for this long from the start."""
    link_blackhole_at_s: float | None = None
    link_blackhole_s: float = 5.0
    camera_cut_at_s: float | None = None
    camera_cut_s: float = 3.0
    wrong_mount: bool = False
    """sard is told the other camera mount than the scenario's vehicle has (a gimbal where it
    has none, `sitl/scenarios/fixed-mount.toml`; or the reverse)."""


class _CuttableScene(SceneSource):
    """The scene camera, with a window in which it fails like an unplugged camera."""

    def __init__(self, *args: Any, cut: tuple[float, float] | None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._cut = cut

    def read(self) -> Grabbed | None:
        if self._cut is not None and self._cut[0] <= time.monotonic() < self._cut[1]:
            raise CameraUnavailable("scene camera cut (fault injection)")
        return super().read()


@dataclass
class TrackResult:
    track_id: int
    lat: float
    lon: float
    sigma_m: float
    error_m: float
    hits: int


@dataclass
class DemoSummary:
    scenario: str
    persons_planted: list[dict[str, float]]
    tracks: list[TrackResult]
    persons_found_m: list[float | None]
    """Per planted person: distance to the nearest confirmed track (None: no track at all)."""
    statustext_received: list[str]
    alerts_delivered: int
    alert_ids: list[str]
    alert_error_m: float | None
    alert_model: str | None
    """The delivered alert's ``model``: the detector's name and sha256 prefix."""
    annotated_frame: str | None
    webhook_attempts: int
    camera_restarts: int
    statustext_latency_s: list[float]
    """Per STATUSTEXT: capture of the frame it reports → its first chunk at the autopilot."""
    inference_mean_s: float | None
    per_frame_error_m: list[float]
    """Every single-frame fix of the confirmed tracks: distance to the nearest planted person."""
    detections_without_pose: int
    """Detections that got no fix because the pose was stale or missing."""
    alerts_withheld: dict[str, int]
    """Tracks the launch gate held back, by reason (`sard.alerts.gate`)."""
    workdir: str
    elapsed_s: float
    health: list[str] = field(default_factory=list)
    """The daemon's health problems when the demo stopped (empty: every check ok)."""
    reasons: list[str] = field(default_factory=list)
    """Why the demo did not pass (empty when it did)."""
    fix_terrain: dict[str, int] = field(default_factory=dict)
    """Fixes made, by terrain source (`sard_fix_terrain_total`)."""
    alert_terrain: str | None = None
    """The first alert's ``fix.terrain``."""

    @property
    def passed(self) -> bool:
        return not self.reasons

    def to_json(self) -> dict[str, Any]:
        return {
            "passed": self.passed,
            "reasons": self.reasons,
            "scenario": self.scenario,
            "persons_planted": self.persons_planted,
            "tracks": [t.__dict__ for t in self.tracks],
            "persons_found_m": [None if d is None else round(d, 3) for d in self.persons_found_m],
            "statustext_received": self.statustext_received,
            "alerts_delivered": self.alerts_delivered,
            "alert_ids": self.alert_ids,
            "alert_error_m": self.alert_error_m,
            "alert_model": self.alert_model,
            "annotated_frame": self.annotated_frame,
            "webhook_attempts": self.webhook_attempts,
            "camera_restarts": self.camera_restarts,
            "statustext_latency_s": [round(x, 4) for x in self.statustext_latency_s],
            "inference_mean_s": self.inference_mean_s,
            "per_frame_error_m": [round(x, 3) for x in self.per_frame_error_m],
            "detections_without_pose": self.detections_without_pose,
            "alerts_withheld": self.alerts_withheld,
            "health": self.health,
            "workdir": self.workdir,
            "elapsed_s": round(self.elapsed_s, 2),
            "fix_terrain": self.fix_terrain,
            "alert_terrain": self.alert_terrain,
        }


def scenario_path(name_or_path: str) -> Path:
    """A scenario by name (``demo``, ``hover``… in `sitl/scenarios`) or by file path."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    return SCENARIOS / f"{name_or_path}.toml"


def planted(spec: SceneSpec, *, crew: bool = False) -> list[GroundPoint]:
    """WGS84 positions of the scene's persons searched for (``crew``: of its launch crew)."""
    o = spec.scenario.origin
    out = []
    for p in (p for p in spec.persons if p.crew == crew):
        if math.isfinite(p.lat_deg) and math.isfinite(p.lon_deg):
            lat, lon = p.lat_deg, p.lon_deg
        else:
            lat, lon, _ = pymap3d.ned2geodetic(p.north_m, p.east_m, 0.0, o.lat_deg, o.lon_deg, 0.0)
        out.append(_point(float(lat), float(lon)))
    return out


def _point(lat: float, lon: float) -> GroundPoint:
    return GroundPoint(lat, lon, np.zeros((2, 2)), 0.0)


def demo_config(
    spec: SceneSpec, *, link_port: int, webhook_url: str, workdir: Path, model: Path,
    scale: float, base: SardConfig | None = None, wrong_mount: bool = False,
    dem: Path | None = None,
) -> SardConfig:  # fmt: skip
    """The daemon's config for the demo: the scene's camera and its mount, loopback peers, a
    fresh state dir (``wrong_mount``: the other mount than the vehicle's, `DemoFaults`)."""
    st = spec.settings
    data = base.model_dump(mode="json", exclude_none=True) if base else {}
    flight = spec.scenario.flight
    fixed = (flight.mount == "fixed") != wrong_mount
    mount: dict[str, Any] = {"mount": "fixed" if fixed else "gimbal"}
    if fixed and flight.mount == "fixed":
        mount["mount_pitch_deg"] = flight.mount_pitch_deg
    data.update(
        {
            "service": {**data.get("service", {}), "state_dir": str(workdir / "state")},
            "camera": {
                **data.get("camera", {}),
                "source": f"scene:{spec.scenario.name}",
                "width": round(st.width * scale),
                "height": round(st.height * scale),
                "fps": st.fps,
                "hfov_deg": st.hfov_deg,
                "vfov_deg": st.vfov_deg,
                "kind": st.camera_kind,
                **mount,
            },
            "detect": {**data.get("detect", {}), "model": str(model)},
            "telemetry": {**data.get("telemetry", {}), "connect": f"udpin://127.0.0.1:{link_port}"},
            "mavlink": {**data.get("mavlink", {}), "statustext_interval_s": 2.0},
            "alerts": {
                **data.get("alerts", {}),
                "webhook_url": webhook_url,
                "retry_initial_s": 0.5,
            },
            "health": {**data.get("health", {}), "port": 0},
        }
    )
    if dem is not None:  # the scene's ground as a DEM
        data["geo"] = {**data.get("geo", {}), "dem": [str(dem)]}
    return parse_config(data, "demo config")


def default_scenario(base: SardConfig | None = None) -> str:
    """``demo`` (RGB) when an RGB model resolves (in a checkout: the project's own); else
    ``thermal`` when the checkout has the project's thermal model; else ``demo``, whose model
    error then names the file to fetch and where to put it."""
    try:
        resolve_model(base.detect.model if base else None, "rgb")
    except ModelError:
        bundled = BUNDLED_MODELS.get("thermal")
        if bundled is not None and bundled.is_file():
            return "thermal"
    return DEFAULT_SCENARIO


async def run_demo(
    scenario: str = DEFAULT_SCENARIO,
    *,
    workdir: Path,
    deadline_s: float = 120.0,
    scale: float = 1.0,
    base: SardConfig | None = None,
    faults: DemoFaults | None = None,
    linger_s: float = DUPLICATE_GRACE_S,
    relay: tuple[int, int] | None = None,
    profile: Profile | None = None,
    until: Callable[[Service], bool] | None = None,
    terrain: bool = True,
) -> DemoSummary:
    """Run the scenario end to end; see the module docstring.

    ``relay = (vehicle_port, sard_port)``: the link goes through a router the caller runs (a
    ground station such as MAVProxy): the fake sends to ``vehicle_port`` on 127.0.0.1, sard
    listens on ``sard_port``. ``profile``: how the fake autopilot streams (default: like a
    stock autopilot of the scenario's flavour, `realistic_profile`: nothing until sard asks, on
    ArduPilot). ``until``: after the alert, also wait (within the deadline) until this holds
    of the running service (a test's condition on its health, say). ``terrain``: give sard a
    DEM of a sloping scene's ground (False: sard assumes flat ground, to measure what the DEM
    buys).
    """
    t_start = time.monotonic()
    faults = faults or DemoFaults()
    spec = load_scene(scenario_path(scenario))
    model = await asyncio.to_thread(
        resolve_model, base.detect.model if base else None, spec.settings.camera_kind
    )
    truth = planted(spec)
    secret = "whsec_" + base64.b64encode(secrets.token_bytes(24)).decode()
    vehicle, link = relay or (0, free_udp_port())
    await asyncio.to_thread(workdir.mkdir, parents=True, exist_ok=True)
    dem = workdir / SCENE_DEM if has_terrain(spec) and terrain else None
    if dem is not None:
        await asyncio.to_thread(write_scene_dem, spec, dem)
    async with Receiver(secret) as rx:
        cfg = demo_config(spec, link_port=link, webhook_url=rx.url, workdir=workdir,
                          model=model, scale=scale, base=base,
                          wrong_mount=faults.wrong_mount, dem=dem)  # fmt: skip
        renderer = SceneRenderer(
            spec, width=cfg.camera.width, height=cfg.camera.height,
            hfov_deg=cfg.camera.hfov_deg, vfov_deg=cfg.camera.vfov_deg,
        )  # fmt: skip
        fake_to = f"udpout://127.0.0.1:{vehicle if relay else link}"
        profile = profile or realistic_profile(spec.scenario.autopilot)
        gimbal = spec.scenario.flight.mount == "gimbal"
        with FakeAutopilot(fake_to, scenario=spec.scenario, profile=profile, gimbal=gimbal) as fake:
            cut = None
            if faults.camera_cut_at_s is not None:
                cut_at = time.monotonic() + faults.camera_cut_at_s
                cut = (cut_at, cut_at + faults.camera_cut_s)

            readers: list[FrameReader] = []

            def scene_camera() -> FrameReader:
                source = _CuttableScene(renderer, t0=fake.t0, fps=cfg.camera.fps, cut=cut)
                reader = FrameReader(
                    source, fps=cfg.camera.fps, retry_interval_s=cfg.camera.retry_interval_s
                )
                readers.append(reader)
                return reader.start()

            if faults.webhook_503_s > 0:
                rx.fail_for(503, faults.webhook_503_s)
            blackhole = None
            if faults.link_blackhole_at_s is not None:
                loop = asyncio.get_running_loop()
                blackhole = loop.call_later(
                    faults.link_blackhole_at_s, fake.blackhole, faults.link_blackhole_s
                )

            service = build_service(cfg, secret=SecretStr(secret), camera_factory=scene_camera)
            task = asyncio.create_task(service.run(), name="sard service")
            try:
                await _until_alert_or_deadline(rx, fake, task, deadline_s)
                if until is not None:  # the summary then says whether it came
                    with contextlib.suppress(TimeoutError):
                        left = max(0.0, t_start + deadline_s - time.monotonic())
                        await wait_for(lambda: task.done() or until(service), left, "until")
                if rx.deliveries:
                    await asyncio.sleep(linger_s)
                health = list(service.health().problems())
            finally:
                if blackhole is not None:
                    blackhole.cancel()
                service.stop("demo finished")
                await asyncio.wait_for(task, timeout=15)
            texts = [s.text for s in fake.statustexts]
            bad_mavlink = check_outgoing(fake)  # the SITL invariant: sane lat/lon, sard's ids
            latencies = _statustext_latencies(service, fake)
            inference = service.metrics.value("sard_detect_seconds_sum")
            inferences = service.metrics.value("sard_detect_seconds_count")
            attempts = len(rx.attempts)
            restarts = sum(r.state().restarts for r in readers)
            no_pose = service.metrics.value("sard_fixes_total", status="no_pose")
            withheld: dict[str, int] = {
                r: int(n)
                for r in REASONS
                if (n := service.metrics.value("sard_alerts_withheld_total", reason=r))
            }
            fix_terrain = {
                s: int(n)
                for s in ("dem", "flat-home", "flat-configured")
                if (n := service.metrics.value("sard_fix_terrain_total", terrain=s))
            }
        deliveries = rx.deliveries
    tracks = []
    per_frame: list[float] = []
    if service.processor is not None:
        for tr in service.processor.confirmed.values():
            if truth:
                per_frame += [min(ground_distance_m(f, t) for t in truth) for f in tr.fixes]
            pos = tr.position
            if pos is not None:
                err = min(ground_distance_m(pos, t) for t in truth) if truth else math.nan
                tracks.append(TrackResult(tr.track_id, pos.lat_deg, pos.lon_deg, pos.sigma_m,
                                          err, tr.hits))  # fmt: skip
    ids = [d.id for d in deliveries]
    alert_error = None
    frame = None
    unlocated = None
    if deliveries:
        fix = deliveries[0].payload["fix"]
        if fix is None:
            unlocated = deliveries[0].payload.get("no_fix_reason")
        else:
            at = _point(float(fix["lat"]), float(fix["lon"]))
            alert_error = min(ground_distance_m(at, t) for t in truth) if truth else math.nan
        jpg = alerts_dir(workdir / "state") / f"{ids[0]}.jpg"
        frame = str(jpg) if jpg.is_file() else None
    reasons = [f"bad MAVLink out: {p}" for p in bad_mavlink]
    if len(deliveries) != 1:
        reasons.append(f"{len(deliveries)} alerts delivered, expected exactly 1")
    if alert_error is not None and not alert_error <= MAX_FIX_ERROR_M:
        reasons.append(
            f"alert fix {alert_error:.2f} m from the nearest person (> {MAX_FIX_ERROR_M} m)"
        )
    if deliveries and deliveries[0].payload["fix"] is None:
        reasons.append(f"the alert has no fix: {unlocated}")
    if not any(t.startswith("SAR PERSON ") for t in texts):
        reasons.append("the autopilot received no SAR PERSON STATUSTEXT")
    return DemoSummary(
        scenario=spec.scenario.name,
        persons_planted=[{"lat": p.lat_deg, "lon": p.lon_deg} for p in truth],
        tracks=tracks,
        persons_found_m=[
            min((ground_distance_m(p, _point(t.lat, t.lon)) for t in tracks), default=None)
            for p in truth
        ],
        statustext_received=texts,
        alerts_delivered=len(deliveries),
        alert_ids=ids,
        alert_error_m=alert_error,
        alert_model=deliveries[0].payload["model"] if deliveries else None,
        annotated_frame=frame,
        webhook_attempts=attempts,
        camera_restarts=restarts,
        statustext_latency_s=latencies,
        per_frame_error_m=per_frame,
        inference_mean_s=inference / inferences if inferences else None,
        detections_without_pose=int(no_pose),
        alerts_withheld=withheld,
        health=health,
        workdir=str(workdir),
        elapsed_s=time.monotonic() - t_start,
        fix_terrain=fix_terrain,
        alert_terrain=(deliveries[0].payload["fix"] or {}).get("terrain") if deliveries else None,
        reasons=reasons,
    )


def _statustext_latencies(service: Service, fake: FakeAutopilot) -> list[float]:
    sent = getattr(service.reporter, "sent", None)
    if not sent:
        return []
    captures: dict[str, list[float]] = {}
    for text, t_capture in sent:
        captures.setdefault(text, []).append(t_capture)
    out = []
    for rec in fake.statustexts:
        # the same text can go out twice (same rounded fix): pair with the latest capture before
        before = [t for t in captures.get(rec.text, []) if t <= rec.t_first]
        if before:
            out.append(rec.t_first - max(before))
    return out


async def _until_alert_or_deadline(
    rx: Receiver, fake: FakeAutopilot, service: asyncio.Task[None], deadline_s: float
) -> None:
    """Until a delivery and a SAR STATUSTEXT arrived, the service died, or the deadline."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end and not service.done():
        got_text = any(s.text.startswith("SAR PERSON ") for s in fake.statustexts)
        if rx.deliveries and got_text:
            return
        with_timeout = min(0.5, max(0.0, end - time.monotonic()))
        try:
            await rx.wait_for(len(rx.deliveries) + 1, within_s=with_timeout)
        except TimeoutError:
            continue
    if service.done():
        service.result()  # re-raise why the service ended
