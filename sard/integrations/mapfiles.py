"""GPX 1.1, KML 2.2 and GeoJSON (RFC 7946) of one flight: the confirmed persons and the path.

What SAR teams import into CalTopo/SARTopo, QGIS and Google Earth (docs/integrations.md). Pure
functions of a `MapExport`: `sard replay` and `sard session export` build one and write each
format with the standard library (``xml.etree``, ``json``): no runtime dependency for three
small, fixed documents.

* GPX: a waypoint per person (name, time, the confidence, ``sigma_m``, track and the drone's
  position in ``desc``), the flight path as one track segment.
* KML: a Placemark per person (``TimeStamp``), its uncertainty as two circles, the 1-σ and the
  2-σ radius (``sigma_m`` is the 1-σ of the fix's major axis: the 2-σ circle is where to
  search), the path as a LineString (``TimeSpan``).
* GeoJSON: a FeatureCollection of a Point per person (the same properties), the same two
  circles as Polygons (counter-clockwise, RFC 7946 §3.1.6) and the path as a LineString; every
  position is ``[lon, lat]``.

Sizes are bounded: the path, less the points that repeat their predecessor's position (a hover), is
decimated to at most `MAX_PATH_POINTS` (`decimate`: evenly by index, the first and last kept),
persons to `MAX_PERSONS`; a circle has `CIRCLE_VERTICES` vertices.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Literal

from sard.earth import EARTH_RADIUS_M

Format = Literal["gpx", "kml", "geojson"]
FORMATS: tuple[Format, ...] = ("gpx", "kml", "geojson")
SUFFIX: dict[Format, str] = {"gpx": ".gpx", "kml": ".kml", "geojson": ".geojson"}
MAX_PATH_POINTS = 2000
"""Path points in one file, at most (a long flight is decimated evenly to this many)."""
MAX_PERSONS = 1000
CIRCLE_VERTICES = 72
"""Distinct vertices of an uncertainty circle (every 5°); the ring repeats the first."""
SIGMA_LEVELS = (1, 2)
"""The uncertainty circles drawn: 1-σ and 2-σ of ``sigma_m``."""
"""The mean Earth radius (IUGG): circles are spherical, well within 1 % of WGS84 distances."""
GPX_NS = "http://www.topografix.com/GPX/1/1"
KML_NS = "http://www.opengis.net/kml/2.2"


@dataclass(frozen=True, slots=True)
class MapPerson:
    """One confirmed person, at its latest (fused) fix."""

    track_id: int
    lat_deg: float
    lon_deg: float
    sigma_m: float
    confidence: float
    seen_at: float | None = None
    """Unix seconds (UTC) of the latest update; None where no wall clock is known (a replay)."""
    video_t_s: float | None = None
    """A replay's video time of the latest update (s)."""
    drone: tuple[float, float, float] | None = None
    """The drone's lat, lon (deg) and height above take-off (m) when it saw the person."""
    updates: int = 1

    @property
    def name(self) -> str:
        return f"sard person {self.track_id}"

    def description(self) -> str:
        parts = [
            f"confidence {self.confidence:.2f}",
            f"sigma_m {self.sigma_m:.1f} (2-sigma {2 * self.sigma_m:.1f} m)",
            f"track {self.track_id}",
        ]
        if self.drone is not None:
            lat, lon, alt = self.drone
            height = f", {alt:.0f} m above take-off" if math.isfinite(alt) else ""
            parts.append(f"drone at {lat:.6f}, {lon:.6f}{height}")
        if self.video_t_s is not None:
            parts.append(f"video t {self.video_t_s:.2f} s")
        return "; ".join(parts)

    def properties(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "track": self.track_id,
            "confidence": round(self.confidence, 4),
            "sigma_m": round(self.sigma_m, 2),
            "time": _iso(self.seen_at),
            "video_t_s": self.video_t_s,
            "drone": None if self.drone is None else [_num(v) for v in self.drone],
            "updates": self.updates,
            "description": self.description(),
        }


@dataclass(frozen=True, slots=True)
class PathPoint:
    lat_deg: float
    lon_deg: float
    alt_m: float = math.nan
    """Height above take-off (m); NaN: unknown (written as none)."""
    at: float | None = None
    """Unix seconds (UTC); None where no wall clock is known."""


@dataclass(frozen=True, slots=True)
class MapExport:
    """One flight: its title (the session id or the video's name), persons and path."""

    title: str
    persons: Sequence[MapPerson]
    path: Sequence[PathPoint]


def render(export: MapExport, fmt: Format) -> bytes:
    """The file's bytes in ``fmt`` (UTF-8)."""
    return {"gpx": to_gpx, "kml": to_kml, "geojson": to_geojson}[fmt](export)


