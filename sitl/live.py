"""A live sard session on loopback, for the reliability suite (tests/test_fault_*, benchmarks/).

`live_peers` starts what surrounds sard in the demo — the fake autopilot flying a scenario, the
signature-checking webhook receiver — and the daemon's config for them. The service then runs
either in this process (`scene_service`) or as a child process (`child_argv`:
``python -m sitl.live``), which is what the crash loop SIGKILLs and the SIGTERM test stops: the
child runs exactly what `sard run` runs (`build_service` under `run_until_signalled`), with the
scene camera rendering on the fake autopilot's clock (``CLOCK_MONOTONIC`` is system-wide).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import secrets
import sys
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import SecretStr

from sard.camera import FrameReader
from sard.config import SardConfig, parse_config
from sard.detect.store import resolve_model
from sard.service.daemon import Service
from sard.service.wiring import build_service
from sitl.autopilot import FakeAutopilot, Profile, free_udp_port, realistic_profile
from sitl.demo import DEFAULT_SCENARIO, demo_config, scenario_path
from sitl.receiver import Receiver
from sitl.scene import SceneRenderer, SceneSource, SceneSpec, load_scene


@dataclass
class Peers:
    """The peers of one live session and the daemon's config for them."""

    fake: FakeAutopilot
    rx: Receiver
    spec: SceneSpec
    cfg: SardConfig
    secret: str
    workdir: Path
    readers: list[FrameReader] = field(default_factory=list)
    """Scene cameras opened by in-process services (for their restart counters)."""

    @property
    def state_dir(self) -> Path:
        return Path(self.cfg.service.state_dir or self.workdir / "state")


def _merge(data: dict[str, Any], overrides: dict[str, dict[str, Any]]) -> dict[str, Any]:
    out = dict(data)
    for section, values in overrides.items():
        out[section] = {**out.get(section, {}), **values}
    return out


@asynccontextmanager
async def live_peers(
    workdir: Path,
    *,
    scenario: str = DEFAULT_SCENARIO,
    scale: float = 0.5,
    model: str | None = None,
    overrides: dict[str, dict[str, Any]] | None = None,
    profile: Profile | None = None,
) -> AsyncIterator[Peers]:
    """The fake autopilot (``profile``, default `realistic_profile`: it streams only what sard
    asks for) and the receiver, up; yields them with the daemon's config."""
    spec = load_scene(scenario_path(scenario))
    # None: $SARD_MODEL, then the project's model, then the store (file checks: off the loop)
    model_path = await asyncio.to_thread(resolve_model, model)
    secret = "whsec_" + base64.b64encode(secrets.token_bytes(24)).decode()
    link = free_udp_port()
    await asyncio.to_thread(workdir.mkdir, parents=True, exist_ok=True)
    async with Receiver(secret) as rx:
        base = parse_config({"alerts": {"geocode": False}})
        cfg = demo_config(spec, link_port=link, webhook_url=rx.url, workdir=workdir,
                          model=model_path, scale=scale, base=base)  # fmt: skip
        if overrides:
            cfg = parse_config(
                _merge(cfg.model_dump(mode="json", exclude_none=True), overrides), "live config"
            )
        profile = profile or realistic_profile(spec.scenario.autopilot)
        url = f"udpout://127.0.0.1:{link}"
        with FakeAutopilot(url, scenario=spec.scenario, profile=profile) as fake:
            yield Peers(fake, rx, spec, cfg, secret, workdir)


def scene_camera(spec: SceneSpec, cfg: SardConfig, t0: float) -> Callable[[], FrameReader]:
    """A camera factory: the scene as the fake autopilot's camera sees it, on its clock."""
    renderer = SceneRenderer(
        spec, width=cfg.camera.width, height=cfg.camera.height,
        hfov_deg=cfg.camera.hfov_deg, vfov_deg=cfg.camera.vfov_deg,
    )  # fmt: skip

    def factory() -> FrameReader:
        source = SceneSource(renderer, t0=t0, fps=cfg.camera.fps)
        reader = FrameReader(
            source, fps=cfg.camera.fps, retry_interval_s=cfg.camera.retry_interval_s
        )
        return reader.start()

    return factory


def scene_service(peers: Peers, **kwargs: Any) -> Service:
    """The real daemon (`build_service`) on the scene camera, in this process."""
    make = scene_camera(peers.spec, peers.cfg, peers.fake.t0)

    def camera() -> FrameReader:
        reader = make()
        peers.readers.append(reader)
        return reader

    return build_service(peers.cfg, secret=SecretStr(peers.secret), camera_factory=camera, **kwargs)


def child_argv(peers: Peers) -> tuple[list[str], dict[str, str]]:
    """argv and environment of a child process running the daemon for these peers."""
    path = peers.workdir / "live-config.json"
    path.write_text(json.dumps(peers.cfg.model_dump(mode="json", exclude_none=True)), "utf-8")
    argv = [sys.executable, "-m", "sitl.live", "--config", str(path),
            "--scenario", str(scenario_path(peers.spec.scenario.name)),
            "--t0", repr(peers.fake.t0)]  # fmt: skip
    return argv, {**os.environ, "SARD_WEBHOOK_SECRET": peers.secret}


def main(argv: list[str] | None = None) -> int:
    """The child: `sard run` with the scene camera (secret from ``$SARD_WEBHOOK_SECRET``)."""
    from sard.logs import configure_logging
    from sard.service.signals import run_until_signalled

    parser = argparse.ArgumentParser(prog="python -m sitl.live")
    parser.add_argument("--config", type=Path, required=True)
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--t0", type=float, required=True)
    args = parser.parse_args(argv)
    cfg = parse_config(json.loads(args.config.read_text("utf-8")), str(args.config))
    spec = load_scene(scenario_path(args.scenario))
    configure_logging(cfg.service.log_level, stream=sys.stdout)
    service = build_service(cfg, camera_factory=scene_camera(spec, cfg, args.t0))
    asyncio.run(run_until_signalled(service))
    return 0


if __name__ == "__main__":
    sys.exit(main())
