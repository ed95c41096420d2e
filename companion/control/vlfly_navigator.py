"""The VLFly navigator: camera frame -> ViNT over the route window -> waypoint -> velocity.

Vision only: it never reads the vehicle's position to steer (altitude hold aside), so it has no
goal position either; `distance_to_goal_m` is NaN unless a privileged goal position is given
(evaluation in simulation).

Several goals per frame: `VintPlanner.step` appends the frame to its context on every call, so
calling set_goal + step once per candidate node would fill the context with copies of the same
frame. `VintGoalScorer` therefore keeps its own context of observation tokens, built with the
planner's model through ViNT's public `encode_obs` / `encode_goal` / `decode`: per frame, one
observation encoding and one batched goal fusion over all candidates (as the deploy code
batches its window).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.control import NavigatorInfo
from companion.control.route import PredictNodes, RouteFollower, RouteStep, TopologicalRoute
from companion.control.takeoff_scan import TakeoffScan
from companion.control.waypoint_controller import WaypointController
from companion.control.waypoint_ensemble import WaypointEnsemble
from companion.types import PositionNed, Telemetry, VelocityCommand

if TYPE_CHECKING:  # torch is imported only when a real planner is wrapped
    from models.planner.inference import PlannerOutput, VintPlanner

log = logging.getLogger(__name__)

# The node the take-off scan scores: the first route image after the start one.
SCAN_NODE = 1
# A plan is due once the plan period, less this share of it, has passed. A real-time control
# loop ticks a few ms late or early: with an exact test, 20 Hz ticks and a 0.25 s period gave
# plans 0.25 or 0.30 s apart by that jitter. No tick of the lockstep rates (15 Hz: every 4
# ticks, 0.267 s; 16 Hz) or of 10 Hz falls inside the slack, so their cadence is unchanged.
PLAN_PERIOD_SLACK = 0.1
# The take-off scan begins once the vehicle is this close under the route's altitude (m), or
# after this long climbing to it (s) (`VlflyNavigator._climbing_to_scan`).
SCAN_ALTITUDE_TOLERANCE_M = 0.15
SCAN_CLIMB_MAX_S = 10.0
# Station keeping during the scan (`VlflyNavigator._keep_station`): m/s per m of drift, and a cap.
SCAN_STATION_GAIN_PER_S = 1.0
SCAN_STATION_MAX_M_S = 0.3


def plan_due_after_s(plan_period_s: float) -> float:
    """Time since the last plan after which the next one is due (the period less the slack)."""
    return plan_period_s * (1.0 - PLAN_PERIOD_SLACK) - 1e-9


def plan_interval_s(plan_period_s: float, control_hz: float) -> float:
    """Time between plans when the navigator is ticked steadily at ``control_hz``: the first
    tick at or past `plan_due_after_s` (10 Hz and 0.25 s: every 3rd tick, 0.3 s)."""
    ticks = math.ceil(control_hz * plan_due_after_s(plan_period_s))
    return max(1, ticks) / control_hz


class VintGoalScorer:
    """`PredictNodes` for a `VintPlanner`'s model and a route: one obs encoding per frame
    (two, batched, with ``mirror_average``).

    With ``mirror_average`` the frame is also flipped left-right and planned on against the
    flipped route images, with a context of its own flipped frames (two encodings per frame,
    batched); each returned plan is the mean of the two, the mirrored one flipped back.
    """

    def __init__(
        self,
        planner: VintPlanner,
        route_images: Sequence[np.ndarray],
        mirror_average: bool = False,
    ) -> None:
        import torch

        from models.planner.inference import PlannerOutput
        from models.planner.vint import preprocess

        self._torch = torch
        self._preprocess = preprocess
        self._output = PlannerOutput
        self.model = planner.model
        self.device = planner.device
        self.context_size = planner.context_size
        # Goals are fixed for the flight: preprocess them once.
        self._goals = torch.cat([preprocess(img) for img in route_images]).to(self.device)
        self.mirror_average = mirror_average
        if mirror_average:
            self._goals = torch.stack([self._goals, self._goals.flip(-1)])  # [2, nodes, ...]
        else:
            self._goals = self._goals.unsqueeze(0)
        # One context per view (as seen, and mirrored left-right when averaging).
        self._contexts: list[deque[Any]] = [
            deque(maxlen=self.context_size + 1) for _ in range(len(self._goals))
        ]

    def reset(self) -> None:
        for context in self._contexts:
            context.clear()

    def __call__(self, frame: np.ndarray, nodes: Sequence[int]) -> list[PlannerOutput]:
        torch = self._torch
        with torch.inference_mode():
            current = self._preprocess(frame).to(self.device)
            views = [current, current.flip(-1)] if self.mirror_average else [current]
            tokens = self.model.encode_obs(torch.cat(views))
            n = len(nodes)
            obs, frames = [], []
            for view, context, token in zip(views, self._contexts, tokens, strict=True):
                context.append(token)
                items = list(context)
                # Pad with the oldest frame until the context is full, as VintPlanner does.
                items = [items[0]] * (self.context_size + 1 - len(items)) + items
                obs.append(torch.stack(items).unsqueeze(0).expand(n, -1, -1))
                frames.append(view.expand(n, -1, -1, -1))
            goals = self._goals[:, list(nodes)].flatten(0, 1)
            goal_tokens = self.model.encode_goal(torch.cat(frames), goals)
            dist, actions = self.model.decode(torch.cat(obs), goal_tokens)
        dist_np = dist[:, 0].cpu().numpy().astype(np.float64)
        actions_np = actions.cpu().numpy().astype(np.float64)
        if self.mirror_average:
            dist_np, actions_np = _average_mirrored(dist_np, actions_np, n)
        return [self._output(float(dist_np[i]), actions_np[i]) for i in range(n)]


def _average_mirrored(
    dist: np.ndarray, actions: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the plans from a view and its left-right mirror (rows n.. are the mirrored).

    A mirrored plan is mirrored back first (y left and the heading's sine change sign); the
    averaged heading (cos, sin) is renormalised to a unit vector, as ViNT's head outputs.
    """
    from models.planner.vint import mirror_waypoints  # torch only with a real planner

    mean = 0.5 * (actions[:n] + mirror_waypoints(actions[n:]))
    norm = np.linalg.norm(mean[..., 2:4], axis=-1, keepdims=True)
    mean[..., 2:4] /= np.maximum(norm, 1e-9)
    return 0.5 * (dist[:n] + dist[n:]), mean


