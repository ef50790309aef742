"""`sard geolocate` — pixels + poses in a CSV → a GPS fix per row, or a fused fix per track.

Input columns (exact names): lat, lon, alt_m, yaw_deg, u, v, width, height and hfov_deg+vfov_deg
or fx+fy are required; pitch_deg, roll_deg (0), gimbal_pitch_deg (−90), gimbal_yaw_deg,
gimbal_roll_deg (0), gimbal_frame (earth), ppx, ppy (image centre), track are optional; other
columns pass through. Output adds est_lat, est_lon, sigma_m, status (ok | no_intersection |
invalid: <reason>); with --fuse: one row per track (track, n, est_lat, est_lon, sigma_m).

With --dem (or [geo] dem): the rays are marched over the terrain; the camera height is the
column alt_amsl_m (in the DEM's vertical datum; alt_m is then only the flat fallback's height
above ground, where no DEM covers the ray) and the output adds ground_alt_m (the terrain's
height at the fix) and terrain (dem | flat-home | flat-configured).
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import structlog

from sard.cli.args import add_config, config_of
from sard.config.geo import GeoConfig
from sard.errors import EXIT_OK, InputError, RuntimeFailure
from sard.geo.dem import Dem
from sard.geo.fix import Fixes
from sard.geo.fusion import fuse_fixes
from sard.geo.observations import Calibration, Observations, rows_to_columns
from sard.geo.uncertainty import NoiseModel
from sard.output import emit_line

log = structlog.get_logger("sard.geolocate")

MAX_INPUT_BYTES = 256 * 1024 * 1024
"""A CSV of fixes larger than this is a mistake, not an input."""

OUTPUT_COLUMNS = ("est_lat", "est_lon", "sigma_m", "status")
TERRAIN_COLUMNS = ("ground_alt_m", "terrain")
"""Added with --dem."""
FUSED_COLUMNS = ("track", "n", "est_lat", "est_lon", "sigma_m")
NO_TRACK = "all"
"""The track name of every row when the input has no ``track`` column."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "geolocate",
        help="geolocate pixels from a CSV of poses (see docs/geolocation.md)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_common_arguments(parser)
    parser.add_argument(
        "--method",
        choices=("camera", "paper"),
        default=None,
        help="camera: exact pinhole ray cast (default); paper: the seed's flat formula",
    )
    parser.add_argument(
        "--dem",
        action="append",
        default=None,
        metavar="PATH",
        help="a DEM GeoTIFF, .hgt tile or directory of them (repeatable; overrides [geo] dem): "
        "march the rays over the terrain, the camera height from alt_amsl_m",
    )
    parser.add_argument(
        "--fuse", action="store_true", help="output one fused fix per track instead of per row"
    )
    parser.add_argument(
        "--output", default="-", metavar="FILE", help="output CSV, '-' for stdout (default)"
    )
    parser.set_defaults(handler=run)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments shared with `sard calibrate`."""
    parser.add_argument(
        "--input", default="-", metavar="FILE", help="input CSV, '-' for stdin (default)"
    )
    parser.add_argument(
        "--anchor",
        choices=("bottom", "center"),
        default=None,
        help="what u, v is: bottom = the ground contact point (default), center = a standing "
        "person's box centre, [geo] center_height_m above the ground",
    )
    add_config(
        parser, "TOML config for [geo] (method, noise, range, fusion) and [camera] calibration"
    )


def read_csv(source: str) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a CSV file or stdin (``-``); `InputError` when unreadable."""
    try:
        if source == "-":
            text = sys.stdin.read()
        else:
            path = Path(source)
            if path.is_dir():
                raise InputError(f"{source}: is a directory, not a CSV file")
            if path.stat().st_size > MAX_INPUT_BYTES:
                raise InputError(f"{source}: larger than {MAX_INPUT_BYTES >> 20} MiB")
            text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError as err:
        raise InputError(f"{source}: no such file") from err
    except PermissionError as err:
        raise InputError(f"{source}: permission denied") from err
    except UnicodeDecodeError as err:
        raise InputError(f"{source}: not UTF-8 text (invalid byte at offset {err.start})") from err
    except OSError as err:
        raise InputError(f"{source}: cannot read: {err.strerror or err}") from err
    try:
        rows = [r for r in csv.reader(io.StringIO(text)) if r]
    except csv.Error as err:
        raise InputError(f"{_name(source)}: malformed CSV: {err}") from err
    if not rows:
        raise InputError(f"{_name(source)}: empty CSV (no header)")
    return [h.strip().lstrip("\ufeff") for h in rows[0]], rows[1:]


