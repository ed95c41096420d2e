"""Geofence: a cylinder around home, an optional polygon, an altitude band; all relative to home.

Two uses, both pure: `margin_m` says how far inside the fence a position is (negative: outside),
for the breach trigger and the report; `cut_to_fence` refuses a command whose predicted
position (now + commanded velocity x stopping time) would leave the fence, so the vehicle hovers
before the fence instead of being caught after it. A command that moves back inwards is always
allowed, so a vehicle outside the fence can come home.

The polygon maths is written out here (point in polygon, distance to segments: a few lines)
rather than adding a geometry library to the onboard install.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from companion.types import VelocityCommand, heading_frame_to_ned

NorthEast = tuple[float, float]


@dataclass(frozen=True)
class Geofence:
    """All distances in metres relative to home; None turns a boundary off."""

    radius_m: float | None = None
    polygon_ne: tuple[NorthEast, ...] = ()
    floor_m: float | None = None  # altitude above home
    ceiling_m: float | None = None

    def __post_init__(self) -> None:
        if self.polygon_ne and len(self.polygon_ne) < 3:
            raise ValueError("a fence polygon needs at least 3 vertices")

    @property
    def enabled(self) -> bool:
        return any(
            (self.radius_m is not None, bool(self.polygon_ne), self.floor_m is not None,
             self.ceiling_m is not None)
        )  # fmt: skip

    def horizontal_margin_m(self, north_m: float, east_m: float) -> float:
        """Distance to the nearest horizontal boundary: positive inside, negative outside."""
        margins = [math.inf]
        if self.radius_m is not None:
            margins.append(self.radius_m - math.hypot(north_m, east_m))
        if self.polygon_ne:
            distance = _distance_to_polygon(self.polygon_ne, (north_m, east_m))
            inside = _inside_polygon(self.polygon_ne, (north_m, east_m))
            margins.append(distance if inside else -distance)
        return min(margins)

    def vertical_margin_m(self, altitude_m: float) -> float:
        margins = [math.inf]
        if self.ceiling_m is not None:
            margins.append(self.ceiling_m - altitude_m)
        if self.floor_m is not None:
            margins.append(altitude_m - self.floor_m)
        return min(margins)

    def margin_m(self, north_m: float, east_m: float, altitude_m: float) -> float:
        """Distance to the nearest boundary of any kind (inf when nothing is fenced)."""
        return min(self.horizontal_margin_m(north_m, east_m), self.vertical_margin_m(altitude_m))


def _inside_polygon(polygon: Sequence[NorthEast], point: NorthEast) -> bool:
    """Even-odd rule (ray cast along +east)."""
    north, east = point
    inside = False
    for (n1, e1), (n2, e2) in itertools.pairwise((*polygon, polygon[0])):
        if (n1 > north) != (n2 > north):
            east_cross = e1 + (north - n1) * (e2 - e1) / (n2 - n1)
            if east < east_cross:
                inside = not inside
    return inside


def _distance_to_polygon(polygon: Sequence[NorthEast], point: NorthEast) -> float:
    north, east = point
    best = math.inf
    for (n1, e1), (n2, e2) in itertools.pairwise((*polygon, polygon[0])):
        dn, de = n2 - n1, e2 - e1
        length2 = dn * dn + de * de
        t = (
            0.0
            if length2 == 0
            else max(0.0, min(1.0, ((north - n1) * dn + (east - e1) * de) / length2))
        )
        best = min(best, math.hypot(north - (n1 + t * dn), east - (e1 + t * de)))
    return best


def cut_to_fence(
    command: VelocityCommand,
    fence: Geofence,
    *,
    north_m: float,
    east_m: float,
    altitude_m: float,
    yaw_rad: float,
    stopping_time_s: float,
    buffer_m: float,
    horizontal_uncertainty_m: float = 0.0,
) -> tuple[VelocityCommand, list[str]]:
    """Stop the horizontal (or vertical) motion that would bring the vehicle within `buffer_m`
    of the fence within `stopping_time_s` (horizontally, `buffer_m` plus the position's
    `horizontal_uncertainty_m`: a dead-reckoned vehicle may be that much nearer); yaw is
    always allowed (turning never crosses)."""
    reasons: list[str] = []
    vn, ve = heading_frame_to_ned(command.forward_m_s, command.right_m_s, yaw_rad)
    now_margin = fence.horizontal_margin_m(north_m, east_m)
    ahead = fence.horizontal_margin_m(north_m + vn * stopping_time_s, east_m + ve * stopping_time_s)
    if ahead < buffer_m + horizontal_uncertainty_m and ahead < now_margin:
        command = replace(command, forward_m_s=0.0, right_m_s=0.0)
        reasons.append(
            f"fence ahead: {now_margin:.2f} m left, {ahead:.2f} m in {stopping_time_s} s"
        )
    now_vertical = fence.vertical_margin_m(altitude_m)
    ahead_vertical = fence.vertical_margin_m(altitude_m - command.down_m_s * stopping_time_s)
    if ahead_vertical < buffer_m and ahead_vertical < now_vertical:
        command = replace(command, down_m_s=0.0)
        reasons.append(f"fence altitude: {now_vertical:.2f} m left")
    return command, reasons
