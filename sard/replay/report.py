"""`report.html` of a replay: the flight path, every fix with its 1-σ circle, the fused tracks,
and — with a truth — the error per frame and per track (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

import html
import math
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pymap3d

from sard.replay.run import ReplayResult, nearest_error_m
from sard.service.health import SCATTER_HINT


def _pyplot() -> tuple[ModuleType, Any]:
    """matplotlib's pyplot on the Agg backend and its `Circle`, imported when a report is
    drawn (~0.9 s): whatever imports this module without drawing does not pay for it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    return plt, Circle


def _local(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    e, n, _ = pymap3d.geodetic2enu(lat, lon, 0.0, lat0, lon0, 0.0)
    return float(e), float(n)


def _figure_map(res: ReplayResult, path: Path, lat0: float, lon0: float) -> None:
    plt, circle = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 7.5), dpi=100)
    if res.path:
        pts = np.array([_local(la, lo, lat0, lon0) for _, la, lo in res.path])
        ax.plot(pts[:, 0], pts[:, 1], "-", color="0.4", lw=1.2, label="flight path")
        ax.plot(*pts[0], "o", color="0.4", ms=5)
    cmap = plt.get_cmap("tab10")
    tracks = sorted({r["track"] for r in res.fix_rows})
    colour = {t: cmap(i % 10) for i, t in enumerate(tracks)}
    for r in res.fix_rows:
        e, n = _local(r["lat"], r["lon"], lat0, lon0)
        c = colour[r["track"]]
        ax.plot(e, n, ".", color=c, ms=3)
        if math.isfinite(r["sigma_m"]):
            ax.add_patch(circle((e, n), r["sigma_m"], fill=False, color=c, lw=0.4, alpha=0.35))
    for t in res.confirmed:
        p = t.position
        if p is None:
            continue
        e, n = _local(p.lat_deg, p.lon_deg, lat0, lon0)
        c = colour.get(t.track_id, (0.0, 0.0, 0.0, 1.0))
        ax.plot(e, n, "*", color=c, ms=14, mec="k", label=f"track {t.track_id} (fused)")
        if math.isfinite(p.sigma_m):
            ax.add_patch(circle((e, n), p.sigma_m, fill=False, color=c, lw=1.5))
    for i, (la, lo) in enumerate(res.truth):
        e, n = _local(la, lo, lat0, lon0)
        ax.plot(e, n, "x", color="green", ms=12, mew=2.5, label="truth" if i == 0 else None)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("Flight path, fixes (1-σ circles) and fused tracks")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _figure_errors(res: ReplayResult, frame_png: Path, track_png: Path) -> None:
    plt, _ = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=100)
    cmap = plt.get_cmap("tab10")
    tracks = sorted({r["track"] for r in res.fix_rows})
    for i, t in enumerate(tracks):
        rows = [r for r in res.fix_rows if r["track"] == t]
        err = [nearest_error_m(r["lat"], r["lon"], res.truth) for r in rows]
        ax.plot([r["t"] for r in rows], err, ".", color=cmap(i % 10), label=f"track {t}")
    ax.set_xlabel("video time (s)")
    ax.set_ylabel("error to the truth (m)")
    ax.set_title("Per-frame fix error")
    ax.grid(alpha=0.3)
    if tracks:
        ax.legend(fontsize=8, ncol=4)
    fig.tight_layout()
    fig.savefig(frame_png)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    names, errs, sig = [], [], []
    for t in res.confirmed:
        p = t.position
        if p is not None:
            names.append(f"#{t.track_id}")
            errs.append(nearest_error_m(p.lat_deg, p.lon_deg, res.truth))
            sig.append(p.sigma_m)
    ax.bar(names, errs, color="tab:red", label="fused error")
    ax.plot(names, sig, "k_", ms=30, mew=2, label="fused 1-σ")
    ax.set_ylabel("m")
    ax.set_title("Per-track error (confirmed tracks)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(track_png)
    plt.close(fig)


def _self_calibration(res: ReplayResult) -> str:
    """The fit on the stationary confirmed tracks, or why there is none."""
    sc = res.self_calibration
    if sc is None:
        return (
            "<p>no stationary confirmed track (≥ 8 fixes across ≥ 90° of heading) to fit "
            "the biases on</p>"
        )
    tracks = ", ".join(str(t) for t in sc["tracks"])
    if "refused" in sc:
        return f"<p>tracks {tracks}: refused: {html.escape(sc['refused'])}</p>"
    cells = "".join(
        f"<tr><td>{p}</td><td>{v:+.2f}</td><td>{sc['stderr'][p]:.2f}</td></tr>"
        for p, v in sc["fitted"].items()
    )
    return (
        f"<p>fitted on tracks {tracks} ({sc['n']} fixes; condition number "
        f"{sc['condition']:.3g}). To apply: <code>sard calibrate --self</code> on the fixes, "
        f"or set these in <code>[camera]</code>.</p><table><tr><th>parameter</th>"
        f"<th>value</th><th>standard error</th></tr>{cells}</table>"
    )


def write_report(res: ReplayResult, title: str) -> Path:
    """Write the figures and ``report.html`` into ``res.out_dir``; returns the HTML path."""
    out = res.out_dir
    ref = res.truth[0] if res.truth else (res.path[0][1:] if res.path else (0.0, 0.0))
    lat0, lon0 = float(ref[0]), float(ref[1])
    _figure_map(res, out / "map.png", lat0, lon0)
    figures = ["map.png"]
    if res.truth:
        _figure_errors(res, out / "error_per_frame.png", out / "error_per_track.png")
        figures += ["error_per_frame.png", "error_per_track.png"]
    rows = []
    for t in res.confirmed:
        p = t.position
        if p is None:
            continue
        err = nearest_error_m(p.lat_deg, p.lon_deg, res.truth)
        ratio = res.chi2_per_dof(t.track_id)
        flag = f"<b>{html.escape(SCATTER_HINT)}</b>" if res.disagree(t.track_id) else "agree"
        rows.append(
            f"<tr><td>{t.track_id}</td><td>{t.hits}</td><td>{t.median_score:.2f}</td>"
            f"<td>{len(t.fixes)}</td><td>{p.lat_deg:.7f}</td>"
            f"<td>{p.lon_deg:.7f}</td><td>{p.sigma_m:.2f}</td>"
            f"<td>{'' if math.isnan(err) else f'{err:.2f}'}</td>"
            f"<td>{'' if math.isnan(ratio) else f'{ratio:.1f}'}</td><td>{flag}</td></tr>"
        )
    warn = "".join(f"<li>{html.escape(w)}</li>" for w in res.warnings[:50])
    more = f"<li>… {len(res.warnings) - 50} more</li>" if len(res.warnings) > 50 else ""
    imgs = "".join(f'<p><img src="{f}" alt="{f}"></p>' for f in figures)
    shots = "".join(
        f'<p><img src="frames/{p.name}" alt="{p.name}" style="max-width:100%"></p>'
        for p in res.annotated[:20]
    )
    doc = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 8px}}</style></head>
