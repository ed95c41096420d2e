"""Builders: the vehicle, camera and navigator a mission profile names, each from its section.

Backends and planners are imported lazily here, so a user pays only for the one the profile
names (a PX4 user loads no Tello or MAVSDK code, a goal-seeker flight no model).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.camera.base import FrameSource
from companion.control import Navigator
from companion.control.config import VintPlannerConfig
from companion.control.goal_seeker import GoalSeeker, SeekerLimits
from companion.errors import ConfigError, ModelUnavailable
from companion.profile import MissionProfile
from companion.vehicle import kinds as vehicle_kinds
from companion.vehicle.base import Vehicle

if TYPE_CHECKING:  # the route module is light, the navigator pulls in numpy only; typing only
    from companion.control.route import TopologicalRoute
    from companion.control.vlfly_navigator import VlflyNavigator

log = logging.getLogger(__name__)


def build_vehicle(profile: MissionProfile) -> Vehicle:
    """The backend `vehicle.type` names (imported only now: a PX4 user loads no Tello or
    MAVSDK code), built from the `vehicle:` section by its `from_config`."""
    return vehicle_kinds.build_vehicle(profile.vehicle, stream_video=profile.camera.type == "tello")


def build_camera(profile: MissionProfile, sdp_path: Path | None = None) -> FrameSource | None:
    camera = profile.camera
    if camera.type == "none":
        return None
    if camera.type == "tello":
        from companion.camera.tello_video import TelloVideoSource

        return TelloVideoSource(camera.port)
    if camera.type == "rtp":
        from companion.camera.rtp import RtpH264Source

        sdp = sdp_path or camera.sdp
        return RtpH264Source(sdp_path=sdp) if sdp else RtpH264Source(camera.port)
    from companion.camera.opencv_source import OpenCvSource

    return OpenCvSource(camera.source)


def build_goal_seeker(
    profile: MissionProfile, waypoints: Sequence[tuple[float, float]] | None = None
) -> GoalSeeker:
    """The telemetry navigator for the profile's goal (or the given local-NED waypoints)."""
    mission = profile.mission
    if waypoints is None:
        points = [(w.north_m, w.east_m) for w in mission.waypoints]
        if mission.goal is not None:
            points.append((mission.goal.north_m, mission.goal.east_m))
        waypoints = points
    if not waypoints:
        raise ConfigError(f"profile {profile.name!r}: mission.goal or mission.waypoints is needed")
    lim = profile.limits
    return GoalSeeker(
        waypoints,
        altitude_m=lim.takeoff_altitude_m,
        limits=SeekerLimits(
            lim.max_forward_m_s, lim.max_lateral_m_s, lim.max_vertical_m_s, lim.max_yaw_rate_rad_s
        ),
        success_radius_m=mission.success_radius_m,
    )


def build_vlfly_navigator(
    profile: MissionProfile, route_images: Sequence | None = None
) -> Navigator:
    """ViNT route following for `planner: {type: vint}`; `route_images` overrides the profile's
    route (e.g. the route folder the grounding step chose)."""
    from companion.control.route import TopologicalRoute, load_route, load_route_image

    config = profile.planner
    if not isinstance(config, VintPlannerConfig):
        raise ConfigError(f"profile {profile.name!r}: planner.type is not 'vint'")
    if profile.camera.type == "none":
        raise ConfigError(f"profile {profile.name!r}: planner 'vint' needs a camera: section")
    params = config.route_params()
    if route_images is not None:
        route = TopologicalRoute(list(route_images), **params)
    elif config.route is not None:
        try:
            route = load_route(config.route, **params)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"planner.route: {exc}") from None
    elif config.goal_image is not None:
        try:
            route = load_route_image(config.goal_image, **params)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"planner.goal_image: {exc}") from None
    else:
        raise ConfigError(
            f"profile {profile.name!r}: planner 'vint' needs planner.route (a folder from "
            "`vlfly route record`) or planner.goal_image"
        )
    from models.planner.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint_with_meta

    checkpoint = config.checkpoint or DEFAULT_CHECKPOINT
    try:
        model, meta = load_checkpoint_with_meta(checkpoint)
    except ModelUnavailable as exc:
        raise ConfigError(f"planner.checkpoint: {exc}") from None
    lim = profile.limits
    navigator = vint_navigator(
        config,
        route,
        model,
        meta,
        max_forward_m_s=lim.max_forward_m_s,
        max_yaw_rate_rad_s=lim.max_yaw_rate_rad_s,
        altitude_m=lim.takeoff_altitude_m,
        max_vertical_m_s=lim.max_vertical_m_s,
        threads=config.threads,
        max_frame_age_s=config.max_frame_age_s,
    )
    _warn_on_plan_cadence(navigator.plan_period_s, profile.rates.control_hz)
    return navigator


