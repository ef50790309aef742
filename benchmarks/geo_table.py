"""The tables of docs/geolocation.md on the paper's 60 measurements, and its figure.

    .venv/bin/python benchmarks/geo_table.py --figure docs/img/geolocation.png
        [--input ../shared/data/paper-geolocation/measurements.csv]

Prints Markdown: per-condition errors of `paper` and `camera`, fused fixes per condition,
calibration fitted and scored on the same rows, and held-out scores (leave-one-condition-out,
and fit on one altitude / score on the other).
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pymap3d

from sard.geo import Observations, cross_validate, fit_calibration, fuse_fixes
from sard.geo.calibrate import PARAMETERS
from sard.geo.fix import Fixes
from sard.geo.observations import rows_to_columns

DEFAULT_INPUT = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "data"
    / "paper-geolocation"
    / "measurements.csv"
)


def _load(path: Path) -> tuple[Observations, dict[str, list[str]]]:
    with path.open(encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    cols = rows_to_columns(rows[0], rows[1:])
    return Observations.from_columns(cols, len(rows) - 1), cols


def _f(cols: dict[str, list[str]], name: str) -> np.ndarray:
    return np.array([float(x) for x in cols[name]])


def _err(lat: np.ndarray, lon: np.ndarray, gt_lat: np.ndarray, gt_lon: np.ndarray) -> np.ndarray:
    n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, gt_lat, gt_lon, 0.0)
    return np.asarray(np.hypot(n, e))


def _table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    def cell(x: object) -> str:
        return f"{x:.2f}" if isinstance(x, float) else str(x)

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return "\n".join(lines)


def _fused_err(fixes: Fixes, sel: np.ndarray, gt: tuple[float, float]) -> tuple[float, float]:
    fused = fuse_fixes(fixes.est_lat[sel], fixes.est_lon[sel], fixes.cov[sel])
    return float(_err(np.array(fused.lat), np.array(fused.lon), *map(np.array, gt))), fused.sigma_m


def _mean_err(fixes: Fixes, sel: np.ndarray, gt: tuple[float, float]) -> float:
    lat, lon = fixes.est_lat[sel].mean(), fixes.est_lon[sel].mean()
    return float(_err(np.array(lat), np.array(lon), *map(np.array, gt)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--input", type=Path, default=DEFAULT_INPUT)
    parser.add_argument("--figure", type=Path, default=None, help="also write the PNG figure")
    args = parser.parse_args()
    obs, cols = _load(args.input)
    tracks = np.array(cols["track"])
    names = list(dict.fromkeys(cols["track"]))
    gt_lat, gt_lon = _f(cols, "gt_lat"), _f(cols, "gt_lon")
    gt = (float(gt_lat[0]), float(gt_lon[0]))
    paper = obs.fixes(method="paper")
    camera = obs.fixes(method="camera")
    e_paper = _err(paper.est_lat, paper.est_lon, gt_lat, gt_lon)
    e_camera = _err(camera.est_lat, camera.est_lon, gt_lat, gt_lon)
    published = _f(cols, "paper_error_m")
    repro = max(
        np.abs(paper.est_lat - _f(cols, "paper_est_lat")).max(),
        np.abs(paper.est_lon - _f(cols, "paper_est_lon")).max(),
    )

    # The gimbal pitch that would put each row's pixel ray through the ground truth
    # (in the vertical plane of the heading): what a perfect pitch calibration would need.
    n_gt, e_gt, _ = pymap3d.geodetic2ned(gt_lat, gt_lon, 0.0, obs["lat"], obs["lon"], 0.0)
    depression = np.degrees(np.arctan2(obs["alt_m"], np.hypot(n_gt, e_gt)))
    below = np.degrees(np.arctan((obs["v"] - obs.intrinsics.ppy) / obs.intrinsics.fy))
    implied_pitch = -(depression - below)
    print(f"`paper` reproduces the published estimates to {repro:.1e}° (max over 60 rows).\n")
    print("### Per-frame error (m), nominal angles\n")
    rows: list[list[object]] = []
    for name in names:
        s = tracks == name
        rows.append(
            [
                name,
                int(s.sum()),
                published[s].mean(),
                e_paper[s].mean(),
                e_paper[s].max(),
                e_camera[s].mean(),
                e_camera[s].max(),
                camera.sigma_m[s].mean(),
                f"{implied_pitch[s].mean():.1f} ± {implied_pitch[s].std():.1f}",
            ]
        )
    rows.append(
        [
            "all",
            len(tracks),
            published.mean(),
            e_paper.mean(),
            e_paper.max(),
            e_camera.mean(),
            e_camera.max(),
            camera.sigma_m.mean(),
            "–",
        ]
    )
    print(
        _table(
            [
                "condition",
                "n",
                "published mean",
                "paper mean",
                "paper max",
                "camera mean",
                "camera max",
                "camera sigma_m",
                "implied gimbal pitch (°)",
            ],
            rows,
        )
    )

    print("\n### Fused per condition (m from the target)\n")
    rows = []
    for name in names:
        s = tracks == name
        fp, _ = _fused_err(paper, s, gt)
        fc, sc = _fused_err(camera, s, gt)
        rows.append([name, _mean_err(paper, s, gt), fp, _mean_err(camera, s, gt), fc, sc])
    print(
        _table(
            [
                "condition",
                "paper: plain mean",
                "paper: fused",
                "camera: plain mean",
                "camera: fused",
                "camera: fused sigma_m",
            ],
            rows,
        )
    )

    print("\n### Calibration (`camera` method)\n")
    oblique = np.array(["oblique" in t for t in tracks])
    fits = {
        "all 60, 3 parameters": fit_calibration(obs, gt_lat, gt_lon),
        "oblique 30, pitch+heading": fit_calibration(
            obs, gt_lat, gt_lon, fit=PARAMETERS[:2], rows=oblique
        ),
        "oblique 30, 3 parameters": fit_calibration(obs, gt_lat, gt_lon, rows=oblique),
    }
    header = ["fitted on", *PARAMETERS, *(f"{n} mean" for n in names)]
    rows = [["(none)", 0.0, 0.0, 1.0, *(e_camera[tracks == n].mean() for n in names)]]
    for label, res in fits.items():
        c = res.calibration
        rows.append(
            [
                label,
                c.gimbal_pitch_bias_deg,
                c.heading_bias_deg,
                c.alt_scale,
                *(res.errors_after[tracks == n].mean() for n in names),
            ]
        )
    print("Scored on all four conditions; the rows a fit used are scored in-sample.\n")
    print(_table(header, rows))

    print("\n### Held out: fit without a condition, score it (`camera` mean error, m)\n")
    rows = []
    for fit, label in ((PARAMETERS, "3 parameters"), (PARAMETERS[:2], "pitch+heading")):
        for f in cross_validate(obs, gt_lat, gt_lon, cols["track"], fit=fit):
            c = f.calibration
            rows.append(
                [
                    label,
                    f"all but {f.group}",
                    f.group,
                    c.gimbal_pitch_bias_deg,
                    c.heading_bias_deg,
                    c.alt_scale,
                    f.mean_before_m,
                    f.mean_after_m,
                ]
            )
    obl = [n for n in names if "oblique" in n]
    for train, test in ((obl[0], obl[1]), (obl[1], obl[0])):
        res = fit_calibration(obs, gt_lat, gt_lon, fit=PARAMETERS[:2], rows=tracks == train)
        s = tracks == test
        c = res.calibration
        rows.append(
            [
                "pitch+heading",
                train,
                test,
                c.gimbal_pitch_bias_deg,
                c.heading_bias_deg,
                c.alt_scale,
                res.errors_before[s].mean(),
                res.errors_after[s].mean(),
            ]
        )
    print(_table(["fit", "fitted on", "scored on", *PARAMETERS, "before", "after"], rows))

    print("\n### Fused after calibration (oblique fit applied to the oblique flights)\n")
    cal = fits["oblique 30, pitch+heading"].calibration
    calibrated = obs.fixes(calibration=cal)
    rows = []
    for name in obl:
        s = tracks == name
        fc, sc = _fused_err(calibrated, s, gt)
        e = _err(calibrated.est_lat[s], calibrated.est_lon[s], gt_lat[s], gt_lon[s])
        rows.append([name, e_camera[s].mean(), e.mean(), _mean_err(calibrated, s, gt), fc, sc])
    print(
        _table(
            [
                "condition",
                "per-frame before",
                "per-frame after",
                "plain mean after",
                "fused after",
                "fused sigma_m",
            ],
            rows,
        )
    )

    if args.figure is not None:
        _figure(
            args.figure,
            obs,
            tracks=tracks,
            names=names,
            gt=gt,
            paper=paper,
            camera=camera,
            calibrated=obs.fixes(calibration=cal),
        )
        print(f"\nwrote {args.figure}")


def _figure(
    path: Path,
    obs: Observations,
    *,
    tracks: np.ndarray,
    names: list[str],
    gt: tuple[float, float],
    paper: Fixes,
    camera: Fixes,
    calibrated: Fixes,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 5.5), gridspec_kw={"width_ratios": [1.3, 0.9, 1.2]})
    _conventions(axes[0], axes[1])
    ax = axes[2]
    markers = dict(zip(names, "o^sD", strict=False))
    oblique = np.array(["oblique" in t for t in tracks])
    series = (
        (paper, np.ones_like(oblique), "tab:blue", "paper"),
        (camera, np.ones_like(oblique), "tab:red", "camera, nominal angles"),
        (calibrated, oblique, "tab:green", "camera, calibrated (oblique fit)"),
    )
    for fixes, rows, colour, label in series:
        n, e, _ = pymap3d.geodetic2ned(fixes.est_lat, fixes.est_lon, 0.0, gt[0], gt[1], 0.0)
        for name in names:
            s = (tracks == name) & rows
            ax.scatter(e[s], n[s], s=16, c=colour, marker=markers[name], alpha=0.65)
        ax.scatter([], [], s=30, c=colour, marker="o", label=label)
    for name in names:
        ax.scatter(
            [], [], s=30, facecolors="none", edgecolors="k", marker=markers[name], label=name
        )
    ax.plot([0], [0], "k+", markersize=16, mew=2, label="ground truth")
    ax.set_aspect("equal")
    ax.set_xlim(-8, 8)
    ax.set_xlabel("east of the target (m)")
    ax.set_ylabel("north of the target (m)")
    ax.set_title("The 60 fixes: colour = method, marker = condition")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.grid(alpha=0.3)
    del obs
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _conventions(side: object, top: object) -> None:
    """Side view (pitch, height, forward shift) and top view (heading, image axes)."""
    import matplotlib.axes

    assert isinstance(side, matplotlib.axes.Axes) and isinstance(top, matplotlib.axes.Axes)
    h = 30.0
    side.plot([-5, 60], [0, 0], "k-", lw=1)
    side.plot([0], [h], "ks", markersize=9)
    for ang, style, label in (
        (45, "r-", "boresight, gimbal pitch −45°"),
        (45 + 24.5, "r:", "top/bottom of the 49° vertical FOV"),
        (45 - 24.5, "r:", None),
    ):
        x = h / np.tan(np.radians(ang))
        side.plot([0, x], [h, 0], style, label=label)
    side.annotate("", xy=(0, 0), xytext=(0, h), arrowprops={"arrowstyle": "<->"})
    side.text(1, h / 2, "alt_m (height above the\nground under the target)", fontsize=8)
    side.annotate("", xy=(h, -2), xytext=(0, -2), arrowprops={"arrowstyle": "<->", "color": "b"})
    side.text(h / 2 - 8, -5.5, "paper's shift h·tan(90°+p)", color="b", fontsize=8)
    side.text(-4, h + 5, "down = +z (NED); pitch 0 = level, −90 = nadir", fontsize=8)
    side.set_xlim(-5, 60)
    side.set_ylim(-8, h + 8)
    side.set_ylabel("height (m)")
    side.set_aspect("equal")
    side.set_title("Side view: the ray meets the ground plane")
    side.legend(fontsize=7, loc="center right")
    side.set_xlabel("forward (m)")

    psi = np.radians(30.0)
    fwd = np.array([np.sin(psi), np.cos(psi)])  # (east, north)
    right = np.array([np.cos(psi), -np.sin(psi)])
    top.arrow(0, 0, 0, 1, head_width=0.05, color="k")
    top.text(0.03, 1.02, "N", fontsize=10)
    top.arrow(0, 0, 1, 0, head_width=0.05, color="k")
    top.text(1.02, 0.03, "E", fontsize=10)
    top.arrow(0, 0, *(0.8 * fwd), head_width=0.05, color="r")
    top.text(
        0.85 * fwd[0], 0.85 * fwd[1], "heading ψ (yaw 30°):\nnose, image up", color="r", fontsize=8
    )
    top.arrow(0, 0, *(0.6 * right), head_width=0.05, color="g")
    top.text(
        0.65 * right[0], 0.65 * right[1], "image right (+u)\n= right wing", color="g", fontsize=8
    )
    arc = np.linspace(np.pi / 2, np.pi / 2 - psi, 20)
    top.plot(0.4 * np.cos(arc), 0.4 * np.sin(arc), "r-", lw=0.8)
    top.text(0.12, 0.45, "ψ clockwise from north", fontsize=8)
    top.set_xlim(-0.3, 1.5)
    top.set_ylim(-0.8, 1.3)
    top.set_aspect("equal")
    top.axis("off")
    top.set_title("Top view: heading and image axes")


if __name__ == "__main__":
    main()
