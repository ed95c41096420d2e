"""The paper's navigation metrics (VLFly section IV-B) as pure functions over trajectories.

Rules used here (state them in reports):
- NE: horizontal distance from the final position to the goal (m).
- Success: the final distance is within the success radius (0.5 m, the paper's simulation
  threshold) AND the episode was not ended by a crash (the paper counts a crash as failure).
- OS (oracle success): some point of the trajectory came within the success radius (a crash
  afterwards does not undo it; it is an upper bound on what a perfect stop rule would give).
- SPL: success * shortest / max(shortest, path length), the shortest path being the layout's
  planned collision-free path; the path length is the horizontal length of the trajectory.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

SUCCESS_RADIUS_M = 0.5


@dataclass(frozen=True)
class EpisodeMetrics:
    """One episode's metrics (units in the field names)."""

    ne_m: float
    oracle_success: bool
    success: bool
    spl: float
    path_length_m: float
    shortest_path_m: float
    collisions: int
    crashed: bool
    timeout: bool


def _as_ne(trajectory_ne: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    traj = np.asarray(trajectory_ne, dtype=float)
    if traj.ndim != 2 or traj.shape[0] == 0 or traj.shape[1] < 2:
        raise ValueError("trajectory must be a non-empty (T, 2+) array of (north, east, ...)")
    return traj[:, :2]


def horizontal_path_length_m(trajectory_ne: Sequence[Sequence[float]] | np.ndarray) -> float:
    traj = _as_ne(trajectory_ne)
    return float(sum(math.dist(a, b) for a, b in itertools.pairwise(traj.tolist())))


def distances_to_goal_m(
    trajectory_ne: Sequence[Sequence[float]] | np.ndarray, goal_ne: Sequence[float]
) -> np.ndarray:
    traj = _as_ne(trajectory_ne)
    return np.hypot(traj[:, 0] - goal_ne[0], traj[:, 1] - goal_ne[1])


def spl(success: bool, shortest_path_m: float, path_length_m: float) -> float:
    if not success:
        return 0.0
    denom = max(shortest_path_m, path_length_m)
    return 1.0 if denom <= 0 else float(shortest_path_m / denom)


def episode_metrics(
    trajectory_ne: Sequence[Sequence[float]] | np.ndarray,
    goal_ne: Sequence[float],
    shortest_path_m: float,
    collisions: int = 0,
    crashed: bool = False,
    timeout: bool = False,
    success_radius_m: float = SUCCESS_RADIUS_M,
) -> EpisodeMetrics:
    """Metrics of one trajectory (positions in world NED; only north/east are used)."""
    dist = distances_to_goal_m(trajectory_ne, goal_ne)
    length = horizontal_path_length_m(trajectory_ne)
    ne = float(dist[-1])
    success = ne <= success_radius_m and not crashed
    return EpisodeMetrics(
        ne_m=ne,
        oracle_success=bool(dist.min() <= success_radius_m),
        success=bool(success),
        spl=spl(success, shortest_path_m, length),
        path_length_m=length,
        shortest_path_m=float(shortest_path_m),
        collisions=int(collisions),
        crashed=bool(crashed),
        timeout=bool(timeout),
    )


def aggregate(episodes: Sequence[EpisodeMetrics]) -> dict[str, Any]:
    """Paper-style summary: NE mean (m), OS and SR in percent, SPL mean in [0, 1]."""
    n = len(episodes)
    if n == 0:
        raise ValueError("no episodes to aggregate")
    return {
        "episodes": n,
        "NE": float(np.mean([e.ne_m for e in episodes])),
        "OS": 100.0 * sum(e.oracle_success for e in episodes) / n,
        "SR": 100.0 * sum(e.success for e in episodes) / n,
        "SPL": float(np.mean([e.spl for e in episodes])),
        "collisions": int(sum(e.collisions for e in episodes)),
        "episodes_with_collision": int(sum(e.collisions > 0 for e in episodes)),
        "crashes": int(sum(e.crashed for e in episodes)),
        "timeouts": int(sum(e.timeout for e in episodes)),
    }
