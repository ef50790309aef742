"""Rows of the `sard geolocate` CSV contract → typed arrays, and the fixes they give.

The contract (docs/geolocation.md): required ``lat, lon, alt_m, yaw_deg, u, v, width,
height`` and ``hfov_deg + vfov_deg`` or ``fx + fy``; optional ``pitch_deg, roll_deg`` (0),
``gimbal_pitch_deg`` (−90), ``gimbal_yaw_deg, gimbal_roll_deg`` (0), ``gimbal_frame``
(earth), ``ppx, ppy`` (the image centre), ``track``. Parsing is per cell: a bad cell makes its
row invalid (with the reason) and the other rows go on; a missing required column is an
`InputError`. Pure: the CLI reads the file, this module only sees strings.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from sard.errors import InputError
from sard.geo.fix import STATUS_INVALID, Fixes, Method, ground_fix
from sard.geo.frames import FloatArray, GimbalFrame, Orientation, orientation_from_angles
from sard.geo.intrinsics import Intrinsics
from sard.geo.terrain import TerrainSource, terrain_fix
from sard.geo.uncertainty import NoiseModel

if TYPE_CHECKING:
    from sard.geo.dem import Dem

REQUIRED = ("lat", "lon", "alt_m", "yaw_deg", "u", "v", "width", "height")
DEFAULTS: dict[str, float] = {
    "pitch_deg": 0.0,
    "roll_deg": 0.0,
    "gimbal_pitch_deg": -90.0,
    "gimbal_yaw_deg": 0.0,
    "gimbal_roll_deg": 0.0,
}
INPUT_COLUMNS = (
    "lat", "lon", "alt_m", "yaw_deg", "pitch_deg", "roll_deg", "gimbal_pitch_deg",
    "gimbal_yaw_deg", "gimbal_roll_deg", "gimbal_frame", "u", "v", "width", "height",
    "hfov_deg", "vfov_deg", "fx", "fy", "ppx", "ppy", "track", "alt_amsl_m",
)  # fmt: skip
"""Every column the contract defines, in its documented order (``alt_amsl_m``: the camera's
height in the DEM's vertical datum, for ``--dem``, which then needs it instead of ``alt_m``)."""


@dataclass(frozen=True, slots=True)
class Calibration:
    """`sard calibrate`'s three corrections, as in the `[camera]` section."""

    gimbal_pitch_bias_deg: float = 0.0
    """Added to the reported gimbal pitch (degrees)."""
    heading_bias_deg: float = 0.0
    """Added to the reported heading (degrees)."""
    alt_scale: float = 1.0
    """Multiplies the height above ground."""


@dataclass(frozen=True, slots=True)
class Observations:
    """N parsed rows; ``row_error[i]`` is '' or why row i cannot be used."""

    values: Mapping[str, FloatArray]
    gimbal_body: npt.NDArray[np.bool_]
    intrinsics: Intrinsics
    track: list[str] | None
    row_error: npt.NDArray[np.object_]

    def __len__(self) -> int:
        return len(self.row_error)

    def __getitem__(self, key: str) -> FloatArray:
        return self.values[key]

    @classmethod
    def from_columns(
        cls, columns: Mapping[str, Sequence[str]], n_rows: int, *, dem: bool = False
    ) -> Observations:
        """Parse a column → cells mapping (header names as in the contract); ``dem``: the
        camera height is ``alt_amsl_m`` (required) and ``alt_m`` is optional."""
        required = tuple("alt_amsl_m" if dem and c == "alt_m" else c for c in REQUIRED)
        missing = [c for c in required if c not in columns]
        has_fov = "hfov_deg" in columns and "vfov_deg" in columns
        has_focal = "fx" in columns and "fy" in columns
        if not (has_fov or has_focal):
            missing.append("hfov_deg+vfov_deg or fx+fy")
        if missing:
            raise InputError(f"missing required column(s): {', '.join(missing)}")
        err = np.full(n_rows, "", dtype=object)

        def number(name: str, default: float | None) -> FloatArray:
            out = np.full(n_rows, np.nan if default is None else default)
            cells = columns.get(name)
            if cells is None:
                return out
            for i, cell in enumerate(cells):
                text = cell.strip() if cell is not None else ""
                if not text:
                    if default is None and not err[i]:
                        err[i] = f"empty {name}"
                    continue
                try:
                    out[i] = float(text)
                except ValueError:
                    out[i] = np.nan
                    if not err[i]:
                        err[i] = f"bad number in {name}: {text[:20]!r}"
            return out

        values = {c: number(c, None) for c in required}
        for c in ("alt_m", "alt_amsl_m"):
            if c not in values:
                values[c] = number(c, np.nan)
        values.update({c: number(c, d) for c, d in DEFAULTS.items()})
        optional = {
            c: number(c, np.nan) for c in ("hfov_deg", "vfov_deg", "fx", "fy", "ppx", "ppy")
        }
        w, h = values["width"], values["height"]
        fov = Intrinsics.from_fov(w, h, optional["hfov_deg"], optional["vfov_deg"])
        use_focal = np.isfinite(optional["fx"]) & np.isfinite(optional["fy"])
        fx = np.where(use_focal, optional["fx"], fov.fx)
        fy = np.where(use_focal, optional["fy"], fov.fy)
        no_lens = ~np.isfinite(fx) | ~np.isfinite(fy)
        err[no_lens & (err == "")] = "needs hfov_deg+vfov_deg or fx+fy"
        ppx = np.where(np.isfinite(optional["ppx"]), optional["ppx"], w / 2)
        ppy = np.where(np.isfinite(optional["ppy"]), optional["ppy"], h / 2)
        intrinsics = Intrinsics(fx, fy, ppx, ppy, w, h)

        frames = [c.strip().lower() or "earth" for c in columns.get("gimbal_frame", [""] * n_rows)]
        bad_frame = np.array([f not in ("earth", "body") for f in frames], dtype=bool)
        err[bad_frame & (err == "")] = "gimbal_frame must be earth or body"
        gimbal_body = np.array([f == "body" for f in frames], dtype=bool)
        track = list(columns["track"]) if "track" in columns else None
        return cls(values, gimbal_body, intrinsics, track, err)

    def orientation(self, calibration: Calibration | None = None) -> Orientation:
        """Per-row camera orientation, with the calibration's biases."""
        cal = calibration or Calibration()

        def build(frame: GimbalFrame) -> FloatArray:
            return orientation_from_angles(
                self["yaw_deg"],
                self["pitch_deg"],
                self["roll_deg"],
                gimbal_pitch_deg=self["gimbal_pitch_deg"],
                gimbal_yaw_deg=self["gimbal_yaw_deg"],
                gimbal_roll_deg=self["gimbal_roll_deg"],
                gimbal_frame=frame,
                heading_bias_deg=cal.heading_bias_deg,
                gimbal_pitch_bias_deg=cal.gimbal_pitch_bias_deg,
            ).matrix

        earth = build("earth")
        if not self.gimbal_body.any():
            return Orientation(earth)
        body = build("body")
        return Orientation(np.where(self.gimbal_body[:, None, None], body, earth))

    def fixes(
        self,
        *,
        method: Method = "camera",
        target_height_m: float = 0.0,
        calibration: Calibration | None = None,
        max_range_m: float = 2000.0,
        noise: NoiseModel | None = None,
    ) -> Fixes:
        """`ground_fix` of every row; rows that failed to parse are ``invalid: <reason>``."""
        cal = calibration or Calibration()
        fixes = ground_fix(
            self["lat"], self["lon"], self["alt_m"], self["u"], self["v"],
            orientation=self.orientation(cal), intrinsics=self.intrinsics,
            method=method, target_height_m=target_height_m, alt_scale=cal.alt_scale,
            max_range_m=max_range_m, noise=noise,
        )  # fmt: skip
        return self._invalidate(fixes)

    def terrain_fixes(
        self,
        dem: Dem,
        *,
        dem_sigma_m: float,
        flat_alt_m: FloatArray,
        flat_source: TerrainSource,
        flat_ground_alt_m: float = float("nan"),
        target_height_m: float = 0.0,
        calibration: Calibration | None = None,
        max_range_m: float = 2000.0,
        noise: NoiseModel | None = None,
    ) -> Fixes:
        """`terrain_fix` of every row over ``dem`` from ``alt_amsl_m`` (the DEM's datum);
        ``flat_alt_m`` is the fallback's height above the flat ground."""
        cal = calibration or Calibration()
        fixes = terrain_fix(
            self["lat"], self["lon"], self["alt_amsl_m"], self["u"], self["v"],
            orientation=self.orientation(cal), intrinsics=self.intrinsics, terrain=dem,
            resolution_m=dem.resolution_m, dem_sigma_m=dem_sigma_m, flat_alt_m=flat_alt_m,
            flat_source=flat_source, flat_ground_alt_m=flat_ground_alt_m,
            target_height_m=target_height_m, alt_scale=cal.alt_scale, max_range_m=max_range_m,
            noise=noise,
        )  # fmt: skip
        return self._invalidate(fixes)

    def _invalidate(self, fixes: Fixes) -> Fixes:
        """Rows that failed to parse are ``invalid: <reason>``, whatever the fix said."""
        bad = self.row_error != ""
        if bad.any():
            fixes.status[bad] = STATUS_INVALID
            fixes.reason[bad] = self.row_error[bad]
            for a in (fixes.est_lat, fixes.est_lon, fixes.north_m, fixes.east_m, fixes.sigma_m):
                a[bad] = np.nan
            fixes.cov[bad] = np.nan
            if fixes.ground_alt_m is not None:
                fixes.ground_alt_m[bad] = np.nan
        return fixes


def rows_to_columns(header: Sequence[str], rows: Sequence[Sequence[str]]) -> dict[str, list[str]]:
    """Transpose CSV rows (lists of cells) into a column → cells mapping; short rows pad ''."""
    names = [h.strip() for h in header]
    cols: dict[str, list[str]] = {name: [] for name in names}
    for row in rows:
        for j, name in enumerate(names):
            cols[name].append(row[j] if j < len(row) else "")
    return cols
