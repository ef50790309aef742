"""What is on the ground: persons and distractors at known positions, read from a scenario TOML.

The scenario file of `sitl.scenario` gains three optional tables, read here (the flight itself
stays `sitl.scenario`'s)::

    [scene]                       # renderer settings (all optional)
    seed = 7                      # ground texture, clothing colours: deterministic from this
    width = 1920                  # frames the camera delivers, and its field of view
    height = 1080
    hfov_deg = 76.0
    vfov_deg = 49.0
    fps = 10.0
    ground_res_m = 0.03           # texture metres per pixel (coarsened to fit max_texture_px)
    extent_m = 0.0                # half-size of the textured square; 0 = from the flight
    sun_azimuth_deg = 135.0       # shadows fall away from the sun
    sun_elevation_deg = 50.0

    [[person]]                    # one table per planted person
    north_m = 12.0                # metres from the origin (or lat_deg / lon_deg)
    east_m = -3.0
    pose = "standing"             # standing | sitting | lying
    height_m = 1.75               # standing/sitting: body height; lying: body length
    heading_deg = 30.0            # lying: direction of the head from the feet; others: unused
    shirt = "#d02020"             # optional clothing colours (hex RGB); default from the seed
    trousers = "#203060"
    crew = false                  # the launch crew: drawn and tracked, never to be alerted on

    [[distractor]]
    north_m = 5.0
    east_m = 8.0
    kind = "bag"                  # bag | rock | shadow (a person-shaped shadow, nobody there)
    size_m = 0.5
    heading_deg = 0.0
    colour = "#405020"

A person's position is its ground-contact point: the feet of a standing or sitting person,
the middle of a lying one.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal

import pymap3d

from sitl.scenario import Scenario, ScenarioError, read_toml, scenario_from_dict

Pose = Literal["standing", "sitting", "lying"]
DistractorKind = Literal["bag", "rock", "shadow"]
RGB = tuple[int, int, int]

SHIRTS: tuple[RGB, ...] = (
    (210, 35, 30), (235, 120, 20), (30, 80, 200), (240, 200, 30), (40, 150, 60),
    (150, 40, 160), (230, 230, 230), (20, 20, 25), (200, 60, 120), (60, 170, 200),
)  # fmt: skip
TROUSERS: tuple[RGB, ...] = (
    (35, 45, 90), (30, 30, 30), (90, 75, 55), (60, 60, 70), (120, 110, 80), (25, 60, 120),
)  # fmt: skip
SKINS: tuple[RGB, ...] = ((235, 190, 160), (200, 150, 110), (150, 100, 70), (95, 65, 45))
DEFAULT_HEIGHT = {"standing": 1.75, "sitting": 1.0, "lying": 1.75}


@dataclass(frozen=True, slots=True)
class Person:
    north_m: float
    east_m: float
    pose: Pose = "standing"
    height_m: float = 0.0
    """0 = the pose's default (1.75 m standing/lying, 1.0 m sitting)."""
    heading_deg: float = 0.0
    shirt: RGB = (210, 35, 30)
    trousers: RGB = (35, 45, 90)
    skin: RGB = (200, 150, 110)
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    crew: bool = False
    """The launch crew (the pilot at home): the demo fails if the alert goes to one of them."""

    @property
    def size_m(self) -> float:
        return self.height_m or DEFAULT_HEIGHT[self.pose]


@dataclass(frozen=True, slots=True)
class Distractor:
    north_m: float
    east_m: float
    kind: DistractorKind = "bag"
    size_m: float = 0.5
    heading_deg: float = 0.0
    colour: RGB = (70, 80, 40)
    lat_deg: float = math.nan
    lon_deg: float = math.nan


@dataclass(frozen=True, slots=True)
class SceneSettings:
    seed: int = 0
    width: int = 1920
    height: int = 1080
    hfov_deg: float = 76.0
    vfov_deg: float = 49.0
    fps: float = 10.0
    ground_res_m: float = 0.03
    extent_m: float = 0.0
    max_texture_px: int = 4096
    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 50.0
    palette: str = "rgb"
    """``rgb``, or ``thermal``: a grey frame, the ground cool and dim, what is drawn bright is
    warm (give people bright colours); the scene for a thermal camera (`camera.kind`)."""
    slope_north_pct: float = 0.0
    slope_east_pct: float = 0.0
    """The ground is a plane through the origin rising this much (%) to the north / east
    (`sitl.scene.terrain`: the demo gives sard a DEM of it)."""

    @property
    def slope(self) -> tuple[float, float]:
        """(dh/dnorth, dh/deast) of the ground plane."""
        return self.slope_north_pct / 100, self.slope_east_pct / 100

    @property
    def camera_kind(self) -> str:
        """The sard `camera.kind` that sees this scene (and picks its default model)."""
        return "thermal" if self.palette == "thermal" else "rgb"


@dataclass(frozen=True, slots=True)
class SceneSpec:
    """A scenario (the flight) plus what is on the ground and how the camera renders it."""

    scenario: Scenario
    settings: SceneSettings = field(default_factory=SceneSettings)
    persons: tuple[Person, ...] = ()
    distractors: tuple[Distractor, ...] = ()


def load_scene(path: str | Path) -> SceneSpec:
    """Read a scenario TOML with its `[scene]`, `[[person]]` and `[[distractor]]` tables.

    Errors (unreadable file, unknown key, bad value) raise `ScenarioError` naming the field.
    """
    return scene_from_dict(read_toml(path), source=str(path))