def _image_of(frame: Any) -> np.ndarray | None:
    """RGB uint8 [H, W, 3] from a camera `Frame` or a bare array; None if it is not one."""
    image = getattr(frame, "image_rgb", frame)
    if not isinstance(image, np.ndarray):
        return None
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3 or 0 in image.shape:
        return None
    return image


def _altitude_of(telemetry: Telemetry) -> float | None:
    return telemetry.height_m


class VlflyNavigator:
    """`Navigator` that follows a topological route with ViNT and the deploy code's controller.

    Two rates, as in the deploy code (planner node at the training frame rate, controller
    faster): the planner runs every ``plan_period_s`` (less `PLAN_PERIOD_SLACK`, for tick
    jitter) and only on a frame it has not seen, so its context holds frames as far apart in
    time as in training; between plans the controller keeps steering towards the last
    waypoint. A frame older than ``max_frame_age_s`` (capture time vs wall clock, for camera
    `Frame`s), a missing or malformed frame, or a planner exception gives a hover command and
    is counted, never a crash: the safety supervisor and the operator stay in charge.

    With ``takeoff_scan`` and a route (two nodes or more; single-goal mode skips it) it first
    turns in place (`TakeoffScan`), scoring route node 1 (the first image after the start)
    with a context of only the current frame, and starts following the route facing where
    that node looks closest. With ``mirror_average`` each plan is the mean of the plans for
    the frame and for its left-right mirror image (batched: about 1.4 times a plan's time on
    2 cores; see `VintGoalScorer`). With an ``ensemble`` each plan's chosen waypoint is averaged
    with the earlier plans' predictions for the same moment (`WaypointEnsemble`).
    """

    def __init__(
        self,
        planner: VintPlanner | PredictNodes,
        route: TopologicalRoute,
        controller: WaypointController,
        goal_position: PositionNed | None = None,
        plan_period_s: float = 0.0,
        max_frame_age_s: float | None = None,
        wall_clock: Any = time.time,
        carry_waypoint: bool = False,
        takeoff_scan: TakeoffScan | None = None,
        mirror_average: bool = False,
        ensemble: WaypointEnsemble | None = None,
        goal_approach_m_s: float | None = None,
    ) -> None:
        self.route = route
        # Forward speed cap while the goal node is the closest (None: none), so that the
        # vehicle's own braking after arrival stays short of whatever stands behind the goal.
        self.goal_approach_m_s = goal_approach_m_s
        self.follower = RouteFollower(route)
        self.controller = controller
        # A VintPlanner (duck-typed: has .model) is wrapped; any other callable is used as is.
        self.predict: PredictNodes = (
            VintGoalScorer(planner, route.images, mirror_average)  # type: ignore[arg-type]
            if hasattr(planner, "model")
            else planner  # type: ignore[assignment]
        )
        self.goal_position = goal_position  # privileged (simulation only); never used to steer
        self.plan_period_s = plan_period_s
        self.max_frame_age_s = max_frame_age_s
        self.wall_clock = wall_clock
        self.carry_waypoint = carry_waypoint  # turn the waypoint with our yaw between plans
        if takeoff_scan is not None and len(route) <= SCAN_NODE:
            # Single-goal mode: no node after the start image to face, only the goal, metres
            # away, whose temporal distance says little about direction. Scanning on it
            # measured worse than not (validation 9000+, furniture 83 -> 60 %), where mirror
            # averaging alone helped (83 -> 91 %).
            log.info("take-off scan skipped: the route is only the goal image")
            takeoff_scan = None
        self.takeoff_scan = takeoff_scan
        self.ensemble = ensemble  # temporal ensembling of the plans' waypoints, if given
        self._last_command: VelocityCommand | None = None
        self.dropped_frames = 0  # not an RGB image
        self.stale_frames = 0  # older than max_frame_age_s
        self.planner_errors = 0
        self.plans = 0
        self.plan_latencies_s: list[float] = []  # wall time of each planner call
        self.plan_times_s: list[float] = []  # mission clock at each plan
        # One row per plan: what the route follower saw (why it did or did not arrive).
        self.route_trace: list[dict[str, float | int | bool | None]] = []
        self.last_step: RouteStep | None = None
        self.last_waypoint: np.ndarray | None = None
        self._last_now_s: float | None = None
        self._last_plan_s: float | None = None
        self._last_sequence: int | None = None
        self._climb_started_s: float | None = None  # when it began waiting for the altitude
        self._station_ne: tuple[float, float] | None = None  # where the scan began (N, E)

    def reset(self) -> None:
        """New episode: back to the first node, empty planner context, fresh PID state."""
        self.follower.reset()
        self.controller.reset()
        self._reset_context()
        if self.takeoff_scan is not None:
            self.takeoff_scan.reset()
        if self.ensemble is not None:
            self.ensemble.reset()
        self.last_step = None
        self.last_waypoint = None
        self._last_now_s = None
        self._last_plan_s = None
        self._last_sequence = None
        self._last_command = None
        self._climb_started_s = None
        self._station_ne = None
        self.plan_latencies_s.clear()
        self.plan_times_s.clear()
        self.route_trace.clear()

    @property
    def arrived(self) -> bool:
        return self.follower.arrived

    def _reset_context(self) -> None:
        reset = getattr(self.predict, "reset", None)
        if callable(reset):
            reset()

    def _scan_step(self, image: np.ndarray, now_s: float) -> bool:
        """One plan of the take-off scan; False once it is over (route following takes over)."""
        assert self.takeoff_scan is not None
        self._reset_context()  # score from this frame alone, as at take-off
        distance = self.predict(image, [SCAN_NODE])[0].distance
        if self.takeoff_scan.update(distance, now_s) is not None:
            return True
        self._reset_context()  # following starts from a still context, facing the node
        log.info("take-off scan done in %.1f s", self.takeoff_scan.duration_s or 0.0)
        return False

    def _stale(self, frame: Any) -> bool:
        captured = getattr(frame, "capture_time_s", None)
        if self.max_frame_age_s is None or captured is None:
            return False
        return self.wall_clock() - float(captured) > self.max_frame_age_s

    def _plan_due(self, now_s: float, frame: Any) -> bool:
        sequence = getattr(frame, "sequence", None)
        if sequence is not None and sequence == self._last_sequence:
            return False  # the same camera frame again: nothing new to plan on
        if self._last_plan_s is None:
            return True
        return now_s - self._last_plan_s >= plan_due_after_s(self.plan_period_s)

    def command(self, telemetry: Telemetry, now_s: float, frame: Any = None) -> VelocityCommand:
        """Hover without a usable frame or once arrived; otherwise fly the chosen waypoint."""
        if self.ensemble is not None and self._last_command is not None:
            assert self._last_now_s is not None  # set with every command
            self.ensemble.advance(self._last_command, now_s - self._last_now_s)
        if frame is None or self.follower.arrived:
            return self._hover(now_s)
        image = _image_of(frame)
        if image is None:
            self.dropped_frames += 1
            return self._hover(now_s)
        if self._stale(frame):
            self.stale_frames += 1
            return self._hover(now_s)
        if self.takeoff_scan is not None and not self.takeoff_scan.done:
            if self._climbing_to_scan(telemetry, now_s):
                self._last_now_s = now_s
                command = self.controller.turn_in_place(0.0, _altitude_of(telemetry), now_s)
                self._last_command = command
                return command
            # Scored on every new frame, not at the plan rate: the context is this frame alone
            # (no frame spacing to keep), and a finer heading grid stops nearer the best one.
            sequence = getattr(frame, "sequence", None)
            if sequence is None or sequence != self._last_sequence:
                try:
                    scanning = self._scan_step(image, now_s)
                except Exception:  # as below: a planner fault hovers, never crashes
                    self.planner_errors += 1
                    log.exception("planner failed during the take-off scan; hovering")
                    return self._hover(now_s)
                self._last_sequence = sequence
            else:
                scanning = True
            if scanning:
                self._last_now_s = now_s
                altitude = _altitude_of(telemetry)
                rate = self.takeoff_scan.yaw_rate_rad_s  # what `update` says while it turns
                command = self._keep_station(
                    self.controller.turn_in_place(rate, altitude, now_s), telemetry
                )
                self._last_command = command
                return command
            self._last_sequence = None  # plan on this frame: route following begins now
        if self._plan_due(now_s, frame):
            started = time.perf_counter()
            try:
                step, waypoint = self.follower.step(image, self.predict)
            except Exception:  # a planner fault must not take the flight down with it
                self.planner_errors += 1
                log.exception("planner failed; hovering")
                return self._hover(now_s)
            self.plans += 1
            self.plan_latencies_s.append(time.perf_counter() - started)
            self.plan_times_s.append(now_s)
            self._last_plan_s = now_s
            self._last_sequence = getattr(frame, "sequence", None)
            if self.ensemble is not None:
                plan = self.follower.last_waypoints
                assert plan is not None  # set by every follower step
                waypoint = self.ensemble.add(plan, self.route.waypoint_index)
            self.last_step, self.last_waypoint = step, waypoint
            self._trace(now_s, step, telemetry)
            if step.arrived:
                return self._hover(now_s)
        elif self.carry_waypoint and self._last_command is not None:
            assert self.last_waypoint is not None and self._last_now_s is not None
            self.last_waypoint = self.controller.carry_waypoint(
                self.last_waypoint, self._last_command, now_s - self._last_now_s
            )
        assert self.last_waypoint is not None
        dt = None if self._last_now_s is None else now_s - self._last_now_s
        self._last_now_s = now_s
        command = self.controller.command(self.last_waypoint, _altitude_of(telemetry), now_s, dt)
        cap = self.goal_approach_m_s
        if cap is not None and self._goal_is_closest() and command.forward_m_s > cap:
            command = dataclasses.replace(command, forward_m_s=cap)
        self._last_command = command
        return command

    def _climbing_to_scan(self, telemetry: Telemetry, now_s: float) -> bool:
        """Before its scan begins, the vehicle climbs to the route's altitude first.

        Why: a real autopilot may end its take-off well short of the target (PX4 ends
        AUTO.TAKEOFF within NAV_MC_ALT_RAD, 0.8 m by default), and a scan scored while still
        climbing compares views from different heights: on PX4 SIH it never found its best
        heading again, turned twice and gave up. Waits at most `SCAN_CLIMB_MAX_S`.
        """
        scan, target = self.takeoff_scan, self.controller.altitude_m
        altitude = _altitude_of(telemetry)
        if scan is None or scan.started_s is not None or target is None or altitude is None:
            return False
        if self._climb_started_s is None:
            self._climb_started_s = now_s
        if now_s - self._climb_started_s >= SCAN_CLIMB_MAX_S:
            return False
        return altitude < target - SCAN_ALTITUDE_TOLERANCE_M

    def _keep_station(self, command: VelocityCommand, telemetry: Telemetry) -> VelocityCommand:
        """While turning in place for the scan, push back toward where the scan began.

        Why: an autopilot flying velocity setpoints holds no position. PX4 SIH drifted 0.8-2.9 m
        (0.07-0.14 m/s) during the 11-21 s scan, into an obstacle once; ArduCopter 0.00 m. The
        correction uses the autopilot's own position estimate, as its hold mode would, and only
        here: route following steers by the camera alone. Without position and heading (the
        lockstep evaluation passes only an altimeter) the command is left as it is.
        """
        position, attitude = telemetry.position_ned, telemetry.attitude
        if position is None or attitude is None:
            return command
        if self._station_ne is None:
            self._station_ne = (position.north_m, position.east_m)
            return command
        vn = SCAN_STATION_GAIN_PER_S * (self._station_ne[0] - position.north_m)
        ve = SCAN_STATION_GAIN_PER_S * (self._station_ne[1] - position.east_m)
        speed = math.hypot(vn, ve)
        if speed > SCAN_STATION_MAX_M_S:
            vn, ve = vn * SCAN_STATION_MAX_M_S / speed, ve * SCAN_STATION_MAX_M_S / speed
        c, s = math.cos(attitude.yaw_rad), math.sin(attitude.yaw_rad)
        return dataclasses.replace(command, forward_m_s=c * vn + s * ve, right_m_s=-s * vn + c * ve)

    def _goal_is_closest(self) -> bool:
        step = self.last_step
        return step is not None and step.closest_node == self.route.goal_node

    def _trace(self, now_s: float, step: RouteStep, telemetry: Telemetry) -> None:
        true = math.nan
        if telemetry.position_ned is not None:
            true = self.distance_to_goal_m(telemetry.position_ned)
        self.route_trace.append(
            {
                "t_s": round(now_s, 3),
                "closest_node": step.closest_node,
                "best_node": step.best_node,
                "best_distance": round(step.best_distance, 3),
                "goal_distance": None
                if step.goal_distance is None
                else round(step.goal_distance, 3),
                "arrived": step.arrived,
                # Privileged (simulation only, NaN -> None otherwise): for the report, not steering.
                "true_goal_distance_m": None if math.isnan(true) else round(true, 3),
            }
        )

    def planning_stats(self) -> dict[str, float | int | None]:
        """Achieved plan rate and planner latency (for reports and benchmarks)."""
        lat = sorted(self.plan_latencies_s)
        times = self.plan_times_s
        span = times[-1] - times[0] if len(times) > 1 else 0.0
        goals = [g for row in self.route_trace if (g := row["goal_distance"]) is not None]

        def ms(q: float) -> float | None:
            return round(1000 * lat[min(len(lat) - 1, int(q * len(lat)))], 1) if lat else None

        return {
            "plans": self.plans,
            "plan_rate_hz": round((len(times) - 1) / span, 2) if span > 0 else None,
            "plan_latency_p50_ms": ms(0.5),
            "plan_latency_p99_ms": ms(0.99),
            "stale_frames": self.stale_frames,
            "dropped_frames": self.dropped_frames,
            "planner_errors": self.planner_errors,
            "min_goal_distance": min(goals) if goals else None,
            "arrival": self.follower.arrival_reason,
            "takeoff_scan_s": None if self.takeoff_scan is None else self.takeoff_scan.duration_s,
        }

    def _hover(self, now_s: float) -> VelocityCommand:
        if self.takeoff_scan is not None:
            self.takeoff_scan.pause()  # its turned angle is dead-reckoned from our commands
        self._last_now_s = now_s
        self._last_command = VelocityCommand.hover(now_s)
        return self._last_command

    def reached(self, position: PositionNed) -> bool:
        """The route's arrival flag (vision-only: `position` is not used)."""
        return self.follower.arrived

    def progress_text(self) -> str:
        """Where along the route the planner believes it is (for the mission's status line)."""
        return f"route node {self.follower.closest_node + 1}/{len(self.route)}"

    def info(self) -> NavigatorInfo:
        """No goal position (vision only): the route, its progress, the planner's waypoint."""
        return NavigatorInfo(
            progress_text=self.progress_text(),
            route=self.route,
            last_waypoint=self.last_waypoint,
            predict=self.predict,
        )

    def distance_to_goal_m(self, position: PositionNed) -> float:
        """NaN: a vision-only navigator has no goal position, unless one was given (sim)."""
        if self.goal_position is None:
            return math.nan
        return position.horizontal_distance_to(self.goal_position)
