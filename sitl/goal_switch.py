"""Goal-switch demonstrations: the expert turns away from a wrong goal panel to the right one.

Why: in rooms with several goal panels the planner's commonest failure (issue 31) is flying to
another goal's panel and stopping there, the route's goal node the closest: every demonstration
it was trained on ended at a panel with the vehicle stopped, and none showed a panel that is
not the goal. HG-DAgger rounds (`sitl.recovery`) reach that state only when the learner happens
to fly there. Here the privileged expert flies it on purpose: it flies toward a decoy (another
goal of the same room) and, at a random distance before the decoy's goal point, replans from
where it is to the target and flies there. Only the part after the switch is labelled, with
``context`` frames of the approach before it as the first sample's context (as a recovery
demonstration keeps the learner's frames), so every sample is a frame near or facing the decoy
panel with the target's goal image, and the expert leaving it for the target.

A room with N goals gives N * (N - 1) demonstrations, named ``<scenario>_<seed>_g<j>_from<i>``
(target j, decoy i). Expert flights only: about as cheap as expert data, unlike a recovery
round, which flies the learner's planner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.env import NavigationEnv
from sitl.eval.baselines import ExpertPolicy
from sitl.recovery import replan_from
from sitl.world import Layout


@dataclass(frozen=True)
class Switch:
    """Where the expert leaves the decoy for the target."""

    # Distance to the decoy's goal point (0.8 m in front of its panel) at the switch. The
    # planner's wrong stops were seen 3.3-6.8 m from the target, at the decoy; this spans
    # from its goal point to a little before, where a decoy fills most of the view.
    distance_m: tuple[float, float] = (0.2, 1.5)
    context: int = 5  # frames kept before the switch (the model's context size)


@dataclass(frozen=True)
class SwitchEpisode:
    """One flown switch: reached the target or not, and the labelled frames and poses."""

    reached: bool
    frames: list[np.ndarray]
    positions_ned: np.ndarray  # [T, 3]
    yaws_ned: np.ndarray  # [T]
    switch_frame: int  # index into ``frames`` of the first labelled frame (-1: never switched)
    switch_distance_m: float


def switch_pairs(room: Layout) -> list[tuple[int, int]]:
    """(target, decoy) index pairs of ``room.goals``, every ordered pair of distinct goals."""
    n = len(room.goals)
    return [(j, i) for j in range(n) for i in range(n) if i != j]


def fly_switch_episode(
    env: NavigationEnv,
    room: Layout,
    target: int,
    decoy: int,
    rate_hz: float,
    rule: Switch = Switch(),
    expert: type[ExpertPolicy] = ExpertPolicy,
) -> SwitchEpisode:
    """Fly toward ``room.goals[decoy]``, then switch to ``room.goals[target]``; see the module doc.

    The environment is reset to the room flown to the target, so arrival, collisions and the
    episode's time limit are the target's. A decoy flight that ends (crash, time limit) before
    the switch yields no demonstration (``switch_frame`` -1).
    """
    if target == decoy:
        raise ValueError("the decoy must be another goal than the target")
    goals = room.goals
    to_target = room.with_goal(goals[target].item)
    to_decoy = room.with_goal(goals[decoy].item)
    every = round(env.control_hz / rate_hz)
    rng = np.random.default_rng([room.seed, 5113, target, decoy, sum(map(ord, room.scenario))])
    switch_at_m = float(rng.uniform(*rule.distance_m))
    decoy_goal = np.asarray(to_decoy.goal_ne, float)
    obs, info = env.reset(seed=room.seed, options={"layout": to_target})
    policy = expert()
    policy.reset(to_decoy)
    frames: list[np.ndarray] = []
    positions: list[np.ndarray] = []
    yaws: list[float] = []
    switch_frame, switched_at_m = -1, math.nan
    step, terminated, truncated = 0, False, False
    while True:
        if step % every == 0 or terminated:
            frames.append(obs["image"].copy())
            positions.append(np.asarray(info["position_ned"], float).copy())
            yaws.append(float(info["yaw_rad"]))
            here = np.asarray(info["position_ned"][:2], float)
            if switch_frame < 0 and not terminated:
                gap = float(np.hypot(*(here - decoy_goal)))
                if gap <= switch_at_m:
                    replanned = replan_from(to_target, here)
                    if replanned is None:
                        break
                    policy = expert()
                    policy.reset(replanned)
                    switch_frame, switched_at_m = len(frames) - 1, gap
        if terminated or truncated:
            break
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        step += 1
        if info["collided"]:
            terminated = False
            break
    reached = bool(terminated) and switch_frame >= 0
    if switch_frame < 0:
        return SwitchEpisode(False, [], np.zeros((0, 3)), np.zeros(0), -1, math.nan)
    first = max(0, switch_frame - rule.context)
    return SwitchEpisode(
        reached,
        frames[first:],
        np.array(positions[first:]),
        np.array(yaws[first:]),
        switch_frame - first,
        switched_at_m,
    )