<body><h1>sard replay: {html.escape(title)}</h1>
<p>{res.frames_read} frames read ({res.video.width}×{res.video.height} at {res.video.fps:g} fps),
{res.frames_posed} with telemetry, {res.frames_without_pose} outside the log;
{res.detections} detections, {res.fixes} fixes, {len(res.confirmed)} confirmed tracks;
{res.fps:.2f} frames/s (detector {res.detect_s:.1f} s of {res.wall_s:.1f} s).</p>
<h2>Confirmed tracks</h2>
<table><tr><th>track</th><th>hits</th><th>median score</th><th>fixes</th><th>lat</th>
<th>lon</th><th>σ (m)</th><th>error (m)</th><th>χ²/dof</th><th>fixes</th></tr>
{"".join(rows)}</table>
<p>χ²/dof: the scatter of a track's fixes about its fused fix against their own 1-σ (without
the GPS term they share); "{html.escape(SCATTER_HINT)}" when it exceeds both its 99.9 %
quantile and 4 (see docs/geolocation.md). Try <code>--heading-offset</code> or
<code>--time-offset</code>, or <code>sard calibrate --self</code>.</p>
<h2>Self-calibration (reported, not applied)</h2>{_self_calibration(res)}
<h2>Figures</h2>{imgs}
<h2>Annotated frames</h2>{shots or "<p>none</p>"}
<h2>Telemetry warnings</h2><ul>{warn}{more}</ul>
</body></html>
"""
    path = out / "report.html"
    path.write_text(doc, encoding="utf-8")
    return path
