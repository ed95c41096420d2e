"""Geofence: a cylinder around home, an optional polygon, an altitude band; all relative to home.

Two uses, both pure: `margin_m` says how far inside the fence a position is (negative: outside),
for the breach trigger and the report; `cut_to_fence` refuses a command after which the vehicle
could not stop inside the fence, so it hovers before the fence instead of being caught after it.
"Could not stop" is `stopping_distance_m`: the distance flown at full speed while the cut reaches
the autopilot (one setpoint period) and the autopilot reacts (`reaction_s`, the profile's
`stopping_time_s`), then a constant-deceleration stop, v^2 / 2a (docs/safety.md, "Fence
sizing"). The speed is the larger of the commanded and the measured one: a vehicle accelerating
towards its command may reach it before braking starts, and one still flying faster than
commanded brakes from what it flies. A command that moves back inwards is always allowed, so a
vehicle outside the fence can come home. Near the buffer, the outward part of any command is
removed and a small inward push added: a zero velocity is not a position hold, and the real PX4
SIH, hovering on zero velocity at the buffer while allowed tangential steps spiralled it
outwards, once drifted 0.4 m past a 3 m fence.

The polygon maths is written out here (point in polygon, distance to segments: a few lines)
rather than adding a geometry library to the onboard install.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property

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
# The path to the predicted stop is sampled this often (a polygon's notch can lie between here
# and there), in at most _MAX_PATH_SAMPLES steps.
_PATH_SAMPLE_M = 0.5
_MAX_PATH_SAMPLES = 32

#: The braking deceleration assumed when neither the profile nor the autopilot says (m/s^2):
#: ArduCopter's WPNAV_ACCEL default (2.5), under PX4's MPC_ACC_HOR (3.0); a stock vehicle
#: stops sooner than this assumes.
DEFAULT_BRAKE_M_S2 = 2.5


def stopping_distance_m(
    speed_m_s: float, *, reaction_s: float, latency_s: float, brake_m_s2: float
) -> float:
    """How far a vehicle at `speed_m_s` travels after the fence cuts its command: at full speed
    for the setpoint's `latency_s` and the autopilot's `reaction_s`, then braking at a constant
    `brake_m_s2` (v^2 / 2a). The one rule the cut and the profile validation share."""
    v = abs(speed_m_s)
    return v * (reaction_s + latency_s) + v * v / (2.0 * brake_m_s2)


def fastest_stoppable_m_s(
    distance_m: float, *, reaction_s: float, latency_s: float, brake_m_s2: float
) -> float:
    """The highest speed whose `stopping_distance_m` is `distance_m` (0 for no room): what a
    fence of that radius (less its buffer) can stop from home."""
    if distance_m <= 0.0:
        return 0.0
    delay = reaction_s + latency_s
    return brake_m_s2 * (math.sqrt(delay * delay + 2.0 * distance_m / brake_m_s2) - delay)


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

    @cached_property
    def convex(self) -> bool:
        """No polygon, or a convex one: then the margin along a straight path is smallest at
        one of its ends (a convex set's signed distance is convex), so the cut checks only the
        end of the path; a polygon with a notch is sampled along the way."""
        if not self.polygon_ne:
            return True
        signs, turning = set(), 0.0
        vertices = self.polygon_ne
        for a, b, c in zip(vertices, (*vertices[1:], vertices[0]), (*vertices[2:], *vertices[:2]),
                           strict=True):  # fmt: skip
            d1, d2 = (b[0] - a[0], b[1] - a[1]), (c[0] - b[0], c[1] - b[1])
            cross, dot = d1[0] * d2[1] - d1[1] * d2[0], d1[0] * d2[0] + d1[1] * d2[1]
            if cross != 0.0:
                signs.add(cross > 0.0)
            turning += math.atan2(cross, dot)
        # One way round, once (a star turns one way too, but twice round).
        return len(signs) <= 1 and abs(abs(turning) - 2.0 * math.pi) < 1e-6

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
    brake_m_s2: float = DEFAULT_BRAKE_M_S2,
    latency_s: float = 0.0,
    speed_m_s: float = 0.0,
    vertical_speed_m_s: float = 0.0,
    horizontal_uncertainty_m: float = 0.0,
) -> tuple[VelocityCommand, list[str]]:
    """Stop the horizontal (or vertical) motion after which the vehicle could not stop before
    `buffer_m` of the fence: it would travel `stopping_distance_m` (reaction `stopping_time_s`,
    `latency_s`, `brake_m_s2`) at the larger of the commanded and the measured speed
    (`speed_m_s`, `vertical_speed_m_s`) along the command. Horizontally the buffer grows by the
    position's `horizontal_uncertainty_m` (a dead-reckoned vehicle may be that much nearer);
    within `PUSH_BAND_M` of that, what runs outwards is also dropped and a push back in added
    (see the module docstring). Yaw is always allowed (turning never crosses)."""
    reasons: list[str] = []
    stop = {"reaction_s": stopping_time_s, "latency_s": latency_s, "brake_m_s2": brake_m_s2}
    vn, ve = heading_frame_to_ned(command.forward_m_s, command.right_m_s, yaw_rad)
    now_margin = fence.horizontal_margin_m(north_m, east_m)
    commanded = math.hypot(vn, ve)
    ahead = now_margin
    if commanded > 0.0:
        reach = stopping_distance_m(max(commanded, speed_m_s), **stop)
        ahead = _path_margin_m(fence, north_m, east_m, vn / commanded, ve / commanded, reach)
    limit = buffer_m + horizontal_uncertainty_m
    if ahead < limit and ahead < now_margin:
        vn, ve = 0.0, 0.0
        reasons.append(
            f"fence ahead: {now_margin:.2f} m left, {ahead:.2f} m after a stop from "
            f"{max(commanded, speed_m_s):.2f} m/s"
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
    if command.down_m_s != 0.0:
        now_vertical = fence.vertical_margin_m(altitude_m)
        reach = stopping_distance_m(max(abs(command.down_m_s), vertical_speed_m_s), **stop)
        ahead_vertical = fence.vertical_margin_m(
            altitude_m - math.copysign(reach, command.down_m_s)
        )
        if ahead_vertical < buffer_m and ahead_vertical < now_vertical:
            command = replace(command, down_m_s=0.0)
            reasons.append(f"fence altitude: {now_vertical:.2f} m left")
    return command, reasons


def _path_margin_m(
    fence: Geofence, north_m: float, east_m: float, unit_n: float, unit_e: float, reach_m: float
) -> float:
    """The smallest horizontal margin along the straight path of `reach_m` in the direction
    (`unit_n`, `unit_e`): its end for a convex fence, a notch on the way for a polygon."""
    if fence.convex:
        return fence.horizontal_margin_m(north_m + unit_n * reach_m, east_m + unit_e * reach_m)
    steps = max(1, min(_MAX_PATH_SAMPLES, math.ceil(reach_m / _PATH_SAMPLE_M)))
    return min(
        fence.horizontal_margin_m(
            north_m + unit_n * reach_m * k / steps, east_m + unit_e * reach_m * k / steps
        )
        for k in range(1, steps + 1)
    )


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
