"""Render what the fake autopilot's camera sees at a scenario time: ground, persons, distractors.

The ground is one homography (`cv2.warpPerspective`) of the texture onto the image: a plane,
level or (``[scene] slope_*_pct``) sloping, through the origin. Upright
things (standing and sitting persons, bags) are vertical billboards that turn to face the
camera, each warped onto its own projected quad, so a person seen at 45° stands up instead of
lying squashed on the ground; an upright person also gets a horizontal head-and-shoulders
cap at shoulder height, which is what a steep (nadir) view mostly sees. Flat things (lying
persons, rocks, shadows) are quads on the ground. Quads are drawn far to near.

Every frame comes with its truth: per planted person the pixel of its ground point (feet),
its visible box, and whether it is in view (`PersonTruth`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt
import pymap3d

from sitl.scenario import TruePose, pose_at_time
from sitl.scene import sprites
from sitl.scene.camera import FloatArray, SceneCamera, View, camera_axes, to_index_homography
from sitl.scene.ground import Ground, make_ground
from sitl.scene.spec import Person, SceneSpec

Image = npt.NDArray[np.uint8]
SKY_BGR = (235, 215, 190)
SHOULDER_FRACTION = 0.83
"""Height of the head-and-shoulders cap of an upright person, as a fraction of its height."""
ALPHA_VISIBLE = 0.35
"""A sprite pixel counts towards a person's box from this opacity."""

Box = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class PersonTruth:
    """Where planted person ``index`` is in one frame (pixels in the corner convention)."""

    index: int
    pose: str
    lat_deg: float
    lon_deg: float
    feet_px: tuple[float, float] | None
    """Pixel of the person's ground point; None when behind the camera."""
    box: Box | None
    """Box of the person's drawn pixels in the image; None when nothing of it is in view."""
    in_view: bool
    """The ground point is inside the image."""


@dataclass(frozen=True, slots=True)
class RenderedFrame:
    t: float
    image: Image
    pose: TruePose
    persons: list[PersonTruth] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class _Quad:
    sprite: sprites.Sprite
    corners: FloatArray
    """(4, 3) NED corners: the sprite's top-left, top-right, bottom-right, bottom-left."""
    person: int | None = None
    flat_layer: int = -1
    """Draw order of flat quads: 0 shadows, 1 other flats; -1 = upright (sorted by depth)."""


def _auto_extent(spec: SceneSpec) -> float:
    sc, st = spec.scenario, spec.settings
    f = sc.flight
    lawn = math.hypot(f.length_m, f.width_m) / 2
    reach = {"hover": 0.0, "orbit": f.radius_m}.get(f.pattern, lawn)
    tilt = f.mount_pitch_deg if f.mount == "fixed" else f.gimbal_pitch_deg
    pitch = abs(tilt) if f.pattern != "orbit" else math.degrees(
        math.atan2(f.altitude_m, f.radius_m))  # fmt: skip
    depression = max(8.0, pitch - st.vfov_deg / 2)
    view = min(250.0, 1.3 * f.altitude_m / math.tan(math.radians(depression)))
    spots = [(p.north_m, p.east_m) for p in spec.persons]
    spots += [(d.north_m, d.east_m) for d in spec.distractors]
    far = max((math.hypot(n, e) for n, e in spots), default=0.0)
    return max(math.hypot(f.center_north_m, f.center_east_m) + reach + view, far) + 10.0


