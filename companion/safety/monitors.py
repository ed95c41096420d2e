"""Monitors: turn one snapshot of the mission into the failsafe conditions that hold now.

Pure functions and two small detectors with state (frozen picture, velocity tracking), all with
time passed in, so the supervisor's timer and the tests drive them the same way. Each condition
comes with a reason that names the measured value and its threshold: the failsafe timeline in
the report and the STATUSTEXT the GCS shows are these strings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.safety.failsafe import Trigger
from companion.safety.geofence import Geofence
from companion.types import PositionNed, Telemetry, VelocityCommand, heading_frame_to_ned


@dataclass(frozen=True)
class MonitorThresholds:
    """Every threshold the monitors compare against (from the profile's `safety:` section)."""

    link_timeout_s: float = 3.0
    position_timeout_s: float = 0.5
    position_max_uncertainty_m: float | None = 2.0
    mission_timeout_s: float = 120.0
    planner_stale_s: float = 0.5
    planner_hang_s: float = 2.0
    camera_required: bool = False
    camera_timeout_s: float = 1.0
    camera_frozen_s: float = 1.0
    tracking_error_m_s: float = 0.7
    tracking_after_s: float = 1.5
    battery_min_pct: float | None = 20.0
    battery_min_v: float | None = None
    check_estimator: bool = True


@dataclass(frozen=True)
class PlannerStatus:
    """What the navigator loop last did (the supervisor keeps it; the runner updates it)."""

    last_command: VelocityCommand | None = None
    last_command_s: float | None = None  # supervisor clock when the command arrived
    call_started_s: float | None = None  # a navigator call in flight since (None: idle)
    error: str | None = None  # the latest call raised this
    invalid: str | None = None  # the latest command could not be flown (NaN, inf, ...)


@dataclass(frozen=True)
class CameraStatus:
    """The newest frame's age and how long the picture has stood still while moving."""

    frame_age_s: float | None  # None: no frame yet
    frozen_s: float


@dataclass(frozen=True)
class MonitorInputs:
    now_s: float
    telemetry: Telemetry
    home: PositionNed | None
    navigating: bool  # the navigator's commands are being flown (after take-off)
    in_flight: bool  # armed for the mission: taking off or flying (telemetry streams by now)
    mission_started_s: float | None
    planner: PlannerStatus
    camera: CameraStatus | None
    tracking_error_s: float  # how long the velocity error has been over its threshold


#: How many standard deviations of position uncertainty the geofence is shrunk by (about 95 %
#: of a dead-reckoned position's error lies inside two).
FENCE_UNCERTAINTY_SIGMAS = 2.0


def fence_inflation_m(telemetry: Telemetry) -> float:
    """How much closer to home the fence is taken to be for this position's uncertainty."""
    sigma = telemetry.position_uncertainty_m
    return FENCE_UNCERTAINTY_SIGMAS * sigma if math.isfinite(sigma) and sigma > 0 else 0.0


def altitude_above_home_m(position: PositionNed, home: PositionNed | None) -> float:
    """Altitude above home (the EKF origin when home is not known yet)."""
    return -(position.down_m - (home.down_m if home is not None else 0.0))


def position_relative_to_home(position: PositionNed, home: PositionNed | None) -> PositionNed:
    if home is None:
        return position
    return PositionNed(
        position.north_m - home.north_m,
        position.east_m - home.east_m,
        position.down_m - home.down_m,
    )


def position_problem(
    telemetry: Telemetry, now_s: float, timeout_s: float, max_uncertainty_m: float | None = None
) -> str | None:
    """Why the local position cannot be trusted now (None: fresh, finite and certain enough)."""
    position = telemetry.position_ned
    if position is None:
        return "no local position received"
    values = (position.north_m, position.east_m, position.down_m)
    if not all(math.isfinite(v) for v in values):
        return f"local position not finite {values}"
    age = now_s - telemetry.position_time_s
    if not age <= timeout_s:  # also NaN
        return f"local position {age:.2f} s old (limit {timeout_s} s)"
    sigma = telemetry.position_uncertainty_m
    if max_uncertainty_m is not None and not sigma <= max_uncertainty_m:
        return f"position uncertain by {sigma:.2f} m, 1-sigma (limit {max_uncertainty_m} m)"
    return None


def evaluate(
    inputs: MonitorInputs, thresholds: MonitorThresholds, fence: Geofence
) -> dict[Trigger, str]:
    """The conditions that hold now, each with its reason."""
    t, now, th = inputs.telemetry, inputs.now_s, thresholds
    found: dict[Trigger, str] = {}
    heartbeat_age, silent_s = now - t.last_heartbeat_s, now - t.time_s
    problem = position_problem(t, now, th.position_timeout_s, th.position_max_uncertainty_m)
    if not t.autopilot_connected or not heartbeat_age <= th.link_timeout_s:
        found[Trigger.LINK] = f"no autopilot heartbeat for {heartbeat_age:.1f} s"
    elif inputs.in_flight and problem is not None and not silent_s <= th.position_timeout_s:
        # Nothing at all arrives (the autopilot streams attitude at 20-100 Hz): that is the
        # link, not the position, and it is known long before heartbeats are missed.
        found[Trigger.LINK] = f"no telemetry from the autopilot for {silent_s:.2f} s"
    elif problem is not None:
        found[Trigger.POSITION] = problem
    if th.check_estimator and t.estimator_ok is False:
        found[Trigger.ESTIMATOR] = f"autopilot estimator not usable ({t.estimator_detail})"
    position = t.position_ned  # not None when there is no position problem
    if problem is None and position is not None and fence.enabled and inputs.home is not None:
        rel = position_relative_to_home(position, inputs.home)
        # The uncertainty is horizontal (dead reckoning); height is measured.
        margin = min(
            fence.horizontal_margin_m(rel.north_m, rel.east_m) - fence_inflation_m(t),
            fence.vertical_margin_m(-rel.down_m),
        )
        if margin < 0.0:
            found[Trigger.GEOFENCE] = f"outside the geofence by {-margin:.2f} m" + (
                f" (position uncertain by {t.position_uncertainty_m:.2f} m)"
                if t.position_uncertainty_m > 0
                else ""
            )
    if inputs.mission_started_s is not None:
        elapsed = now - inputs.mission_started_s
        if elapsed > th.mission_timeout_s:
            found[Trigger.MISSION_TIMEOUT] = (
                f"mission time {elapsed:.0f} s over {th.mission_timeout_s:.0f} s"
            )
    battery = _battery_problem(t, th)
    if battery is not None:
        found[Trigger.BATTERY] = battery
    if inputs.navigating:
        found.update(_navigation_problems(inputs, th))
    return found


def _battery_problem(t: Telemetry, th: MonitorThresholds) -> str | None:
    pct, volts = t.battery_remaining_pct, t.battery_voltage_v
    if th.battery_min_pct is not None and pct is not None and pct <= th.battery_min_pct:
        return f"battery {pct:.0f} % (limit {th.battery_min_pct:.0f} %)"
    if th.battery_min_v is not None and volts is not None and volts <= th.battery_min_v:
        return f"battery {volts:.2f} V (limit {th.battery_min_v:.2f} V)"
    return None


def _navigation_problems(inputs: MonitorInputs, th: MonitorThresholds) -> dict[Trigger, str]:
    found: dict[Trigger, str] = {}
    now, planner = inputs.now_s, inputs.planner
    if planner.call_started_s is not None and now - planner.call_started_s > th.planner_hang_s:
        found[Trigger.PLANNER_HUNG] = (
            f"navigator call running for {now - planner.call_started_s:.1f} s "
            f"(limit {th.planner_hang_s} s)"
        )
    if planner.last_command_s is None or now - planner.last_command_s > th.planner_stale_s:
        age = math.inf if planner.last_command_s is None else now - planner.last_command_s
        found[Trigger.PLANNER_STALE] = f"no new navigator command for {age:.2f} s"
    if planner.error is not None:
        found[Trigger.PLANNER_ERROR] = f"navigator raised {planner.error}"
    if planner.invalid is not None:
        found[Trigger.PLANNER_INVALID] = f"navigator command refused: {planner.invalid}"
    camera = inputs.camera
    if th.camera_required and camera is not None:
        if camera.frame_age_s is None or not camera.frame_age_s <= th.camera_timeout_s:
            shown = "no frame" if camera.frame_age_s is None else f"{camera.frame_age_s:.2f} s"
            found[Trigger.CAMERA_STALE] = (
                f"newest camera frame {shown} (limit {th.camera_timeout_s} s)"
            )
        elif camera.frozen_s >= th.camera_frozen_s:
            found[Trigger.CAMERA_FROZEN] = (
                f"camera picture unchanged for {camera.frozen_s:.1f} s of motion"
            )
    if inputs.tracking_error_s >= th.tracking_after_s:
        found[Trigger.TRACKING] = (
            f"velocity off the command by over {th.tracking_error_m_s} m/s for "
            f"{inputs.tracking_error_s:.1f} s"
        )
    return found


class FrozenPictureDetector:
    """How long the camera's picture has not changed although the vehicle moved.

    A camera that moves must see change; a hovering one may not (a rendered scene is exactly
    still). The picture is compared on a coarse grey thumbnail with a tolerance, which ignores
    codec noise but not a repeated frame, and always with the last picture that counted as a
    change (not the frame before: a slow drift changes each frame by less than the tolerance,
    but its change adds up, while a frozen camera's does not).

    Whether the vehicle moved is judged on its pose since that picture: at least
    ``min_move_m`` away or ``min_turn_rad`` turned. Velocity alone misleads: PX4's estimate
    reads 0.2 m/s back and forth while it hovers, and called a live camera frozen in 4 of 10
    demo flights. Without a position or heading the speed and yaw rate decide, and the time
    counts only while they say the vehicle moves.
    """

    def __init__(
        self,
        *,
        min_move_m: float = 0.2,
        min_turn_rad: float = 0.2,
        min_speed_m_s: float = 0.2,
        min_yaw_rate_rad_s: float = 0.2,
        tolerance: float = 0.5,
        grid: int = 16,
    ) -> None:
        self.min_move_m = min_move_m
        self.min_turn_rad = min_turn_rad
        self.min_speed_m_s = min_speed_m_s
        self.min_yaw_rate_rad_s = min_yaw_rate_rad_s
        self.tolerance = tolerance
        self.grid = grid
        self._thumbnail: np.ndarray | None = None  # the last picture that counted as a change
        self._changed_s = 0.0  # when it came
        self._pose: tuple[PositionNed, float] | None = None  # the vehicle's pose then
        self._sequence: int | None = None
        self._frame_s = 0.0  # when the newest frame came
        self._last_s: float | None = None
        self.frozen_s = 0.0

    def thumbnail(self, image_rgb: np.ndarray) -> np.ndarray:
        """Mean grey level on a grid x grid lattice of samples (cheap at any resolution)."""
        h, w = image_rgb.shape[:2]
        rows = np.linspace(0, h - 1, self.grid).astype(int)
        cols = np.linspace(0, w - 1, self.grid).astype(int)
        grey: np.ndarray = image_rgb[np.ix_(rows, cols)].astype(np.float32).mean(axis=-1)
        return grey

    def update(
        self, now_s: float, image_rgb: np.ndarray | None, sequence: int | None, telemetry: Telemetry
    ) -> float:
        dt = 0.0 if self._last_s is None else max(0.0, now_s - self._last_s)
        self._last_s = now_s
        if image_rgb is not None and sequence != self._sequence:
            self._sequence, self._frame_s = sequence, now_s
            thumb = self.thumbnail(image_rgb)
            if (
                self._thumbnail is None
                or thumb.shape != self._thumbnail.shape
                or float(np.abs(thumb - self._thumbnail).mean()) > self.tolerance
            ):
                self._thumbnail, self._changed_s = thumb, now_s
                self._pose = _pose_of(telemetry)
                self.frozen_s = 0.0
                return self.frozen_s
        if self._thumbnail is None:
            return self.frozen_s
        pose = _pose_of(telemetry)
        if self._pose is not None and pose is not None:
            (then, yaw_then), (now, yaw_now) = self._pose, pose
            turned = abs(math.remainder(yaw_now - yaw_then, math.tau))
            moved = then.horizontal_distance_to(now) >= self.min_move_m
            # Up to the newest frame: no frames at all is the stale camera's case, not this one.
            since = self._frame_s - self._changed_s
            self.frozen_s = since if moved or turned >= self.min_turn_rad else 0.0
        elif _moving(telemetry, self.min_speed_m_s, self.min_yaw_rate_rad_s):
            self.frozen_s += dt
        return self.frozen_s


def _pose_of(t: Telemetry) -> tuple[PositionNed, float] | None:
    if t.position_ned is None or t.attitude is None:
        return None
    return t.position_ned, t.attitude.yaw_rad


def _moving(t: Telemetry, min_speed: float, min_yaw_rate: float) -> bool:
    speed = 0.0 if t.velocity_ned is None else t.velocity_ned.horizontal_speed_m_s
    yaw_rate = 0.0 if t.attitude is None else abs(t.attitude.yaw_rate_rad_s)
    return speed >= min_speed or yaw_rate >= min_yaw_rate


class TrackingMonitor:
    """How long the measured velocity has been off the commanded one by more than a threshold.

    The commanded body velocity is rotated by the vehicle's yaw (both autopilots read the body
    frames by yaw only) and compared with LOCAL_POSITION_NED's velocity, horizontally and
    vertically together.
    """

    def __init__(self, max_error_m_s: float) -> None:
        self.max_error_m_s = max_error_m_s
        self._last_s: float | None = None
        self._over = False
        self.error_s = 0.0
        self.last_error_m_s = 0.0

    def reset(self) -> None:
        self._last_s, self._over, self.error_s = None, False, 0.0

    def update(self, now_s: float, command: VelocityCommand | None, telemetry: Telemetry) -> float:
        dt = 0.0 if self._last_s is None else max(0.0, now_s - self._last_s)
        self._last_s = now_s
        velocity, attitude = telemetry.velocity_ned, telemetry.attitude
        if command is None or velocity is None or attitude is None:
            self._over, self.error_s = False, 0.0
            return self.error_s
        if self._over:
            self.error_s += dt
        vn, ve = heading_frame_to_ned(command.forward_m_s, command.right_m_s, attitude.yaw_rad)
        error = math.sqrt(
            (vn - velocity.north_m_s) ** 2
            + (ve - velocity.east_m_s) ** 2
            + (command.down_m_s - velocity.down_m_s) ** 2
        )
        self.last_error_m_s = error
        self._over = error > self.max_error_m_s
        if not self._over:
            self.error_s = 0.0
        return self.error_s
