"""Where the tests find data: what the project carries (`tests/data/`) and what only
``../shared`` has (external datasets and third-party models, for evaluations)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEST_DATA = REPO / "tests" / "data"
"""Small real files the project carries for its own tests (provenance in its README)."""
SHARED = REPO.parent / "shared"
PAPER_MEASUREMENTS = TEST_DATA / "paper" / "measurements.csv"
DJI_SRT = TEST_DATA / "dji" / "Demo_15m90d_Data.srt"


def shared_file(relative: str) -> Path:
    """``../shared/<relative>``, or skip the test naming the missing file."""
    path = SHARED / relative
    if not path.exists():
        pytest.skip(f"an evaluation on external data: needs {path} (the ../shared folder)")
    return path


ORBIT_SCENE = {
    "name": "labelled-orbit",
    "flight": {"pattern": "orbit", "altitude_m": 15.0, "radius_m": 15.0, "speed_m_s": 3.0,
               "climb_rate_m_s": 20.0},
    "scene": {"seed": 4, "width": 640, "height": 360, "ground_res_m": 0.08, "extent_m": 35.0},
    "person": [{"north_m": 0.0, "east_m": 0.0, "pose": "standing", "shirt": "#d02020"},
               {"north_m": 4.0, "east_m": -3.0, "pose": "standing", "shirt": "#2040d0"}],
    "distractor": [{"north_m": 3.0, "east_m": 2.0, "kind": "bag"}],
}  # fmt: skip
"""An orbit around two standing people: each render a different view, its boxes known."""


def rendered_dataset(root: Path, frames: int = 8) -> Path:
    """A labelled person set in the layout of ``../shared/data/aerial/*`` (``images/``,
    ``labels/`` in YOLO format, ``splits/eval.txt``), rendered from `ORBIT_SCENE`: real pixels
    with exact labels, for the tests of `sard eval` that are about the tool, not a dataset."""
    import cv2

    from sitl.scene import SceneRenderer, scene_from_dict

    renderer = SceneRenderer(scene_from_dict(ORBIT_SCENE))
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    (root / "splits").mkdir()
    listed = []
    for k in range(frames):
        frame = renderer.render(1.0 + 0.7 * k)
        h, w = frame.image.shape[:2]
        name = f"orbit_{k:02d}"
        assert cv2.imwrite(str(root / "images" / f"{name}.png"), frame.image)
        rows = [
            f"0 {(x0 + x1) / 2 / w:.6f} {(y0 + y1) / 2 / h:.6f} {(x1 - x0) / w:.6f} "
            f"{(y1 - y0) / h:.6f}"
            for p in frame.persons
            if p.in_view and p.box is not None
            for x0, y0, x1, y1 in [p.box]
        ]
        (root / "labels" / f"{name}.txt").write_text("".join(r + "\n" for r in rows))
        listed.append(f"images/{name}.png")
    (root / "splits" / "eval.txt").write_text("\n".join(listed) + "\n")
    return root
