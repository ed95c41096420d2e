"""The VLFly pipeline as an evaluation method: route recorded by the expert, flown by camera only.

Protocol (issue 4, "Evaluation"): for each layout the route images are recorded once by flying
``ExpertPolicy`` through it in a separate ``NavigationEnv`` with the same camera, keeping one
image per ~1 s of flight plus the last image at the goal (as a user pre-records a route). Then
``VlflyNavigator`` flies from the same start using only the camera frame, the route images and
the goal image. The one exception: altitude hold reads ``info["position_ned"][2]`` as a stand-in
for the vehicle's altimeter (the paper has no altitude control; a real drone has a baro/ToF);
north/east and yaw are never read to steer.

This module imports ``companion`` (the navigator under test) and torch, unlike the rest of
``sitl``: evaluation is where the two meet. Register it with ``register()``.
"""

from __future__ import annotations

import os
import sys
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from sitl.env import NavigationEnv
from sitl.eval.baselines import ALTITUDE_M, MAX_SPEED_M_S, MAX_YAW_RATE_RAD_S, expert_class
from sitl.world import DEFAULT_CAMERA, CameraConfig, Layout

# Eval workers are spawned processes that render with EGL: hide triton before torch is
# imported (Mesa's LLVM and triton's LLVM in one process segfault; see tests/conftest.py).
# Nothing above imports torch; it is imported lazily below, after this line has run.
sys.modules.setdefault("triton", None)  # type: ignore[assignment]

if TYPE_CHECKING:
    from companion.control.vlfly_navigator import VlflyNavigator
    from models.planner.vint import ViNT

CHECKPOINT_ENV = "VLFLY_VINT_CHECKPOINT"
CONTROL_HZ = 15.0  # NavigationEnv's default control rate, which the runner uses

ROUTE_GOAL_RADIUS_M = 0.25  # the recorded route's last image: well inside the 0.5 m success
# Profile `planner:` fields evaluation decides itself (checkpoint, threads: constructor
# arguments; the route is recorded per layout; lockstep frames are never stale).
_NOT_FROM_PROFILE = {"type", "checkpoint", "route", "goal_image", "threads", "max_frame_age_s"}
# One model per (checkpoint path) per process: the runner builds a fresh policy per episode.
_MODELS: dict[str | None, tuple[ViNT, dict[str, Any]]] = {}


def load_model(checkpoint: str | None) -> tuple[ViNT, dict[str, Any]]:
    """(model, meta) of the checkpoint, or (None) a seeded random ViNTLite, loudly warned."""
    if checkpoint in _MODELS:
        return _MODELS[checkpoint]
    import torch

    meta: dict[str, Any] = {}
    if checkpoint:
        from models.planner.checkpoint import load_checkpoint_with_meta

        model, meta = load_checkpoint_with_meta(checkpoint)
    else:
        from models.planner.vint import ViNTLite

        warnings.warn(
            f"vlfly eval: no planner checkpoint (set {CHECKPOINT_ENV}); using a randomly "
            "initialised ViNTLite (ImageNet encoders): untrained: results meaningless",
            RuntimeWarning,
            stacklevel=2,
        )
        with torch.random.fork_rng():
            torch.manual_seed(0)
            model = ViNTLite(pretrained=True)
    _MODELS[checkpoint] = (model.eval(), meta)
    return _MODELS[checkpoint]


def record_route(
    layout: Layout,
    camera: CameraConfig = DEFAULT_CAMERA,
    image_period_s: float = 1.0,
    control_hz: float = CONTROL_HZ,
    max_flight_s: float = 120.0,
    expert: str = "holonomic",
) -> tuple[list[np.ndarray], float]:
    """Fly the expert through ``layout``; returns (route images, distance to goal at the last).

    One image every ``image_period_s`` of flight from the start, plus the last frame (at the
    goal when the expert arrived, i.e. within ``ROUTE_GOAL_RADIUS_M``: a user records the goal
    view from where the vehicle should end up, not from the edge of the success circle).
    ``expert`` names one of `EXPERTS` (baselines): "unicycle" turns before it goes, as a pilot
    flying by a forward camera records a route; "holonomic" slides sideways into a sharp turn.
    """
    pilot_class = expert_class(expert, "route expert")
    env = NavigationEnv(
        layout.scenario,
        camera=camera,
        control_hz=control_hz,
        max_episode_s=max_flight_s,
        success_radius_m=ROUTE_GOAL_RADIUS_M,
    )
    try:
        # The layout itself: a multi-goal one, or one flown to another of its goals.
        obs, info = env.reset(seed=layout.seed, options={"layout": layout})
        assert env.world is not None
        pilot = pilot_class()
        pilot.reset(env.world.layout)
        every = max(1, round(image_period_s * control_hz))
        images = [obs["image"].copy()]
        step = 0
        while True:
            obs, _, terminated, truncated, info = env.step(pilot.act(obs, info))
            step += 1
            if terminated or truncated:
                break
            if step % every == 0:
                images.append(obs["image"].copy())
        images.append(obs["image"].copy())  # the goal image
        return images, float(info["distance_to_goal_m"])
    finally:
        env.close()


