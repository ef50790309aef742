"""A confirmed person (`PersonReport`) as the alert stages describe it (`Sighting`): the one
translation the webhook alert and the person channels (MQTT…) share, so each carries the same
fix, ``sigma_m``, confidence, time, drone pose and evidence."""

from __future__ import annotations

import math
import time

from sard.alerts.annotate import Box
from sard.alerts.payload import DronePose, Fix, Sighting
from sard.config import SardConfig
from sard.service.reports import PersonReport
from sard.track import GroundPoint, ground_distance_m


def sighting_of(
    person: PersonReport, config: SardConfig, model: str, *, with_frame: bool = True
) -> Sighting:
    """``person`` as a `Sighting` (``with_frame`` False: without the image, for a message that
    carries none)."""
    where, pose, at = person.where, person.pose, person.drone
    if pose is not None:
        drone = DronePose(pose.lat_deg, pose.lon_deg, pose.alt_amsl_m, pose.alt_m, pose.heading_deg)
    elif at is not None:
        drone = DronePose(at.lat_deg, at.lon_deg, at.alt_amsl_m, at.alt_rel_m, at.heading_deg)
    else:
        drone = DronePose(math.nan, math.nan)
    ids = person.outcome.update.track_ids
    boxes = [Box(*d.box, d.score, ids[i]) for i, d in enumerate(person.outcome.detections)]
    wall_at_capture = time.time() - (time.monotonic() - person.frame.t_capture)
    return Sighting(
        track_id=person.track.track_id,
        fix=None
        if where is None
        else Fix(where.lat_deg, where.lon_deg, where.sigma_m, where.terrain),
        confidence=person.confidence,
        detected_at=wall_at_capture,
        drone=drone,
        detections=boxes,
        frame=person.frame.image if with_frame else None,
        model=model,
        gsd_m=gsd_m(person, config),
        image_up_deg=None if pose is None else float(pose.orientation.heading_deg[0]),
        no_fix_reason=person.no_fix_reason,
    )


def gsd_m(person: PersonReport, config: SardConfig) -> float | None:
    """Metres per pixel at the person: slant range over the focal length."""
    pose, where = person.pose, person.where
    if pose is None or where is None:
        return None
    drone = GroundPoint(pose.lat_deg, pose.lon_deg, where.cov_ne, 0.0)
    slant = math.hypot(ground_distance_m(drone, where), pose.alt_m)
    cam = config.camera
    fx = cam.fx or (person.frame.width / 2) / math.tan(math.radians(cam.hfov_deg) / 2)
    return slant / fx
