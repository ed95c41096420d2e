"""Temporal ensembling of ViNT plans: average each waypoint with earlier plans' for the same time.

Why (not in the paper's deploy code): every plan predicts 5 waypoints, one planner step
apart, and the deploy code flies one of them and throws the rest away. A plan made ``a``
seconds ago also predicted where the vehicle should be at the time the new plan's chosen
waypoint refers to (its waypoint ``index + a / DT``), so the two can be averaged, as ACT's
temporal ensembling does with overlapping action chunks (Zhao et al. 2023). It is the time
axis counterpart of mirror averaging (`VintGoalScorer`): less variance from a single noisy
plan, at no model cost.

Vision only: an older plan's waypoints, given in the body frame of its plan time, are carried
into the current body frame by dead reckoning from our own velocity commands (translation and
yaw), never from a position fix. Written by hand: no library does ensembling of body-frame
waypoint chunks under dead reckoning.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from companion.types import VelocityCommand

# How far past its last waypoint (in planner steps) an earlier plan may still join, its last
# waypoint standing in: plans come a little later than the planner step in a control loop
# ticked at its own rate (15 Hz lockstep: every 0.267 s for a 0.25 s step), so with waypoint
# index 2 the plan two back would otherwise always miss its horizon by 0.13 steps.
HORIZON_SLACK = 0.5


class WaypointEnsemble:
    """Keeps the last plans' waypoints in the current body frame and averages the chosen one.

    Waypoints are normalised (units of ``scale_m``; x forward, y left, then cos and sin of the
    heading), ``period_s`` is the planner step they are spaced by (the training frame period).
    ``plans`` is how many earlier plans may join the average; each joins only while the time
    it must look ahead to still lies within its predicted horizon (`HORIZON_SLACK` aside).
    """

    def __init__(self, plans: int, scale_m: float, period_s: float) -> None:
        if plans < 1 or scale_m <= 0 or period_s <= 0:
            raise ValueError("plans must be >= 1, scale_m and period_s > 0")
        self.plans = plans
        self.scale_m = scale_m
        self.period_s = period_s
        # (seconds since the plan, its waypoints [n, 4] in the current body frame)
        self._earlier: deque[tuple[float, np.ndarray]] = deque(maxlen=plans)
        self.last_joined = 0  # how many earlier plans joined the last average

    def reset(self) -> None:
        self._earlier.clear()
        self.last_joined = 0

    def advance(self, command: VelocityCommand, dt_s: float) -> None:
        """The vehicle flew ``command`` for ``dt_s``: move the stored plans into its new frame."""
        if dt_s <= 0 or not self._earlier:
            return
        # Body-frame displacement (left positive) and left turn, from our own command.
        dx = command.forward_m_s * dt_s / self.scale_m
        dy = -command.right_m_s * dt_s / self.scale_m
        turned = -command.yaw_rate_rad_s * dt_s  # NED yaw rate is clockwise positive
        c, s = math.cos(turned), math.sin(turned)
        rotate = np.array([[c, s], [-s, c]])  # a vector in the old frame -> the new frame
        for i, (age_s, waypoints) in enumerate(self._earlier):
            moved = waypoints.copy()
            moved[:, :2] = (waypoints[:, :2] - (dx, dy)) @ rotate.T
            if waypoints.shape[1] >= 4:  # the predicted heading (cos, sin) turns too
                moved[:, 2:4] = waypoints[:, 2:4] @ rotate.T
            self._earlier[i] = (age_s + dt_s, moved)

    def add(self, waypoints: np.ndarray, index: int) -> np.ndarray:
        """A new plan's waypoints [n, 4]; returns waypoint ``index`` averaged with the earlier
        plans' prediction for the same moment (interpolated between their waypoints)."""
        plan = np.asarray(waypoints, dtype=np.float64)
        if plan.ndim != 2 or plan.shape[1] < 2 or not len(plan):
            raise ValueError(f"waypoints must be [n, 2] or [n, 4], got {plan.shape}")
        index = min(index, len(plan) - 1)
        chosen = [plan[index]]
        for age_s, earlier in self._earlier:
            at = index + age_s / self.period_s
            if at > len(earlier) - 1 + HORIZON_SLACK:
                continue  # beyond that plan's horizon
            at = min(at, len(earlier) - 1)
            low = min(math.floor(at), len(earlier) - 2)
            frac = at - low
            chosen.append((1 - frac) * earlier[low] + frac * earlier[low + 1])
        self.last_joined = len(chosen) - 1
        self._earlier.appendleft((0.0, plan.copy()))
        mean = np.mean(chosen, axis=0)
        norm = math.hypot(float(mean[2]), float(mean[3])) if mean.size >= 4 else 0.0
        if norm > 1e-9:
            mean[2:4] /= norm  # a unit heading vector, as the model's head outputs
        return mean
