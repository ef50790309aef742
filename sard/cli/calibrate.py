"""`sard calibrate` — fit gimbal-pitch bias, heading bias and altitude scale to a surveyed target.

Input: a `sard geolocate` CSV of fixes of one known point (--target LAT,LON, or per-row
gt_lat, gt_lon columns). Prints the fitted values and the error before/after (a table, or one
JSON object with --json); --cv-by COLUMN adds a leave-one-group-out check (fit without each
group, score it); --write CONFIG stores the values in the config's [camera] section, keeping
its comments.

--self needs no surveyed target: each track (or each value of --by COLUMN) is one stationary
person of unknown position, fitted jointly with the biases (default --fit
gimbal_pitch_bias_deg,heading_bias_deg); ground-truth columns are ignored. It prints each
value's standard error and each target's scatter before/after, and refuses (exit 2, with the
reason) poses that cannot separate the biases: one heading, a nadir hover, too few frames.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import tomlkit
import tomlkit.exceptions

from sard.cli.args import config_of
from sard.cli.geolocate import add_common_arguments, load_settings, read_csv, target_height
from sard.config.load import parse_config
from sard.errors import EXIT_OK, ConfigError, InputError, RuntimeFailure, UsageError
from sard.geo.calibrate import PARAMETERS, cross_validate, fit_calibration
from sard.geo.frames import BoolArray, FloatArray
from sard.geo.observations import Calibration, Observations, rows_to_columns
from sard.geo.selfcal import DEFAULT_FIT, UnobservableError, fit_self_calibration
from sard.output import emit_json, emit_line, emit_table


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "calibrate",
        help="fit camera biases to fixes of a known target",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_common_arguments(parser)
    parser.add_argument(
        "--target",
        default=None,
        metavar="LAT,LON",
        help="the target's WGS84 position (default: per-row gt_lat, gt_lon columns)",
    )
    parser.add_argument(
        "--fit",
        default=None,
        metavar="P[,P…]",
        help=f"parameters to fit (default: all of {','.join(PARAMETERS)}; with --self "
        f"{','.join(DEFAULT_FIT)})",
    )
    parser.add_argument(
        "--self",
        dest="self_cal",
        action="store_true",
        help="self-calibrate on stationary targets of unknown position (no --target)",
    )
    parser.add_argument(
        "--by",
        default=None,
        metavar="COLUMN",
        help="with --self: the column naming each stationary target (default: track)",
    )
    parser.add_argument(
        "--cv-by",
        default=None,
        metavar="COLUMN",
        help="also refit with each value of COLUMN (e.g. track) held out and score it",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--write",
        default=None,
        metavar="CONFIG",
        help="write the fitted values into CONFIG's [camera] section (created if absent)",
    )
    parser.set_defaults(handler=run)


def parse_target(text: str) -> tuple[float, float]:
    """``LAT,LON`` in degrees → floats; `UsageError` when malformed or out of range."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        lat, lon = float(parts[0]), float(parts[1])
    except ValueError as err:
        raise UsageError(f"--target must be LAT,LON in degrees, got {text!r}") from err
    if not (np.isfinite(lat) and np.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
        raise UsageError(f"--target out of range: {text!r}")
    return lat, lon


def _targets(args: argparse.Namespace, columns: dict[str, list[str]], n: int) -> tuple[
    FloatArray, FloatArray
]:  # fmt: skip
    if args.target is not None:
        lat, lon = parse_target(args.target)
        return np.full(n, lat), np.full(n, lon)
    if "gt_lat" in columns and "gt_lon" in columns:
        gt = Observations.from_columns(
            {**columns, "lat": columns["gt_lat"], "lon": columns["gt_lon"]}, n
        )
        return gt["lat"], gt["lon"]
    raise UsageError("--target LAT,LON is required (the input has no gt_lat, gt_lon columns)")


def _stats(errors: FloatArray) -> dict[str, float]:
    ok = errors[np.isfinite(errors)]
    if ok.size == 0:
        return {"n": 0, "mean_m": float("nan"), "rms_m": float("nan"), "max_m": float("nan")}
    return {
        "n": int(ok.size),
        "mean_m": float(ok.mean()),
        "rms_m": float(np.sqrt(np.mean(ok * ok))),
        "max_m": float(ok.max()),
    }


def _write_or_json(args: argparse.Namespace, cal: Calibration, report: dict[str, Any]) -> bool:
    """``--write`` the fitted biases (the report says where); True when ``--json`` printed
    the report and the human table is not wanted: the tail both calibrations share."""
    if args.write:
        write_calibration(args.write, cal)
        report["written"] = args.write
    if args.json:
        emit_json(report)
    return bool(args.json)


def _parse_fit(text: str | None, default: Sequence[str]) -> list[str]:
    if text is None:
        return list(default)
    fit = [p.strip() for p in text.split(",") if p.strip()]
    unknown = [p for p in fit if p not in PARAMETERS]
    if unknown or not fit or len(set(fit)) != len(fit):
        raise UsageError(f"--fit takes some of {','.join(PARAMETERS)}; got {text!r}")
    return fit


def run(args: argparse.Namespace) -> int:
    if args.self_cal:
        return run_self(args)
    if args.by is not None:
        raise UsageError("--by goes with --self (use --cv-by for a hold-out check)")
    fit = _parse_fit(args.fit, PARAMETERS)
    geo = config_of(args).geo
    header, rows = read_csv(args.input)
    columns = rows_to_columns(header, rows)
    if args.cv_by is not None and args.cv_by not in columns:
        raise InputError(f"--cv-by: no column {args.cv_by!r} in the input")
    obs = Observations.from_columns(columns, len(rows))
    t_lat, t_lon = _targets(args, columns, len(rows))
    height = target_height(args, geo)
    try:
        result = fit_calibration(obs, t_lat, t_lon, fit=fit, target_height_m=height)
    except ValueError as err:
        raise InputError(f"{args.input}: {err}") from err
    cal = result.calibration
    used = result.used
    report: dict[str, Any] = {
        "input": args.input,
        "fitted": {p: getattr(cal, p) for p in PARAMETERS},
        "fit": fit,
        "before": _stats(result.errors_before[used]),
        "after": _stats(result.errors_after[used]),
        "success": result.success,
        "message": result.message,
    }
    groups = columns.get(args.cv_by) if args.cv_by else None
    if obs.track is not None:
        report["by_track"] = _by_group(obs.track, result.errors_before, result.errors_after, used)
    if groups is not None:
        folds = cross_validate(obs, t_lat, t_lon, groups, fit=fit, target_height_m=height)
        report["holdout"] = [
            {
                "held_out": f.group,
                "n": f.n,
                **{p: getattr(f.calibration, p) for p in PARAMETERS},
                "mean_before_m": f.mean_before_m,
                "mean_after_m": f.mean_after_m,
                "max_after_m": f.max_after_m,
            }
            for f in folds
        ]
    if _write_or_json(args, cal, report):
        return EXIT_OK
    emit_table([{"parameter": p, "value": getattr(cal, p), "fitted": p in fit} for p in PARAMETERS])
    emit_line()
    emit_table(
        [{"": "before", **report["before"]}, {"": "after", **report["after"]}],
        ["", "n", "mean_m", "rms_m", "max_m"],
    )
    if "by_track" in report:
        emit_line()
        emit_table(report["by_track"])
    if "holdout" in report:
        emit_line()
        emit_line(f"leave-one-{args.cv_by}-out (fit without it, scored on it):")
        emit_table(report["holdout"])
    emit_line()
    emit_line(
        "note: before/after are scored on the rows that were fitted; see --cv-by for held-out "
        "errors."
    )
    if args.write:
        emit_line(f"wrote [camera] {', '.join(PARAMETERS)} to {args.write}")
    return EXIT_OK


def run_self(args: argparse.Namespace) -> int:
    """`sard calibrate --self`: the joint fit of target positions and biases."""
    if args.target is not None or args.cv_by is not None:
        raise UsageError("--self fits unknown targets: it takes no --target or --cv-by")
    fit = _parse_fit(args.fit, DEFAULT_FIT)
    geo, start = load_settings(args)
    header, rows = read_csv(args.input)
    columns = rows_to_columns(header, rows)
    by = args.by or "track"
    if by not in columns:
        where = "--by" if args.by else "the input has no track column; name one with --by"
        raise InputError(f"{where}: no column {by!r} in the input")
    obs = Observations.from_columns(columns, len(rows))
    try:
        res = fit_self_calibration(
            obs, columns[by], fit=fit, start=start, target_height_m=target_height(args, geo)
        )
    except UnobservableError as err:
        raise InputError(f"{args.input}: refused: {err}") from err
    except ValueError as err:
        raise InputError(f"{args.input}: {err}") from err
    cal = res.calibration
    report: dict[str, Any] = {
        "input": args.input,
        "method": "self",
        "by": by,
        "fitted": {p: getattr(cal, p) for p in PARAMETERS},
        "fit": list(res.fit),
        "stderr": res.stderr,
        "condition": res.condition,
        "residual_scale_m": res.residual_scale_m,
        "n": int(res.used.sum()),
        "targets": [
            {
                by: t.name,
                "n": t.n,
                "lat": t.lat,
                "lon": t.lon,
                "scatter_before_m": t.scatter_before_m,
                "scatter_after_m": t.scatter_after_m,
            }
            for t in res.targets
        ],
        "success": res.success,
        "message": res.message,
    }
    if _write_or_json(args, cal, report):
        return EXIT_OK
    emit_table(
        [
            {
                "parameter": p,
                "value": getattr(cal, p),
                "stderr": res.stderr.get(p),
                "fitted": p in res.fit,
            }
            for p in PARAMETERS
        ]
    )
    emit_line()
    # positions to 7 decimals (~1 cm), not the table's 3
    emit_table(
        [{**t, "lat": f"{t['lat']:.7f}", "lon": f"{t['lon']:.7f}"} for t in report["targets"]]
    )
    emit_line()
    emit_line(
        f"{report['n']} fixes of {len(res.targets)} target(s); condition number "
        f"{res.condition:.3g}; residual scale {res.residual_scale_m:.3f} m"
    )
    if args.write:
        emit_line(f"wrote [camera] {', '.join(PARAMETERS)} to {args.write}")
    return EXIT_OK


def _by_group(
    names: list[str], before: FloatArray, after: FloatArray, used: BoolArray
) -> list[dict[str, Any]]:
    arr = np.asarray(names, dtype=object)
    out = []
    for name in dict.fromkeys(names):
        sel = (arr == name) & used
        out.append(
            {
                "track": name,
                "n": int(sel.sum()),
                "mean_before_m": _stats(before[sel])["mean_m"],
                "mean_after_m": _stats(after[sel])["mean_m"],
            }
        )
    return out


def write_calibration(path: str, cal: Calibration) -> None:
    """Set the three `[camera]` keys in a TOML file, keeping the rest (comments included).

    The result is validated as a whole config before it replaces the file (atomically).
    """
    target = Path(path)
    try:
        text = target.read_text(encoding="utf-8") if target.exists() else ""
        doc = tomlkit.parse(text)
    except tomlkit.exceptions.ParseError as err:
        raise ConfigError(path, [f"invalid TOML: {err}"]) from err
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(path, [f"cannot read: {err}"]) from err
    camera = doc.get("camera")
    if camera is None:
        camera = tomlkit.table()
        doc["camera"] = camera
    elif not isinstance(camera, dict):
        raise ConfigError(path, ["camera: must be a table"])
    for p in PARAMETERS:
        camera[p] = round(float(getattr(cal, p)), 4)
    parse_config(doc.unwrap(), path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent or Path("."))
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(tomlkit.dumps(doc))
        os.replace(tmp, target)
    except OSError as err:
        raise RuntimeFailure(f"{path}: cannot write: {err.strerror or err}") from err