def decimate(points: Sequence[PathPoint], limit: int = MAX_PATH_POINTS) -> list[PathPoint]:
    """At most ``limit`` points, evenly spaced by index, the first and the last kept."""
    n = len(points)
    if n <= limit:
        return list(points)
    if limit < 2:
        return list(points[:limit])
    return [points[round(i * (n - 1) / (limit - 1))] for i in range(limit)]


def circle_ring(
    lat_deg: float, lon_deg: float, radius_m: float, vertices: int = CIRCLE_VERTICES
) -> list[tuple[float, float]]:
    """A closed, counter-clockwise ring of ``(lon, lat)`` at ``radius_m`` from the centre.

    Each vertex is the great-circle destination at that distance (exact on the sphere of
    `EARTH_RADIUS_M`); bearings run west from north, which is counter-clockwise on a map.
    (A ring over the antimeridian is not split: lon may pass ±180.)
    """
    phi1, lam1 = math.radians(lat_deg), math.radians(lon_deg)
    delta = radius_m / EARTH_RADIUS_M
    ring = []
    for k in range(vertices):
        theta = -2 * math.pi * k / vertices
        phi2 = math.asin(
            math.sin(phi1) * math.cos(delta) + math.cos(phi1) * math.sin(delta) * math.cos(theta)
        )
        lam2 = lam1 + math.atan2(
            math.sin(theta) * math.sin(delta) * math.cos(phi1),
            math.cos(delta) - math.sin(phi1) * math.sin(phi2),
        )
        ring.append((math.degrees(lam2), math.degrees(phi2)))
    ring.append(ring[0])
    return ring


def _located(export: MapExport) -> tuple[list[MapPerson], list[PathPoint]]:
    """The persons and path points with a position; a point at its predecessor's position (a
    hover, to the written 1e-7°) is left out: a line needs distinct vertices."""
    persons = [p for p in export.persons if _finite(p.lat_deg, p.lon_deg)][:MAX_PERSONS]
    path: list[PathPoint] = []
    for pt in export.path:
        if _finite(pt.lat_deg, pt.lon_deg) and (not path or _key(path[-1]) != _key(pt)):
            path.append(pt)
    return persons, decimate(path)


def _key(pt: PathPoint) -> tuple[str, str]:
    return _deg(pt.lat_deg), _deg(pt.lon_deg)


def to_gpx(export: MapExport) -> bytes:
    ET.register_namespace("", GPX_NS)
    persons, path = _located(export)
    q = _ns(GPX_NS)
    root = ET.Element(q("gpx"), {"version": "1.1", "creator": "sard"})
    meta = ET.SubElement(root, q("metadata"))
    ET.SubElement(meta, q("name")).text = export.title
    ET.SubElement(meta, q("desc")).text = f"{len(persons)} confirmed person(s), sard"
    for p in persons:  # the schema's order: wpt, rte, trk
        wpt = ET.SubElement(root, q("wpt"), {"lat": _deg(p.lat_deg), "lon": _deg(p.lon_deg)})
        if p.seen_at is not None:
            ET.SubElement(wpt, q("time")).text = _iso(p.seen_at)
        ET.SubElement(wpt, q("name")).text = p.name
        ET.SubElement(wpt, q("desc")).text = p.description()
        ET.SubElement(wpt, q("sym")).text = "Flag, Red"
        ET.SubElement(wpt, q("type")).text = "person"
    if path:
        trk = ET.SubElement(root, q("trk"))
        ET.SubElement(trk, q("name")).text = f"{export.title}: flight path"
        seg = ET.SubElement(trk, q("trkseg"))
        for pt in path:
            e = ET.SubElement(seg, q("trkpt"), {"lat": _deg(pt.lat_deg), "lon": _deg(pt.lon_deg)})
            if math.isfinite(pt.alt_m):
                ET.SubElement(e, q("ele")).text = f"{pt.alt_m:.1f}"
            if pt.at is not None:
                ET.SubElement(e, q("time")).text = _iso(pt.at)
    return _xml(root)