def scene_from_dict(raw: dict[str, Any], *, source: str = "scenario") -> SceneSpec:
    top = dict(raw)
    scene_raw = top.pop("scene", {})
    persons_raw = top.pop("person", [])
    distractors_raw = top.pop("distractor", [])
    scenario = scenario_from_dict(top, source=source)
    settings = _table(SceneSettings, scene_raw, f"{source}: scene", {})
    _check(settings.width > 0 and settings.height > 0, f"{source}: scene: width/height > 0")
    _check(0 < settings.hfov_deg < 180 and 0 < settings.vfov_deg < 180, f"{source}: scene: fov")
    _check(settings.fps > 0 and settings.ground_res_m > 0, f"{source}: scene: fps, ground_res_m")
    _check(settings.max_texture_px >= 64, f"{source}: scene.max_texture_px: >= 64")
    _check(settings.palette in ("rgb", "thermal"), f"{source}: scene.palette: rgb or thermal")
    _check(all(abs(s) <= 1 for s in settings.slope), f"{source}: scene.slope_*_pct: in ±100")
    rng = random.Random(settings.seed)
    o = scenario.origin
    persons = []
    for i, item in enumerate(_list(persons_raw, f"{source}: person")):
        where = f"{source}: person[{i}]"
        colours = {"shirt": rng.choice(SHIRTS), "trousers": rng.choice(TROUSERS),
                   "skin": rng.choice(SKINS)}  # fmt: skip
        person = _table(Person, _placed(item, o.lat_deg, o.lon_deg, where), where, colours)
        _check(person.pose in ("standing", "sitting", "lying"), f"{where}.pose: standing, "
               "sitting or lying")  # fmt: skip
        _check(0 <= person.height_m <= 3, f"{where}.height_m: in [0, 3]")
        persons.append(_with_latlon(person, o.lat_deg, o.lon_deg, o.alt_amsl_m))
    distractors = []
    for i, item in enumerate(_list(distractors_raw, f"{source}: distractor")):
        where = f"{source}: distractor[{i}]"
        d = _table(Distractor, _placed(item, o.lat_deg, o.lon_deg, where), where, {})
        _check(d.kind in ("bag", "rock", "shadow"), f"{where}.kind: bag, rock or shadow")
        _check(0 < d.size_m <= 5, f"{where}.size_m: in (0, 5]")
        distractors.append(_with_latlon(d, o.lat_deg, o.lon_deg, o.alt_amsl_m))
    return SceneSpec(scenario, settings, tuple(persons), tuple(distractors))


def _check(ok: bool, what: str) -> None:
    if not ok:
        raise ScenarioError(what)


def _list(raw: Any, where: str) -> list[dict[str, Any]]:
    if not isinstance(raw, list) or not all(isinstance(x, dict) for x in raw):
        raise ScenarioError(f"{where}: expected an array of tables ([[...]])")
    return raw


def _placed(item: dict[str, Any], lat0: float, lon0: float, where: str) -> dict[str, Any]:
    """Accept lat_deg/lon_deg instead of north_m/east_m (converted on the origin's plane)."""
    out = dict(item)
    has_ll = "lat_deg" in out or "lon_deg" in out
    has_ne = "north_m" in out or "east_m" in out
    if has_ll and has_ne:
        raise ScenarioError(f"{where}: give north_m/east_m or lat_deg/lon_deg, not both")
    if has_ll:
        if not ("lat_deg" in out and "lon_deg" in out):
            raise ScenarioError(f"{where}: lat_deg and lon_deg go together")
        lat, lon = out.pop("lat_deg"), out.pop("lon_deg")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (lat, lon)):
            raise ScenarioError(f"{where}: lat_deg/lon_deg: expected numbers")
        n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, lat0, lon0, 0.0)
        out["north_m"], out["east_m"] = float(n), float(e)
    out.setdefault("north_m", 0.0)
    out.setdefault("east_m", 0.0)
    return out


def _with_latlon(obj: Any, lat0: float, lon0: float, h0: float) -> Any:
    lat, lon, _ = pymap3d.ned2geodetic(obj.north_m, obj.east_m, 0.0, lat0, lon0, h0)
    return replace(obj, lat_deg=float(lat), lon_deg=float(lon))


def _colour(value: Any, where: str) -> RGB:
    if isinstance(value, str) and len(value) == 7 and value.startswith("#"):
        try:
            return (int(value[1:3], 16), int(value[3:5], 16), int(value[5:7], 16))
        except ValueError:
            pass
    raise ScenarioError(f"{where}: expected a colour '#rrggbb'")


def _table(cls: type[Any], raw: Any, where: str, defaults: dict[str, Any]) -> Any:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: expected a table")
    names = {f.name: f for f in fields(cls)} if hasattr(cls, "__dataclass_fields__") else {}
    kwargs: dict[str, Any] = dict(defaults)
    for key, value in raw.items():
        if key not in names or key in ("lat_deg", "lon_deg"):
            raise ScenarioError(f"{where}: unknown key {key!r}")
        f = names[key]
        if key in ("shirt", "trousers", "skin", "colour"):
            kwargs[key] = _colour(value, f"{where}.{key}")
            continue
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        if kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ScenarioError(f"{where}.{key}: expected a number")
            if not math.isfinite(value):
                raise ScenarioError(f"{where}.{key}: must be finite")
            kwargs[key] = float(value)
        elif kind == "bool":
            if not isinstance(value, bool):
                raise ScenarioError(f"{where}.{key}: expected true or false")
            kwargs[key] = value
        elif kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ScenarioError(f"{where}.{key}: expected an integer")
            kwargs[key] = value
        elif not isinstance(value, str):
            raise ScenarioError(f"{where}.{key}: expected a string")
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ScenarioError(f"{where}: {err}") from err
