"""Known-truth scenes: what the fake autopilot's camera would see, with the truth of each frame.

Public API: `load_scene` / `scene_from_dict` (a scenario TOML with `[scene]`, `[[person]]` and
`[[distractor]]`), `SceneRenderer` (``render(t)``, ``render_pose(pose)``, ``frames(t0, t1)``),
`RenderedFrame` / `PersonTruth`, `SceneSource` (a `sard.camera` frame source rendering live on
the fake's clock), `write_video` / `write_dji_srt` (a clip with its sidecar and a DJI-style SRT).
See docs/e2e.md.
"""

from sitl.scene.camera import SceneCamera, View, camera_axes
from sitl.scene.render import PersonTruth, RenderedFrame, SceneRenderer
from sitl.scene.source import SceneSource
from sitl.scene.spec import (
    Distractor,
    Person,
    SceneSettings,
    SceneSpec,
    load_scene,
    scene_from_dict,
)
from sitl.scene.video import Clip, write_dji_srt, write_video

__all__ = [
    "Clip",
    "Distractor",
    "Person",
    "PersonTruth",
    "RenderedFrame",
    "SceneCamera",
    "SceneRenderer",
    "SceneSettings",
    "SceneSource",
    "SceneSpec",
    "View",
    "camera_axes",
    "load_scene",
    "scene_from_dict",
    "write_dji_srt",
    "write_video",
]
