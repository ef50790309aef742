"""A live scene camera for the daemon: renders the frame of *now* on the fake autopilot's clock.

`SceneSource` implements `sard.camera.FrameSource`: hand it to `sard.camera.FrameReader`
(``FrameReader(SceneSource(renderer, t0=fake.t0), fps=...)``) and every frame it gives is
rendered for scenario time ``clock.monotonic() − t0`` and stamped with that same monotonic
time, so frame and telemetry agree exactly (the fake streams ``pose_at_time`` of the same
scenario on the same clock).
"""

from __future__ import annotations

import threading

from sard.camera.source import SYSTEM_CLOCK, CameraUnavailable, Clock, Grabbed
from sitl.scene.render import RenderedFrame, SceneRenderer


class SceneSource:
    """Frames of a `SceneRenderer` at the pace of ``fps`` (default: the scene's)."""

    kind: str = "scene"

    def __init__(
        self,
        renderer: SceneRenderer,
        *,
        t0: float,
        fps: float | None = None,
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        self.renderer = renderer
        self.t0 = t0
        self.fps = fps or renderer.spec.settings.fps
        self._clock = clock
        self._open = False
        self._lock = threading.Lock()
        self.last: RenderedFrame | None = None
        """The latest rendered frame with its truth (for tests and the demo summary)."""

    @property
    def description(self) -> str:
        return f"scene:{self.renderer.spec.scenario.name}"

    @property
    def pace_hz(self) -> float | None:
        return self.fps

    def open(self) -> None:
        self._open = True

    def read(self) -> Grabbed | None:
        if not self._open:
            raise CameraUnavailable("scene source is closed")
        now = self._clock.monotonic()
        frame = self.renderer.render(now - self.t0)
        with self._lock:
            self.last = frame
        return Grabbed(frame.image, now)

    def close(self) -> None:
        self._open = False
