"""`sard demo` — the main job on embedded defaults, on loopback, against a known-truth scene.

The fake autopilot flies the scenario, a scene camera renders what its camera sees, the real
sard service detects, geolocates, tracks and reports, and a local webhook receiver checks the
signature. Exit 0 only if exactly one alert was delivered, its fix is within 3 m of a planted
person, and the autopilot received the STATUSTEXT; else 1 (2 for bad input, no model, or a
scenario that plants no one).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
from pathlib import Path

from sard.cli.args import add_config, config_of, finite
from sard.errors import EXIT_OK, EXIT_RUNTIME, InputError
from sard.output import emit_json, emit_line, emit_table


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from sitl.catalog import demos_help  # TOML only: the heavy sitl.demo only for a run

    parser = sub.add_parser("demo", help="run the whole system against a SITL scenario",
                            description=__doc__, epilog=demos_help(),
                            formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--scenario",
                        help="a scenario below or a TOML path (default: demo; "
                        "thermal when no RGB model is found and the project's thermal model "
                        "is)")  # fmt: skip
    add_config(parser, "base config (model, detector, tracker settings)")
    parser.add_argument("--deadline", type=finite, default=120.0,
                        help="give up after this many seconds (default: 120)")  # fmt: skip
    parser.add_argument("--scale", type=finite, default=1.0,
                        help="render at this fraction of the scenario's resolution")  # fmt: skip
    parser.add_argument("--out", help="working folder (default: a new temporary folder)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.set_defaults(handler=run)


def _offered(name: str, path: Path) -> None:
    """InputError unless ``path`` is a scenario that plants someone to find (`sitl.catalog`)."""
    import tomllib

    from sitl.catalog import demos, entry

    if not path.is_file():
        raise InputError(f"scenario {name}: no such scenario file")
    try:
        planted = entry(path).planted
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return  # the scene loader names what is wrong with it
    if planted == 0:
        offered = ", ".join(e.name for e in demos())
        raise InputError(
            f"scenario {name}: plants no person to find (a flight pattern for the fake "
            f"autopilot): not a demo; demo scenarios: {offered}"
        )


def run(args: argparse.Namespace) -> int:
    from sitl.demo import default_scenario, run_demo, scenario_path

    if args.scenario is not None:
        _offered(args.scenario, scenario_path(args.scenario))
    if not (0.1 <= args.scale <= 1.0) or not (1.0 <= args.deadline <= 3600.0):
        raise InputError("--scale must be in [0.1, 1] and --deadline in [1, 3600] s")
    base = config_of(args) if args.config else None
    if args.scenario is None:
        args.scenario = default_scenario(base)
        if args.scenario == "thermal":
            emit_line("sard: note: no RGB detector model found: running the thermal scenario "
                      "with the project's thermal model (models/thermal/)",
                      stream=sys.stderr)  # fmt: skip
    workdir = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="sard-demo-"))
    summary = asyncio.run(
        run_demo(
            args.scenario, workdir=workdir, deadline_s=args.deadline, scale=args.scale, base=base
        )
    )
    if args.json:
        emit_json(summary.to_json())
    else:
        planted, confirmed = len(summary.persons_planted), len(summary.tracks)
        emit_line(f"scenario {summary.scenario}: {planted} person(s) planted, "
                  f"{confirmed} track(s) confirmed in {summary.elapsed_s:.1f} s")  # fmt: skip
        rows = [
            {**t.__dict__, "lat": f"{t.lat:.7f}", "lon": f"{t.lon:.7f}"} for t in summary.tracks
        ]
        emit_table(rows, ["track_id", "lat", "lon", "sigma_m", "error_m", "hits"])
        for n, found in enumerate(summary.persons_found_m, 1):
            where = "no confirmed track" if found is None else f"nearest track {found:.2f} m"
            emit_line(f"planted person {n}: {where}")
        for text in summary.statustext_received:
            emit_line(f"STATUSTEXT at the autopilot: {text}")
        emit_line(f"webhook deliveries: {summary.alerts_delivered} {summary.alert_ids}")
        if summary.alerts_withheld:
            held = ", ".join(f"{r} {n}" for r, n in summary.alerts_withheld.items())
            emit_line(f"alerts withheld by the launch gate (tracks): {held}")
        if summary.alert_error_m is not None:
            emit_line(f"alert fix error: {summary.alert_error_m:.2f} m")
        emit_line(f"alert model: {summary.alert_model or '-'}")
        emit_line(f"annotated frame: {summary.annotated_frame or '-'}")
        emit_line(f"health at the end: {'; '.join(summary.health) or 'all checks ok'}")
        emit_line("PASS" if summary.passed else "FAIL: " + "; ".join(summary.reasons))
    return EXIT_OK if summary.passed else EXIT_RUNTIME
