"""Topological route following, as in the ViNT / VLFly deploy code (`navigate.py`).

A route is a list of images recorded along a flown path (one per second in the paper). Each
tick the planner scores the nodes in a window [closest - radius, closest + radius]; the node
with the smallest predicted temporal distance becomes the closest one, and when that distance
is under `close_threshold` we advance one node and follow the next node's waypoints instead.

Difference from the deploy code: it flags arrival as soon as the closest node *becomes* the last
one; we flag it only when the last node is the best in the window *and* its predicted distance
is under `goal_threshold` (default: `close_threshold`), so the vehicle actually flies up to the
goal view; a tighter goal threshold than the advance threshold lets it close in on the goal
instead of stopping a node-spacing short. A single goal image is a route of one node.

A second arrival test (`goal_stop_waypoint`; off here, on in the mission profile's defaults):
with the goal node the closest, the planner's chosen waypoint shorter than that (in frame
spacings) for `goal_stop_plans` plans in a row. The planner was trained on demonstrations that
end at the goal, so it brings the vehicle to a stop there; once stopped, its distance to the
goal image is the least reliable output it has (logged in simulation: 0.5 frames while
approaching, then 5-18 at a standstill on the goal), and a distance test alone can miss the
goal and let the vehicle wander off it.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np


class Prediction(Protocol):
    """What the route needs of a plan; `models.planner.inference.PlannerOutput` fits.

    A protocol, not an import, so route logic does not pull in torch.
    """

    @property
    def distance(self) -> float: ...

    @property
    def waypoints(self) -> np.ndarray: ...


# (frame, node indices) -> one prediction per node: batch form so a ViNT adapter can encode
# the frame once and fuse it with every candidate goal in one pass.
PredictNodes = Callable[[np.ndarray, Sequence[int]], Sequence[Prediction]]

_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
# goal.jpg in a route folder is a view of the goal for grounding (models.retrieval.pool), not a
# route node.
GOAL_VIEW_STEM = "goal"


@dataclass(frozen=True)
class TopologicalRoute:
    """Route images (RGB uint8 [H, W, 3], start first) and the deploy code's parameters."""

    images: list[np.ndarray]
    close_threshold: float = 5.0
    radius: int = 2
    waypoint_index: int = 4
    goal_threshold: float | None = None  # None: close_threshold
    goal_stop_waypoint: float | None = None  # None: no stop test
    goal_stop_plans: int = 2

    @property
    def arrival_threshold(self) -> float:
        return self.close_threshold if self.goal_threshold is None else self.goal_threshold

    def __post_init__(self) -> None:
        if not self.images:
            raise ValueError("a route needs at least one image (the goal)")
        if self.radius < 0:
            raise ValueError(f"radius must be >= 0, got {self.radius}")
        if self.goal_stop_plans < 1:
            raise ValueError(f"goal_stop_plans must be >= 1, got {self.goal_stop_plans}")
        for i, image in enumerate(self.images):
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
                raise ValueError(f"route image {i} is not RGB uint8 [H, W, 3]: {image.shape}")

    @classmethod
    def single_goal(cls, image: np.ndarray, **kwargs: float) -> TopologicalRoute:
        """Single-goal-image mode: a route of one node."""
        return cls([image], **kwargs)  # type: ignore[arg-type]

    def __len__(self) -> int:
        return len(self.images)

    @property
    def goal_node(self) -> int:
        return len(self.images) - 1

    def window(self, closest: int) -> range:
        """Candidate nodes around `closest`, clipped to the route."""
        return range(max(closest - self.radius, 0), min(closest + self.radius, self.goal_node) + 1)


@dataclass(frozen=True)
class RouteStep:
    """One tick's decision: which node to follow, the new closest node, arrival."""

    closest_node: int  # after this tick
    follow_node: int  # whose waypoints to fly
    best_node: int  # smallest predicted distance in the window
    best_distance: float
    arrived: bool
    goal_distance: float | None = None  # the goal node's prediction, when it was scored


def decide(
    window: range,
    distances: Sequence[float],
    close_threshold: float,
    goal_node: int,
    goal_threshold: float | None = None,
) -> RouteStep:
    """The deploy code's update, pure: pick the nearest node, advance if it is close enough;
    arrive when the goal node is the nearest and under ``goal_threshold``."""
    if len(distances) != len(window) or not len(window):
        raise ValueError(f"{len(distances)} distances for a window of {len(window)} nodes")
    offset = int(np.argmin(np.asarray(distances, dtype=np.float64)))
    best = window.start + offset
    best_distance = float(distances[offset])
    goal = float(distances[goal_node - window.start]) if goal_node in window else None
    close = best_distance < close_threshold
    if close and best < goal_node:
        nxt = min(best + 1, goal_node)
        follow = min(nxt, window.stop - 1)  # next node's waypoints if it was scored
        return RouteStep(nxt, follow, best, best_distance, False, goal)
    arrive_below = close_threshold if goal_threshold is None else goal_threshold
    arrived = best == goal_node and best_distance < arrive_below
    return RouteStep(best, best, best, best_distance, arrived, goal)


def natural_key(path: Path) -> tuple[int, str]:
    """Sort '2.jpg' before '10.jpg' (names are node numbers in the deploy code's maps)."""
    match = re.match(r"\d+", path.stem)
    return (int(match.group()) if match else 1 << 62, path.name)


