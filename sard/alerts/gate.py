"""The launch gate: the session's one alert is not spent on the launch crew.

On every real flight the first person the camera sees is the pilot, on the ground, a few metres
from home. A confirmed person raises the webhook alert (and gets the ROI/waypoint) only when all
three hold; otherwise the alert is *withheld* with the first reason that applies:

1. ``on_ground``        — the autopilot reports the vehicle landed (``EXTENDED_SYS_STATE``
   ``landed_state`` / MAVSDK ``in_air``; skipped where no landed state is reported);
2. ``below_min_height`` — the vehicle is below ``min_height_m`` above home;
3. ``near_home``        — the person's fused fix may lie within ``exclusion_radius_m`` of home
   or of the take-off point: ``distance − 2·sigma_m < radius``.

Why 2σ on the near side: the alert is once per session, so the costly mistake is spending it
on the crew, not holding back a person found right beside the launch site (who the crew would
see themselves; they still get STATUSTEXT, the log and the count). A poorly localised fix near
home waits for fusion to shrink its sigma rather than going out on a guess; a fix without a
finite sigma cannot be shown clear of home and is withheld while any site is known.

A person confirmed without a fix (no camera pose: docs/alerts.md) is judged with the drone's
own position as the fix and a sigma of 0: the in-air and height gates as they are, ``near_home``
when the drone itself is within the radius (`sard.service.wiring`).

Pure logic: the vehicle's state comes in as values (`Vehicle`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from sard.config.alerts import AlertsConfig
from sard.earth import LatLon, distance_m

Reason = Literal["on_ground", "below_min_height", "near_home"]
REASONS: tuple[Reason, ...] = ("on_ground", "below_min_height", "near_home")

SIGMA_K = 2.0
"""How many sigmas a fix must clear the exclusion radius by (≈ 98 % one-sided, per axis)."""


@dataclass(frozen=True, slots=True)
class GateRule:
    """The three thresholds, from ``[alerts]``; 0 turns a threshold off."""

    require_in_air: bool = True
    min_height_m: float = 5.0
    exclusion_radius_m: float = 30.0

    @classmethod
    def from_config(cls, cfg: AlertsConfig) -> GateRule:
        return cls(cfg.require_in_air, cfg.min_height_m, cfg.exclusion_radius_m)


@dataclass(frozen=True, slots=True)
class Vehicle:
    """What the gate needs to know of the vehicle when a person is reported."""

    in_air: bool | None
    """The autopilot's landed state; None where none is reported."""
    height_m: float | None
    """Height above home (MAVLink ``relative_alt``, m); None when unknown."""
    sites: Sequence[LatLon] = ()
    """Home and the take-off point, where known."""


def near_site(rule: GateRule, fix: LatLon, sigma_m: float, sites: Sequence[LatLon]) -> bool:
    """The fix may lie within the exclusion radius of a site (``distance − 2σ < radius``)."""
    if rule.exclusion_radius_m <= 0:
        return False
    sigma = sigma_m if math.isfinite(sigma_m) and sigma_m >= 0 else math.inf
    return any(distance_m(site, fix) - SIGMA_K * sigma < rule.exclusion_radius_m for site in sites)


def withheld(rule: GateRule, vehicle: Vehicle, fix: LatLon, sigma_m: float) -> Reason | None:
    """Why this person raises no alert now, or None when the gate is open."""
    if rule.require_in_air and vehicle.in_air is False:
        return "on_ground"
    height = vehicle.height_m
    if rule.min_height_m > 0 and height is not None and height < rule.min_height_m:
        return "below_min_height"
    if near_site(rule, fix, sigma_m, vehicle.sites):
        return "near_home"
    return None