def to_kml(export: MapExport) -> bytes:
    ET.register_namespace("", KML_NS)
    persons, path = _located(export)
    q = _ns(KML_NS)
    root = ET.Element(q("kml"))
    doc = ET.SubElement(root, q("Document"))
    ET.SubElement(doc, q("name")).text = export.title
    for level, colour in zip(SIGMA_LEVELS, ("7f0000ff", "3f0000ff"), strict=True):
        style = ET.SubElement(doc, q("Style"), {"id": f"sigma{level}"})
        line = ET.SubElement(style, q("LineStyle"))
        ET.SubElement(line, q("color")).text = "ff0000ff"
        ET.SubElement(line, q("width")).text = "2" if level == 1 else "1"
        ET.SubElement(ET.SubElement(style, q("PolyStyle")), q("color")).text = colour
    path_style = ET.SubElement(doc, q("Style"), {"id": "path"})
    line = ET.SubElement(path_style, q("LineStyle"))
    ET.SubElement(line, q("color")).text = "ffff7f00"
    ET.SubElement(line, q("width")).text = "2"
    for p in persons:
        folder = ET.SubElement(doc, q("Folder"))
        ET.SubElement(folder, q("name")).text = p.name
        mark = _placemark(folder, q, p.name, p.description(), p.seen_at)
        point = ET.SubElement(mark, q("Point"))
        ET.SubElement(point, q("coordinates")).text = _kml_coords([(p.lon_deg, p.lat_deg)])
        for level in SIGMA_LEVELS:
            ring = circle_ring(p.lat_deg, p.lon_deg, level * p.sigma_m)
            mark = _placemark(folder, q, f"{p.name}: {level}-sigma ({level * p.sigma_m:.1f} m)",
                              None, p.seen_at)  # fmt: skip
            ET.SubElement(mark, q("styleUrl")).text = f"#sigma{level}"
            poly = ET.SubElement(mark, q("Polygon"))
            outer = ET.SubElement(ET.SubElement(poly, q("outerBoundaryIs")), q("LinearRing"))
            ET.SubElement(outer, q("coordinates")).text = _kml_coords(ring)
    if len(path) >= 2:  # a LineString needs two positions
        mark = ET.SubElement(doc, q("Placemark"))
        ET.SubElement(mark, q("name")).text = f"{export.title}: flight path"
        if path[0].at is not None and path[-1].at is not None:
            span = ET.SubElement(mark, q("TimeSpan"))
            ET.SubElement(span, q("begin")).text = _iso(path[0].at)
            ET.SubElement(span, q("end")).text = _iso(path[-1].at)
        ET.SubElement(mark, q("styleUrl")).text = "#path"
        ls = ET.SubElement(mark, q("LineString"))
        ET.SubElement(ls, q("tessellate")).text = "1"
        ET.SubElement(ls, q("coordinates")).text = _kml_coords(
            [(pt.lon_deg, pt.lat_deg) for pt in path]
        )
    return _xml(root)


def to_geojson(export: MapExport) -> bytes:
    persons, path = _located(export)
    features: list[dict[str, Any]] = []
    for p in persons:
        props = p.properties()
        features.append(_feature({"type": "Point", "coordinates": [_r(p.lon_deg), _r(p.lat_deg)]},
                                 {"kind": "person", **props}))  # fmt: skip
        for level in SIGMA_LEVELS:
            ring = [[_r(x), _r(y)] for x, y in circle_ring(p.lat_deg, p.lon_deg, level * p.sigma_m)]
            features.append(_feature(
                {"type": "Polygon", "coordinates": [ring]},
                {"kind": "uncertainty", "track": p.track_id, "sigma_level": level,
                 "radius_m": round(level * p.sigma_m, 2), "name": f"{p.name}: {level}-sigma"},
            ))  # fmt: skip
    if len(path) >= 2:  # a LineString needs two positions
        line = [[_r(pt.lon_deg), _r(pt.lat_deg)] for pt in path]
        features.append(_feature(
            {"type": "LineString", "coordinates": line},
            {"kind": "path", "name": f"{export.title}: flight path",
             "times": [_iso(pt.at) for pt in path] if path[0].at is not None else None},
        ))  # fmt: skip
    doc = {"type": "FeatureCollection", "name": export.title, "features": features}
    return (json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n").encode()


def _placemark(parent: ET.Element, q: Callable[[str], str], name: str, desc: str | None,
               at: float | None) -> ET.Element:  # fmt: skip
    mark = ET.SubElement(parent, q("Placemark"))
    ET.SubElement(mark, q("name")).text = name
    if desc is not None:
        ET.SubElement(mark, q("description")).text = desc
    if at is not None:
        ET.SubElement(ET.SubElement(mark, q("TimeStamp")), q("when")).text = _iso(at)
    return mark


def _feature(geometry: dict[str, Any], properties: dict[str, Any]) -> dict[str, Any]:
    return {"type": "Feature", "geometry": geometry, "properties": properties}


def _ns(ns: str) -> Callable[[str], str]:
    return lambda tag: f"{{{ns}}}{tag}"


def _xml(root: ET.Element) -> bytes:
    ET.indent(root)
    data: bytes = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    return data + b"\n"


def _kml_coords(points: Sequence[tuple[float, float]]) -> str:
    return " ".join(f"{_deg(lon)},{_deg(lat)}" for lon, lat in points)


def _iso(t: float | None) -> str | None:
    if t is None:
        return None
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _deg(v: float) -> str:
    return f"{v:.7f}"  # 1 cm


def _r(v: float) -> float:
    return round(v, 7)


def _num(v: float) -> float | None:
    return round(v, 7) if math.isfinite(v) else None


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)