class SceneRenderer:
    """Frames of a `SceneSpec` for any scenario time or pose, with their truth.

    ``width``/``height``/``hfov_deg``/``vfov_deg`` override the scene's `[scene]` settings
    (e.g. small frames in tests). Building the renderer draws the ground texture once (or
    takes ``ground``, e.g. one texture shared by many renderers of the same field).
    """

    def __init__(
        self,
        spec: SceneSpec,
        *,
        width: int | None = None,
        height: int | None = None,
        hfov_deg: float | None = None,
        vfov_deg: float | None = None,
        ground: Ground | None = None,
    ) -> None:
        st = spec.settings
        self.spec = spec
        self.camera = SceneCamera(
            width or st.width, height or st.height, hfov_deg or st.hfov_deg, vfov_deg or st.vfov_deg
        )
        extent = st.extent_m or _auto_extent(spec)
        self.ground: Ground = ground or make_ground(
            st.seed, extent, st.ground_res_m, st.max_texture_px
        )
        self._thermal = st.palette == "thermal"
        if self._thermal:
            self.ground = cool_ground(self.ground)
        self._upright = [self._person_sprites(p) for p in spec.persons]
        self._shadow_cache: dict[float, sprites.Sprite] = {}
        sun = math.radians(st.sun_azimuth_deg)
        self._away = np.array([-math.cos(sun), -math.sin(sun), 0.0])
        self._shadow_k = 1 / math.tan(math.radians(max(10.0, st.sun_elevation_deg)))
        self._distractor_sprites = [
            sprites.bag(d) if d.kind == "bag" else
            sprites.rock(d, st.seed * 1000 + i) if d.kind == "rock" else
            sprites.person_shadow(d.size_m, d.size_m * self._shadow_k)
            for i, d in enumerate(spec.distractors)
        ]  # fmt: skip

    @staticmethod
    def _person_sprites(p: Person) -> tuple[sprites.Sprite, sprites.Sprite | None]:
        if p.pose == "standing":
            return sprites.standing(p), sprites.head_top(p)
        if p.pose == "sitting":
            return sprites.sitting(p), sprites.head_top(p)
        return sprites.lying(p), None

    def view(self, pose: TruePose) -> View:
        """The camera of a true pose: position from lat/lon/AMSL, axes from the gimbal."""
        o = self.spec.scenario.origin
        n, e, d = pymap3d.geodetic2ned(
            pose.lat_deg, pose.lon_deg, pose.alt_amsl_m, o.lat_deg, o.lon_deg, o.alt_amsl_m
        )
        axes = camera_axes(pose.gimbal_yaw_deg, pose.gimbal_pitch_deg, pose.gimbal_roll_deg)
        return View(
            self.camera, np.array([float(n), float(e), float(d)]), axes, self.spec.settings.slope
        )

    def ground_down(self, north: float, east: float) -> float:
        """NED down of the ground at (north, east): the scene's plane through the origin."""
        sn, se = self.spec.settings.slope
        return -(sn * north + se * east)

    def render(self, t: float) -> RenderedFrame:
        """The frame the camera takes at scenario time ``t`` (the fake's clock)."""
        return self.render_pose(pose_at_time(self.spec.scenario, t))

    def frames(self, t0: float, t1: float, fps: float | None = None) -> Iterator[RenderedFrame]:
        """Frames at ``t0, t0 + 1/fps, …`` up to (excluding) ``t1``."""
        rate = fps or self.spec.settings.fps
        n = max(0, math.ceil((t1 - t0) * rate - 1e-9))
        for i in range(n):
            yield self.render(t0 + i / rate)

    def render_pose(self, pose: TruePose) -> RenderedFrame:
        view = self.view(pose)
        img = self._ground(view)
        quads = self._quads(view)
        boxes: dict[int, list[float]] = {}
        for q in quads:
            self._draw(img, view, q, boxes)
        truths = []
        cam = self.camera
        for i, p in enumerate(self.spec.persons):
            uv, z = view.project([[p.north_m, p.east_m, self.ground_down(p.north_m, p.east_m)]])
            feet = None if not z[0] > 0 else (float(uv[0, 0]), float(uv[0, 1]))
            inside = feet is not None and 0 <= feet[0] <= cam.width and 0 <= feet[1] <= cam.height
            b = boxes.get(i)
            truths.append(PersonTruth(
                i, p.pose, p.lat_deg, p.lon_deg, feet,
                (b[0], b[1], b[2], b[3]) if b else None, inside,
            ))  # fmt: skip
        if self._thermal:  # one grey channel, replicated, as a thermal camera's video
            img = np.ascontiguousarray(cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY),
                                                    cv2.COLOR_GRAY2BGR))  # fmt: skip
        return RenderedFrame(pose.t, img, pose, truths)

    def _ground(self, view: View) -> Image:
        cam = self.camera
        g = self.ground
        # Pick the pyramid level whose pixels are no finer than the image's at its centre.
        centre = view.ground_point(cam.width / 2, cam.height / 2)
        level = 0
        if centre is not None:
            rng = math.dist(centre, (view.position[0], view.position[1]))
            slant = math.hypot(rng, view.position[2])
            gsd = slant / cam.fx
            while level + 1 < len(g.levels) and 2 * g.res_m * 2**level < gsd:
                level += 1
        h = view.ground_homography() @ g.texture_to_ground(level)
        img = cv2.warpPerspective(
            g.levels[level], to_index_homography(h), (cam.width, cam.height),
            flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT,
        )  # fmt: skip
        a, b, c = view.ray_down_plane()
        corners = [a * u + b * v + c for u in (0, cam.width) for v in (0, cam.height)]
        scale = math.hypot(a, b) * cam.fx + 1e-12
        if min(corners) < 0.05 * scale:
            uu = np.arange(cam.width, dtype=np.float32) + 0.5
            vv = np.arange(cam.height, dtype=np.float32) + 0.5
            down = (a * uu)[None, :] + (b * vv)[:, None] + c
            norm = np.sqrt(
                ((uu - cam.width / 2) / cam.fx)[None, :] ** 2
                + ((vv - cam.height / 2) / cam.fy)[:, None] ** 2 + 1.0
            )  # fmt: skip
            sine = down / norm  # sine of the ray's depression below the horizon
            haze = np.clip(1.0 - sine / 0.05, 0.0, 1.0)[..., None]
            img = (img * (1 - haze) + np.array(SKY_BGR, np.float32) * haze).astype(np.uint8)
        return np.ascontiguousarray(img)

    def _shadow(self, height_m: float) -> sprites.Sprite:
        key = round(height_m, 3)
        if key not in self._shadow_cache:
            self._shadow_cache[key] = sprites.person_shadow(height_m, height_m * self._shadow_k)
        return self._shadow_cache[key]

    def _facing(self, view: View, north: float, east: float) -> tuple[FloatArray, FloatArray]:
        """Horizontal unit vectors (right, towards-camera) of a billboard at (north, east)."""
        to_cam = np.array([view.position[0] - north, view.position[1] - east, 0.0])
        dist = float(np.linalg.norm(to_cam))
        right_img = view.axes[0].copy()
        right_img[2] = 0.0
        if dist < 1e-3:
            fwd = view.axes[2].copy()
            fwd[2] = 0.0
            if np.linalg.norm(fwd) < 1e-6:  # nadir: image-up is −(image-down)
                fwd = -view.axes[1].copy()
                fwd[2] = 0.0
            to_cam = -fwd
            dist = float(np.linalg.norm(to_cam))
        n = to_cam / dist
        right = np.array([-n[1], n[0], 0.0])
        if float(right @ right_img) < 0:
            right = -right
        return right, n

    def _quads(self, view: View) -> list[_Quad]:
        out: list[_Quad] = []
        up = np.array([0.0, 0.0, -1.0])
        for i, p in enumerate(self.spec.persons):
            base = np.array([p.north_m, p.east_m, self.ground_down(p.north_m, p.east_m)])
            body, cap = self._upright[i]
            if p.pose == "lying":
                h = math.radians(p.heading_deg)
                along = np.array([math.cos(h), math.sin(h), 0.0])
                across = np.array([-math.sin(h), math.cos(h), 0.0])
                out.append(_Quad(body, _flat(base, along, across, body), i, 1))
                continue
            right, towards = self._facing(view, p.north_m, p.east_m)
            shadow = self._shadow(p.size_m)
            away = self._away
            side = np.array([-away[1], away[0], 0.0])
            out.append(_Quad(shadow, _flat(base + away * shadow.height_m / 2, -away, side,
                                           shadow), None, 0))  # fmt: skip
            if cap is not None:
                centre = base + up * p.size_m * SHOULDER_FRACTION
                out.append(_Quad(cap, _flat(centre, towards, right, cap), i))
            out.append(_Quad(body, _upright(base, right, up, body), i))
        for d, spr in zip(self.spec.distractors, self._distractor_sprites, strict=True):
            base = np.array([d.north_m, d.east_m, self.ground_down(d.north_m, d.east_m)])
            h = math.radians(d.heading_deg)
            along = np.array([math.cos(h), math.sin(h), 0.0])
            across = np.array([-math.sin(h), math.cos(h), 0.0])
            if d.kind == "bag":
                right, _ = self._facing(view, d.north_m, d.east_m)
                out.append(_Quad(spr, _upright(base, right, up, spr)))
            elif d.kind == "shadow":
                out.append(_Quad(spr, _flat(base + along * spr.height_m / 2, along, across, spr),
                                 None, 0))  # fmt: skip
            else:
                out.append(_Quad(spr, _flat(base, along, across, spr), None, 1))

        def key(q: _Quad) -> tuple[int, float]:
            depth = float(view.to_optical(q.corners.mean(axis=0, keepdims=True))[0, 2])
            return (q.flat_layer if q.flat_layer >= 0 else 2, -depth)

        return sorted(out, key=key)

    def _draw(self, img: Image, view: View, q: _Quad, boxes: dict[int, list[float]]) -> None:
        uv, z = view.project(q.corners)
        if not (z > 0.05).all():
            return
        cam = self.camera
        x0, y0 = math.floor(uv[:, 0].min()), math.floor(uv[:, 1].min())
        x1, y1 = math.ceil(uv[:, 0].max()), math.ceil(uv[:, 1].max())
        x0c, y0c, x1c, y1c = max(0, x0), max(0, y0), min(cam.width, x1), min(cam.height, y1)
        if x1c <= x0c or y1c <= y0c:
            return
        spr = q.sprite.bgra
        sh, sw = spr.shape[:2]
        src = np.array([[0, 0], [sw, 0], [sw, sh], [0, sh]], np.float32)
        dst = (uv - [x0c, y0c]).astype(np.float32)
        m = to_index_homography(np.asarray(cv2.getPerspectiveTransform(src, dst), np.float64))
        warped = cv2.warpPerspective(spr, m, (x1c - x0c, y1c - y0c), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)  # fmt: skip
        alpha = warped[:, :, 3:4]
        roi = img[y0c:y1c, x0c:x1c]
        roi[:] = np.clip(warped[:, :, :3] + roi * (1.0 - alpha), 0, 255).astype(np.uint8)
        if q.person is not None:
            ys, xs = np.nonzero(alpha[:, :, 0] >= ALPHA_VISIBLE)
            if len(xs):
                bx = [float(x0c + xs.min()), float(y0c + ys.min()),
                      float(x0c + xs.max() + 1), float(y0c + ys.max() + 1)]  # fmt: skip
                old = boxes.get(q.person)
                boxes[q.person] = bx if old is None else [
                    min(old[0], bx[0]), min(old[1], bx[1]), max(old[2], bx[2]), max(old[3], bx[3])
                ]  # fmt: skip