def _warn_on_plan_cadence(plan_period_s: float, control_hz: float) -> None:
    """The planner runs inside the control loop's ticks: a rate that is not a multiple of the
    plan rate spaces the model's context frames unlike its training (10 Hz: 0.3 s, not 0.25)."""
    from companion.control.vlfly_navigator import plan_interval_s

    interval = plan_interval_s(plan_period_s, control_hz)
    if abs(interval - plan_period_s) > 0.05 * plan_period_s:
        log.warning(
            "rates.control_hz %g plans every %.3f s (%.2f Hz), not every %.3f s as the planner "
            "was trained; set rates.control_hz to a multiple of %.2f Hz",
            control_hz,
            interval,
            1.0 / interval,
            plan_period_s,
            1.0 / plan_period_s,
        )


def vint_navigator(
    config: VintPlannerConfig,
    route: TopologicalRoute,
    model: Any,
    meta: dict[str, Any],
    *,
    max_forward_m_s: float,
    max_yaw_rate_rad_s: float,
    altitude_m: float,
    max_vertical_m_s: float,
    threads: int,
    waypoint_spacing_m: float | None = None,
    max_frame_age_s: float | None = None,
) -> VlflyNavigator:
    """The VLFly navigator for a loaded ViNT `model` (and its checkpoint `meta`) with the
    `planner:` section's controller settings; shared by `vlfly demo` / `fly` and `vlfly eval`
    so both fly the same navigator. `waypoint_spacing_m` overrides the checkpoint's."""
    from companion.control.takeoff_scan import TakeoffScan
    from companion.control.vlfly_navigator import VlflyNavigator
    from companion.control.waypoint_controller import HeadingPidGains, WaypointController
    from companion.control.waypoint_ensemble import WaypointEnsemble
    from models.planner.checkpoint import DEFAULT_PLAN_HZ
    from models.planner.inference import VintPlanner

    plan_hz = config.plan_hz or float(meta.get("frame_rate_hz") or DEFAULT_PLAN_HZ)
    # The deploy law's DT is the planner's frame period (waypoints are positions one frame
    # apart), not the faster control loop's: v = dx / DT, yaw gain 1 / DT.
    controller = WaypointController(
        max_forward_m_s,
        max_yaw_rate_rad_s,
        plan_hz,
        waypoint_spacing_m=waypoint_spacing_m or meta.get("waypoint_spacing_m"),
        gains=HeadingPidGains(config.heading_kp_per_s, config.heading_ki_per_s2, config.heading_kd),
        altitude_m=altitude_m,
        max_vertical_m_s=max_vertical_m_s,
        slow_in_turns=config.slow_in_turns,
    )
    if config.backend == "onnxruntime":
        from models.planner.checkpoint import DEFAULT_CHECKPOINT
        from models.planner.onnx_backend import onnx_planner

        planner: Any = onnx_planner(
            model, config.checkpoint or DEFAULT_CHECKPOINT, threads, config.onnx_cache
        )
    else:
        planner = VintPlanner(model, model.context_size, threads=threads)
    return VlflyNavigator(
        planner,
        route,
        controller,
        plan_period_s=1.0 / plan_hz,
        max_frame_age_s=max_frame_age_s,
        carry_waypoint=config.carry_waypoint,
        takeoff_scan=TakeoffScan(max_yaw_rate_rad_s) if config.takeoff_scan else None,
        mirror_average=config.mirror_average,
        goal_approach_m_s=config.goal_approach_m_s,
        ensemble=WaypointEnsemble(config.ensemble_plans, controller.scale_m, 1.0 / plan_hz)
        if config.ensemble_plans
        else None,
    )


def build_navigator(profile: MissionProfile) -> Navigator:
    """The navigator the profile's `planner:` names."""
    if profile.planner.type == "vint":
        return build_vlfly_navigator(profile)
    if profile.planner.type == "python":
        return build_python_navigator(profile)
    return build_goal_seeker(profile)


def build_python_navigator(profile: MissionProfile) -> Navigator:
    """`planner: {type: python, target: "module:factory"}`: the user's own navigator, checked
    here for the `Navigator` members (a foreign object: the one place they are probed)."""
    import importlib

    config = profile.planner
    module_name, _, attribute = config.target.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"planner.target {config.target!r}: {exc}") from None
    navigator = factory(profile, dict(config.options))
    members = ("command", "reached", "distance_to_goal_m", "info")
    missing = [m for m in members if not hasattr(navigator, m)]
    if missing:
        raise ConfigError(
            f"planner.target {config.target!r} returned a navigator without {missing}"
        )
    return navigator


def planner_uses_camera(profile: MissionProfile) -> bool:
    planner = profile.planner
    return planner.type == "vint" or (planner.type == "python" and planner.uses_camera)