def load_route(folder: str | Path, **params: float) -> TopologicalRoute:
    """Read 0.jpg, 1.jpg, ..., 10.jpg (natural order) from `folder` as a route (a goal.jpg, the
    route's goal view for grounding, is not a node)."""
    folder = Path(folder)
    paths = sorted(
        (
            p
            for p in folder.iterdir()
            if p.suffix.lower() in _IMAGE_SUFFIXES and p.stem != GOAL_VIEW_STEM
        ),
        key=natural_key,
    )
    if not paths:
        raise FileNotFoundError(f"no route images ({', '.join(_IMAGE_SUFFIXES)}) in {folder}")
    return TopologicalRoute([read_rgb(p) for p in paths], **params)  # type: ignore[arg-type]


def load_route_image(path: str | Path, **params: float) -> TopologicalRoute:
    """Single-goal-image mode from a file: a route of one node."""
    return TopologicalRoute.single_goal(read_rgb(Path(path)), **params)


def read_rgb(path: Path) -> np.ndarray:
    """An image file as RGB uint8 [H, W, 3]; a clear error if it cannot be decoded."""
    import cv2  # imported here: only loading from disk needs it

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"cannot decode image {path}")
    return np.ascontiguousarray(bgr[..., ::-1])


def save_route(images: Sequence[np.ndarray], folder: str | Path, meta: dict | None = None) -> Path:
    """Write a route as the deploy code's topomap does (0.jpg, 1.jpg, ...) plus route.json.

    Refuses a folder that already holds route images, so a recorded route is never mixed with
    (or silently overwritten by) another one.
    """
    import json

    import cv2

    folder = Path(folder)
    if folder.is_dir() and any(p.suffix.lower() in _IMAGE_SUFFIXES for p in folder.iterdir()):
        raise FileExistsError(f"{folder} already holds route images; choose an empty folder")
    TopologicalRoute(list(images))  # validates every image before anything is written
    folder.mkdir(parents=True, exist_ok=True)
    for i, image in enumerate(images):
        if not cv2.imwrite(str(folder / f"{i}.jpg"), np.ascontiguousarray(image[..., ::-1])):
            raise OSError(f"cannot write {folder / f'{i}.jpg'}")
    info = {"nodes": len(images), **(meta or {})}
    (folder / "route.json").write_text(json.dumps(info, indent=1))
    return folder


class RouteFollower:
    """The route state (closest node, arrival) across ticks."""

    def __init__(self, route: TopologicalRoute) -> None:
        self.route = route
        self.closest_node = 0
        self.last_step: RouteStep | None = None
        self.stopped_plans = 0  # consecutive plans stopped at the goal node
        self.arrival_reason: str | None = None  # "goal_distance" or "planner_stopped"
        self.last_waypoints: np.ndarray | None = None  # the followed node's whole plan

    def reset(self) -> None:
        self.closest_node = 0
        self.last_step = None
        self.last_waypoints = None
        self.stopped_plans = 0
        self.arrival_reason = None

    @property
    def arrived(self) -> bool:
        """Latched: once arrived, the follower stays arrived until `reset`."""
        return self.arrival_reason is not None

    def _stopped_at_goal(self, step: RouteStep, waypoint: np.ndarray) -> bool:
        """The stop test of the module docstring, counted across plans."""
        r = self.route
        if r.goal_stop_waypoint is None:
            return False
        still = math.hypot(float(waypoint[0]), float(waypoint[1])) < r.goal_stop_waypoint
        at_goal = step.closest_node == r.goal_node
        self.stopped_plans = self.stopped_plans + 1 if still and at_goal else 0
        return self.stopped_plans >= r.goal_stop_plans

    def candidates(self) -> range:
        return self.route.window(self.closest_node)

    def update(self, outputs: Sequence[Prediction]) -> tuple[RouteStep, np.ndarray]:
        """Apply one tick's predictions for `candidates()`; returns the step and the waypoint."""
        window = self.candidates()
        if len(outputs) != len(window):
            raise ValueError(f"{len(outputs)} predictions for a window of {len(window)} nodes")
        r = self.route
        distances = [o.distance for o in outputs]
        step = decide(window, distances, r.close_threshold, r.goal_node, r.goal_threshold)
        waypoints = outputs[step.follow_node - window.start].waypoints
        self.last_waypoints = np.asarray(waypoints, dtype=np.float64)
        index = min(r.waypoint_index, len(waypoints) - 1)
        waypoint = np.asarray(waypoints[index], dtype=np.float64)
        stopped = self._stopped_at_goal(step, waypoint)
        if not self.arrived and (step.arrived or stopped):
            self.arrival_reason = "goal_distance" if step.arrived else "planner_stopped"
        if stopped and not step.arrived:
            step = dataclasses.replace(step, arrived=True)
        self.closest_node = step.closest_node
        self.last_step = step
        return step, waypoint

    def step(self, frame: np.ndarray, predict: PredictNodes) -> tuple[RouteStep, np.ndarray]:
        """Score the window on `frame` with `predict` and update."""
        window = self.candidates()
        return self.update(list(predict(frame, list(window))))