def _upright(base: FloatArray, right: FloatArray, up: FloatArray, s: sprites.Sprite) -> FloatArray:
    """Corners of a vertical billboard whose bottom-centre is ``base``."""
    half = right * s.width_m / 2
    top = up * s.height_m
    return np.stack([base - half + top, base + half + top, base + half, base - half])


def _flat(
    centre: FloatArray, along: FloatArray, across: FloatArray, s: sprites.Sprite
) -> FloatArray:
    """Corners of a horizontal quad centred on ``centre``; the sprite's top points ``along``."""
    a = along * s.height_m / 2
    c = across * s.width_m / 2
    return np.stack([centre + a - c, centre + a + c, centre - a + c, centre - a - c])


def cool_ground(ground: Ground) -> Ground:
    """The ground as a thermal camera sees it by day: grey, dim (about 35–95 of 255) and of
    little contrast, so that warm bodies drawn bright stand out as in HIT-UAV's frames."""
    levels = []
    for lv in ground.levels:
        grey = cv2.cvtColor(lv, cv2.COLOR_BGR2GRAY).astype(np.float32)
        dim = np.clip(grey * 0.45 + 25.0, 0, 255).astype(np.uint8)
        levels.append(np.ascontiguousarray(cv2.cvtColor(dim, cv2.COLOR_GRAY2BGR)))
    return Ground(tuple(levels), ground.res_m, ground.extent_m)