class VlflyPolicy:
    """ViNT route following (the paper's VLFly planner + controller) as a runner ``Policy``.

    Picklable: only plain settings live on the instance until ``reset``; the model is loaded in
    the worker process. ``checkpoint`` None reads ``$VLFLY_VINT_CHECKPOINT``, else the committed
    checkpoint; an empty value means random weights (warned). One torch thread by default:
    evaluation runs episodes in parallel worker processes. ``planner`` overrides fields of a
    mission profile's `planner:` section (`VintPlannerConfig`: route and arrival parameters,
    `carry_waypoint`), so evaluation flies with the same defaults as `vlfly demo` / `fly`.
    """

    needs_camera = True
    single_goal = False

    def __init__(
        self,
        checkpoint: str | os.PathLike[str] | None = None,
        camera: CameraConfig = DEFAULT_CAMERA,
        waypoint_spacing_m: float | None = None,
        threads: int = 1,
        max_speed_m_s: float = MAX_SPEED_M_S,
        route_expert: str = "holonomic",
        **planner: Any,
    ) -> None:
        from companion.control.config import VintPlannerConfig

        unused = sorted(set(planner) & _NOT_FROM_PROFILE)
        if unused:
            raise ValueError(f"VlflyPolicy: {unused} are set by evaluation itself")
        config = VintPlannerConfig(type="vint", **planner)  # validated, the profile's defaults
        if isinstance(checkpoint, os.PathLike):  # a file shipped to a cluster node (sitl.engine)
            checkpoint = os.fspath(checkpoint)
        if checkpoint is None:
            checkpoint = os.environ.get(CHECKPOINT_ENV)
        if checkpoint is None:
            from models.planner.checkpoint import DEFAULT_CHECKPOINT

            checkpoint = str(DEFAULT_CHECKPOINT) if DEFAULT_CHECKPOINT.is_file() else None
        self.checkpoint = checkpoint
        self.camera = camera
        self.waypoint_spacing_m = waypoint_spacing_m
        self.threads = threads
        self.max_speed_m_s = max_speed_m_s
        expert_class(route_expert, "route expert")  # fail here, not in a worker process
        self.route_expert = route_expert
        self.planner = config  # pydantic models pickle: spawned eval workers get it as is
        self.navigator: VlflyNavigator | None = None
        self.fixed_route: list[np.ndarray] | None = None  # set: fly it instead of recording
        self.route_images: list[np.ndarray] = []
        self.route_goal_distance_m = float("nan")

    def reset(self, layout: Layout) -> None:
        from companion.builders import vint_navigator
        from companion.control.route import TopologicalRoute
        from companion.safety.config import LimitsConfig

        if self.fixed_route is not None:  # recorded beforehand (a route pool's route)
            images, self.route_goal_distance_m = list(self.fixed_route), float("nan")
        else:
            images, self.route_goal_distance_m = record_route(
                layout, self.camera, expert=self.route_expert
            )
        self.route_images = images[-1:] if self.single_goal else images
        route = TopologicalRoute(self.route_images, **self.planner.route_params())
        model, meta = load_model(self.checkpoint)
        self.navigator = vint_navigator(
            self.planner,
            route,
            model,
            meta,
            max_forward_m_s=self.max_speed_m_s,
            max_yaw_rate_rad_s=MAX_YAW_RATE_RAD_S,
            altitude_m=ALTITUDE_M,
            max_vertical_m_s=LimitsConfig().max_vertical_m_s,  # a profile's default
            threads=self.threads,
            waypoint_spacing_m=self.waypoint_spacing_m,
        )
        self.navigator.reset()

    @property
    def done(self) -> bool:
        """The route follower believes it has arrived (the runner then ends the episode)."""
        return self.navigator is not None and self.navigator.arrived

    def act(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        """Camera frame -> navigator command -> [forward, right, down, yaw_rate].

        Only the altitude (down) of ``info["position_ned"]`` is passed on, as an altimeter;
        the clock is the sim clock (lockstep).
        """
        from companion.types import PositionNed, Telemetry

        if self.navigator is None:
            raise RuntimeError("reset(layout) before act()")
        now_s = float(info["sim_time_s"])
        altimeter = PositionNed(0.0, 0.0, float(info["position_ned"][2]))
        telemetry = Telemetry(time_s=now_s, position_ned=altimeter)
        cmd = self.navigator.command(telemetry, now_s, observation.get("image"))
        return np.array(
            [cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s, cmd.yaw_rate_rad_s], dtype=np.float32
        )


class VlflyGoalImagePolicy(VlflyPolicy):
    """Single-goal-image mode: the route is only the recorded goal image (its own table row)."""

    single_goal = True


def register() -> None:
    """Add ``vlfly`` and ``vlfly_goal`` to the runner's ``METHODS`` (idempotent)."""
    from sitl.eval.runner import METHODS, MethodSpec

    METHODS.setdefault("vlfly", MethodSpec(VlflyPolicy, needs_camera=True))
    METHODS.setdefault("vlfly_goal", MethodSpec(VlflyGoalImagePolicy, needs_camera=True))
