"""Geofence: a cylinder around home, an optional polygon, an altitude band; all relative to home.

Two uses, both pure: `margin_m` says how far inside the fence a position is (negative: outside),
for the breach trigger and the report; `cut_to_fence` refuses a command whose predicted
position (now + commanded velocity x stopping time) would leave the fence, so the vehicle hovers
before the fence instead of being caught after it. A command that moves back inwards is always
allowed, so a vehicle outside the fence can come home. Near the buffer, the outward part of any
command is removed and a small inward push added: a zero velocity is not a position hold, and
the real PX4 SIH, hovering on zero velocity at the buffer while allowed tangential steps spiralled
it outwards, once drifted 0.4 m past a 3 m fence.

The polygon maths is written out here (point in polygon, distance to segments: a few lines)
rather than adding a geometry library to the onboard install.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from companion.types import VelocityCommand, heading_frame_to_ned, ned_to_heading_frame

NorthEast = tuple[float, float]

# The inward push starts PUSH_BAND_M before the buffer and grows by PUSH_GAIN_PER_S per metre
# nearer, up to MAX_PUSH_M_S: a nudge back, never a manoeuvre. Sized on the real PX4 SIH, whose
# position walked 0.2-0.35 m/s on zero velocity and answers a new velocity in about 0.5 s: a push
# starting at the buffer itself still let it touch the fence in 1 flight of 3.
PUSH_BAND_M = 0.3
PUSH_GAIN_PER_S = 2.0
MAX_PUSH_M_S = 0.5
_GRADIENT_STEP_M = 0.05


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
    `horizontal_uncertainty_m`: a dead-reckoned vehicle may be that much nearer); within
    `PUSH_BAND_M` of that, also drop what runs outwards and push back in (see the module
    docstring). Yaw is always allowed (turning never crosses)."""
    reasons: list[str] = []
    vn, ve = heading_frame_to_ned(command.forward_m_s, command.right_m_s, yaw_rad)
    now_margin = fence.horizontal_margin_m(north_m, east_m)
    ahead = fence.horizontal_margin_m(north_m + vn * stopping_time_s, east_m + ve * stopping_time_s)
    limit = buffer_m + horizontal_uncertainty_m
    if ahead < limit and ahead < now_margin:
        vn, ve = 0.0, 0.0
        reasons.append(
            f"fence ahead: {now_margin:.2f} m left, {ahead:.2f} m in {stopping_time_s} s"
        )
    push_from = limit + PUSH_BAND_M
    inward = _inward_normal(fence, north_m, east_m) if now_margin < push_from else None
    if inward is not None:
        outward = -(vn * inward[0] + ve * inward[1])
        if outward > 0:  # keep what runs along or away from the fence, drop what runs at it
            vn, ve = vn + outward * inward[0], ve + outward * inward[1]
        push = min(MAX_PUSH_M_S, PUSH_GAIN_PER_S * (push_from - now_margin))
        vn, ve = vn + push * inward[0], ve + push * inward[1]
        reasons.append(f"near the fence: {now_margin:.2f} m left, {push:.2f} m/s back")
    if reasons:
        forward, right = ned_to_heading_frame(vn, ve, yaw_rad)
        command = replace(command, forward_m_s=forward, right_m_s=right)
    now_vertical = fence.vertical_margin_m(altitude_m)
    ahead_vertical = fence.vertical_margin_m(altitude_m - command.down_m_s * stopping_time_s)
    if ahead_vertical < buffer_m and ahead_vertical < now_vertical:
        command = replace(command, down_m_s=0.0)
        reasons.append(f"fence altitude: {now_vertical:.2f} m left")
    return command, reasons


def _inward_normal(fence: Geofence, north_m: float, east_m: float) -> NorthEast | None:
    """The unit direction in which the horizontal margin grows fastest (a central difference:
    it serves the cylinder, the polygon and the nearer of the two alike); None at a point
    with no such direction (the cylinder's centre)."""
    h = _GRADIENT_STEP_M
    dn = fence.horizontal_margin_m(north_m + h, east_m) - fence.horizontal_margin_m(
        north_m - h, east_m
    )
    de = fence.horizontal_margin_m(north_m, east_m + h) - fence.horizontal_margin_m(
        north_m, east_m - h
    )
    norm = math.hypot(dn, de)
    if not math.isfinite(norm) or norm < 1e-9:
        return None
    return dn / norm, de / norm