def write_csv(target: str, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    """Write a CSV to a file or to stdout (``-``, through the CLI's output layer)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    if target == "-":
        emit_line(buf.getvalue().rstrip("\n"))
        return
    try:
        Path(target).write_text(buf.getvalue(), encoding="utf-8")
    except OSError as err:
        raise RuntimeFailure(f"{target}: cannot write: {err.strerror or err}") from err


def _name(source: str) -> str:
    return "stdin" if source == "-" else source


def load_settings(args: argparse.Namespace) -> tuple[GeoConfig, Calibration]:
    """The `[geo]` section and the `[camera]` calibration of ``--config`` (or the defaults)."""
    cfg = config_of(args)
    cam = cfg.camera
    return cfg.geo, Calibration(cam.gimbal_pitch_bias_deg, cam.heading_bias_deg, cam.alt_scale)


def target_height(args: argparse.Namespace, geo: GeoConfig) -> float:
    """Height of the anchor pixel above the ground for ``--anchor`` (else ``[geo] anchor``)."""
    anchor = args.anchor or geo.anchor
    return geo.center_height_m if anchor == "center" else 0.0


def _fmt(x: float, digits: int) -> str:
    return f"{x:.{digits}f}" if np.isfinite(x) else ""


def run(args: argparse.Namespace) -> int:
    geo, calibration = load_settings(args)
    header, rows = read_csv(args.input)
    dem_paths = args.dem or geo.dem
    if dem_paths and (args.method or geo.method) != "camera":
        raise InputError("--dem needs --method camera (the paper formula is flat)")
    dem = Dem.open(dem_paths) if dem_paths else None
    obs = Observations.from_columns(rows_to_columns(header, rows), len(rows), dem=dem is not None)
    if dem is None:
        fixes = obs.fixes(
            method=args.method or geo.method,
            target_height_m=target_height(args, geo),
            calibration=calibration,
            max_range_m=geo.max_range_m,
            noise=NoiseModel.from_config(geo),
        )
    else:
        fixes = _terrain_fixes(obs, dem, geo, calibration, target_height(args, geo))
    codes = np.bincount(fixes.status, minlength=3)
    log.info(
        "geolocate_done",
        rows=len(obs),
        ok=int(codes[0]),
        no_intersection=int(codes[1]),
        invalid=int(codes[2]),
        method=args.method or geo.method,
    )
    if args.fuse:
        write_csv(args.output, FUSED_COLUMNS, fused_rows(obs, fixes, geo))
    else:
        out_header, out_rows = annotated_rows(header, rows, fixes)
        write_csv(args.output, out_header, out_rows)
    return EXIT_OK


def _terrain_fixes(
    obs: Observations, dem: Dem, geo: GeoConfig, calibration: Calibration, target_m: float
) -> Fixes:
    """Over the DEM; where it ends, flat per ``[geo] datum``: ``relative`` from ``alt_m``
    (flat-home), ``amsl`` from ``alt_amsl_m − ground_elevation_m`` (flat-configured)."""
    amsl = geo.datum == "amsl"
    return obs.terrain_fixes(
        dem,
        dem_sigma_m=geo.dem_sigma_m,
        flat_alt_m=obs["alt_amsl_m"] - geo.ground_elevation_m if amsl else obs["alt_m"],
        flat_source="flat-configured" if amsl else "flat-home",
        flat_ground_alt_m=geo.ground_elevation_m if amsl else float("nan"),
        target_height_m=target_m,
        calibration=calibration,
        max_range_m=geo.max_range_m,
        noise=NoiseModel.from_config(geo),
    )


def annotated_rows(
    header: list[str], rows: list[list[str]], fixes: Fixes
) -> tuple[list[str], list[list[str]]]:
    """The input rows unchanged plus est_lat, est_lon, sigma_m, status (replaced if present),
    and over a DEM ground_alt_m and terrain."""
    columns = OUTPUT_COLUMNS + (TERRAIN_COLUMNS if fixes.terrain is not None else ())
    out_header = list(header) + [c for c in columns if c not in header]
    where = {c: out_header.index(c) for c in columns}
    status = fixes.status_text()
    out_rows = []
    for i, row in enumerate(rows):
        cells = list(row[: len(header)]) + [""] * (len(out_header) - min(len(row), len(header)))
        cells[where["est_lat"]] = _fmt(fixes.est_lat[i], 8)
        cells[where["est_lon"]] = _fmt(fixes.est_lon[i], 8)
        cells[where["sigma_m"]] = _fmt(fixes.sigma_m[i], 3)
        cells[where["status"]] = status[i]
        if fixes.terrain is not None and fixes.ground_alt_m is not None:
            cells[where["ground_alt_m"]] = _fmt(fixes.ground_alt_m[i], 2)
            cells[where["terrain"]] = str(fixes.terrain[i]) if fixes.ok[i] else ""
        out_rows.append(cells)
    return out_header, out_rows


def fused_rows(obs: Observations, fixes: Fixes, geo: GeoConfig) -> list[list[str]]:
    """One row per track, in order of first appearance."""
    tracks = obs.track if obs.track is not None else [NO_TRACK] * len(obs)
    names = np.asarray(tracks, dtype=object)
    out = []
    for name in dict.fromkeys(tracks):
        sel = names == name
        fused = fuse_fixes(
            fixes.est_lat[sel],
            fixes.est_lon[sel],
            fixes.cov[sel],
            gate_chi2=geo.fusion_gate_chi2,
            common_sigma_m=geo.fusion_common_sigma_m,
        )
        out.append(
            [
                name,
                str(fused.n_used),
                _fmt(fused.lat, 8),
                _fmt(fused.lon, 8),
                _fmt(fused.sigma_m, 3),
            ]
        )
    return out
