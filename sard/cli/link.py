"""`sard link probe|send-text` — check an autopilot link by hand (operators, tests).

``probe`` connects, waits until every telemetry stream has delivered (or ``--timeout``), prints
one snapshot (position, attitude, gimbal, GPS, link) and exits 0 only if every stream delivered.
``send-text`` sends one STATUSTEXT to the autopilot (and through it to the ground station).
"""

from __future__ import annotations

import argparse
import asyncio
import time
from typing import Any

from pydantic import ValidationError

from sard.cli.args import finite
from sard.config.link import MavlinkConfig, TelemetryConfig
from sard.errors import EXIT_OK, EXIT_RUNTIME, RuntimeFailure, UsageError
from sard.mavlink.out import MavlinkOut
from sard.mavlink.statustext import SEVERITY
from sard.output import emit_json, emit_line, emit_table, emit_warning
from sard.telemetry.buffer import PoseUnavailable
from sard.telemetry.hub import POSE_STREAMS, STATE_STREAMS, TelemetryHub

REQUIRED = (*POSE_STREAMS, *STATE_STREAMS)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "link", help="probe the autopilot link, send a STATUSTEXT", description=__doc__
    )
    cmds = parser.add_subparsers(dest="link_command", metavar="ACTION", required=True)
    probe = cmds.add_parser("probe", help="print one telemetry snapshot; exit 0 if all streams")
    probe.add_argument(
        "--connect", required=True, metavar="URL", help="MAVSDK URL, e.g. udpin://0.0.0.0:14540"
    )
    probe.add_argument(
        "--timeout",
        metavar="S",
        type=finite,
        default=10.0,
        help="seconds to wait for the autopilot and its streams (default 10)",
    )
    probe.add_argument("--json", action="store_true", help="print the snapshot as one JSON line")
    probe.set_defaults(handler=run_probe)
    text = cmds.add_parser("send-text", help="send one STATUSTEXT")
    text.add_argument("text", help="the text (ASCII; MAVSDK chunks it past 50 characters)")
    text.add_argument(
        "--connect", required=True, metavar="URL", help="MAVSDK URL, e.g. udpin://0.0.0.0:14540"
    )
    text.add_argument(
        "--severity",
        choices=tuple(SEVERITY),
        default="info",
        help="MAV_SEVERITY name (default info)",
    )
    text.add_argument(
        "--timeout",
        metavar="S",
        type=finite,
        default=10.0,
        help="seconds to wait for the autopilot (default 10)",
    )
    text.set_defaults(handler=run_send_text)


def _config(url: str, timeout: float) -> TelemetryConfig:
    if not 0 < timeout <= 600:
        raise UsageError(f"--timeout {timeout:g}: must be in (0, 600]")
    try:
        config = TelemetryConfig(connect=url, connect_timeout_s=timeout)
    except ValidationError as err:
        first = err.errors()[0]
        raise UsageError(f"--connect {url!r}: {first['msg']}") from None
    if config.connect_note is not None:
        emit_warning(f"--connect {config.connect_note}")
    return config


def run_probe(args: argparse.Namespace) -> int:
    snapshot = asyncio.run(_probe(_config(args.connect, args.timeout), args.timeout))
    if args.json:
        emit_json(snapshot)
    else:
        _print_snapshot(snapshot)
    return EXIT_OK if snapshot["ok"] else EXIT_RUNTIME


async def _probe(cfg: TelemetryConfig, wait_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + wait_s
    async with TelemetryHub(cfg) as hub:
        await hub.wait_connected(timeout_s=wait_s)
        while time.monotonic() < deadline:
            state = hub.state()
            if all(state.streams[n].count > 0 for n in REQUIRED):
                break
            await asyncio.sleep(0.1)
        await asyncio.sleep(0.2)
        state = hub.state()
        pose: dict[str, Any] | None = None
        refusal = None
        try:
            p = hub.pose_at(time.monotonic())
            pose = {
                "lat_deg": p.lat_deg,
                "lon_deg": p.lon_deg,
                "alt_rel_m": p.alt_rel_m,
                "alt_amsl_m": p.alt_amsl_m,
                "yaw_deg": p.yaw_deg,
                "pitch_deg": p.pitch_deg,
                "roll_deg": p.roll_deg,
                "gimbal_yaw_deg": p.gimbal_yaw_deg,
                "gimbal_pitch_deg": p.gimbal_pitch_deg,
                "gimbal_roll_deg": p.gimbal_roll_deg,
                "fix_type": p.fix_type,
                "satellites": p.satellites,
                "age_s": p.age_s,
            }
        except PoseUnavailable as err:
            refusal = str(err)
    missing = [n for n in REQUIRED if state.streams[n].count == 0]
    link = state.as_dict()
    return {
        "ok": not missing and state.connected,
        "connect": cfg.connect,
        "missing": missing,
        "pose": pose,
        "refusal": refusal,
        "link": link,
    }


def _print_snapshot(snap: dict[str, Any]) -> None:
    link = snap["link"]
    emit_line(
        f"link {snap['connect']}: connected={link['connected']} fresh={link['fresh']} "
        f"armed={link['armed']} in_air={link['in_air']} mode={link['flight_mode']} "
        f"gps_fix={link['fix_type']} sats={link['satellites']}"
    )
    pose = snap["pose"]
    if pose is not None:
        emit_line(
            f"position {pose['lat_deg']:.7f},{pose['lon_deg']:.7f} "
            f"alt {pose['alt_rel_m']:.1f} m rel / {pose['alt_amsl_m']:.1f} m AMSL"
        )
        emit_line(
            f"attitude yaw {pose['yaw_deg']:.1f} pitch {pose['pitch_deg']:.1f} "
            f"roll {pose['roll_deg']:.1f} deg"
        )
        if pose["gimbal_pitch_deg"] is not None:
            emit_line(
                f"gimbal (earth frame) yaw {pose['gimbal_yaw_deg']:.1f} "
                f"pitch {pose['gimbal_pitch_deg']:.1f} roll {pose['gimbal_roll_deg']:.1f} deg"
            )
    else:
        emit_line(f"pose: {snap['refusal']}")
    rows = [{"stream": n, **s} for n, s in link["streams"].items()]
    emit_table(rows, ["stream", "count", "rejected", "age_s", "rate_hz"])
    if snap["missing"]:
        emit_line(f"missing: {', '.join(snap['missing'])}")


def run_send_text(args: argparse.Namespace) -> int:
    cfg = _config(args.connect, args.timeout)
    ok = asyncio.run(_send_text(cfg, args.text, args.severity, args.timeout))
    if not ok:
        raise RuntimeFailure(f"STATUSTEXT not sent on {cfg.connect}")
    emit_line(f"sent ({args.severity}): {args.text}")
    return EXIT_OK


async def _send_text(cfg: TelemetryConfig, text: str, level: str, wait_s: float) -> bool:
    async with TelemetryHub(cfg) as hub:
        await hub.wait_connected(timeout_s=wait_s)
        out = MavlinkOut(hub, MavlinkConfig(command_timeout_s=min(wait_s, 60.0)))
        ok = await out.send_text(text, level)
        await asyncio.sleep(0.2)  # let MAVSDK's sender flush the datagrams before teardown
        return ok
