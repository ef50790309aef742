"""The fake autopilot and a connected `TelemetryHub`, once, for the tests of sard's link.

The link tests fly the fake over loopback and talk to it through a hub; they differ only in the
flight, the seed, and what must hold before a test starts. Those are the parameters here, so a
test file states its differences at the top (``fake = fake_fixture(scenario=SURVEY, seed=7)``,
``hub = hub_fixture(ready=HEALTHY)``) and the set-up and tear-down exist once.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

import pytest

from sard.config.camera import Mount
from sard.config.link import TelemetryConfig
from sard.telemetry import PoseUnavailable, TelemetryHub
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.scenario import Scenario

Fixture = object
"""What `pytest.fixture` returns (pytest has no public name for it): assign it to a module-level
name and pytest collects it under the fixture's own name."""


@dataclass(frozen=True)
class Ready:
    """A condition the hub must reach before the test starts."""

    predicate: Callable[[TelemetryHub], object]
    timeout_s: float
    what: str


POSITION = Ready(lambda hub: hub.latest_position() is not None, 5.0, "a position")
HEALTHY = Ready(lambda hub: hub.state().healthy, 8.0, "a healthy link")
MARKABLE = Ready(
    lambda hub: (
        hub.latest_position() is not None
        and hub.armed is True
        and hub.state().flight_mode is not None
    ),
    5.0,
    "a position, armed, a flight mode",
)
"""What the marking gate reads (`sard.mavlink.out`) is known."""


def fake_fixture(*, scenario: Scenario | None = None, seed: int = 0) -> Fixture:
    """The fixture ``fake``: a started `FakeAutopilot` flying ``scenario`` (default: hover) to a
    free port on 127.0.0.1 (its `port`), stopped after the test."""

    @pytest.fixture(name="fake")
    def fake_() -> Iterator[FakeAutopilot]:
        url = f"udpout://127.0.0.1:{free_udp_port()}"
        with FakeAutopilot(url, scenario=scenario, seed=seed) as fake:
            yield fake

    return fake_


@asynccontextmanager
async def connected_hub(
    fake: FakeAutopilot,
    *,
    ready: Ready | None = None,
    mount: Mount = "gimbal",
    terrain: bool = False,
    rc: bool = False,
    **telemetry: Any,
) -> AsyncIterator[TelemetryHub]:
    """A `TelemetryHub` listening where ``fake`` sends, connected and past ``ready``. On the way
    out it checks the hub's run task is still running (it must end only when cancelled), and
    joins the loop's default executor, where mavsdk.asyncio runs its blocking calls: the
    suite's thread-leak check then sees a clean test. ``telemetry``: more `TelemetryConfig`
    settings (``connect`` included: a ``udpout`` hub for a fake that listens)."""
    settings: dict[str, Any] = {
        "connect": f"udpin://127.0.0.1:{fake.port}",
        "connect_timeout_s": 5.0,
    }
    cfg = TelemetryConfig(**(settings | telemetry))
    async with TelemetryHub(cfg, mount=mount, terrain=terrain, rc=rc) as hub:
        await hub.wait_connected(timeout_s=8.0)
        if ready is not None:
            await wait_for(lambda: ready.predicate(hub), ready.timeout_s, ready.what)
        yield hub
        assert hub.running, "the hub's run task ended on its own"
    await asyncio.get_running_loop().shutdown_default_executor()


def hub_fixture(*, ready: Ready | None = None) -> Fixture:
    """The fixture ``hub``: `connected_hub` to the ``fake`` fixture."""

    @pytest.fixture(name="hub")
    async def hub_(fake: FakeAutopilot) -> AsyncIterator[TelemetryHub]:
        async with connected_hub(fake, ready=ready) as hub:
            yield hub

    return hub_


def pose_refused(hub: TelemetryHub, *streams: str) -> bool:
    """Whether the pose for now is refused (`PoseUnavailable`) for one of ``streams``: the
    condition to wait for after a fault that starves those streams."""
    try:
        hub.pose_at(time.monotonic())
    except PoseUnavailable as err:
        return err.stream in streams
    return False
