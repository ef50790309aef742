"""The replay's map files: ``persons.gpx``, ``persons.kml`` and ``persons.geojson``.

Every confirmed track with a position (its fused fix) and the vehicle's path, through
`sard.integrations.mapfiles`. A replay knows video time, not the time of day: the files carry
no timestamps, and each person's description says its video time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from sard.integrations.mapfiles import FORMATS, MapExport, MapPerson, PathPoint, render
from sard.track import Track

STEM = "persons"


def replay_export(
    title: str, confirmed: Sequence[Track], path: Sequence[tuple[float, float, float]]
) -> MapExport:
    persons = []
    for track in confirmed:
        p = track.position
        if p is None or not math.isfinite(p.sigma_m):
            continue
        persons.append(MapPerson(track.track_id, p.lat_deg, p.lon_deg, p.sigma_m,
                                 track.median_score, None, track.last_seen,
                                 updates=len(track.fixes)))  # fmt: skip
    return MapExport(title, persons, [PathPoint(lat, lon) for _, lat, lon in path])


def write_map_files(out_dir: Path, export: MapExport) -> list[Path]:
    """Write the three files into ``out_dir``; their paths, GPX, KML, GeoJSON."""
    written = []
    for fmt in FORMATS:
        target = out_dir / f"{STEM}.{fmt}"
        target.write_bytes(render(export, fmt))
        written.append(target)
    return written
