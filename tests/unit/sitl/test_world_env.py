"""Lockstep Gymnasium environment."""

import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sitl.env import NavigationEnv

pytestmark = pytest.mark.render


def test_check_env_passes():
    env = NavigationEnv("box")
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_reset_hovers_at_flight_altitude_with_privileged_info():
    env = NavigationEnv("furniture", flight_altitude_m=1.5)
    try:
        obs, info = env.reset(seed=4)
        assert obs["image"].shape == (120, 160, 3) and obs["image"].dtype == np.uint8
        assert info["position_ned"][2] == pytest.approx(-1.5)
        assert info["layout_seed"] == 4 and info["collisions"] == 0 and info["sim_time_s"] == 0
        obs, reward, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        assert info["position_ned"][2] == pytest.approx(-1.5)  # hovers, does not fall
        assert info["sim_time_s"] == pytest.approx(1 / 15)
        assert reward == pytest.approx(0.0, abs=1e-9) and not terminated and not truncated
    finally:
        env.close()


def test_flying_the_reference_path_reaches_the_goal_and_terminates():
    env = NavigationEnv("barrier", max_episode_s=60.0)
    try:
        _, info = env.reset(seed=2)
        path = np.array(env.world.layout.reference_path_ned)
        target, total = 1, 0.0
        for _ in range(900):
            pos, yaw = info["position_ned"][:2], info["yaw_rad"]
            while target < len(path) - 1 and np.linalg.norm(path[target] - pos) < 0.3:
                target += 1
            d = path[target] - pos
            bearing = math.atan2(d[1], d[0])
            err = math.remainder(bearing - yaw, 2 * math.pi)
            forward = 0.8 * max(0.0, math.cos(err))
            _, reward, terminated, truncated, info = env.step(
                np.array([forward, 0.0, 0.0, 2.0 * err], dtype=np.float32)
            )
            total += reward
            if terminated or truncated:
                break
        assert terminated and not truncated
        assert info["distance_to_goal_m"] <= 0.5 and info["collisions"] == 0
        assert total > 10  # progress plus the success bonus
        assert info["path_length_m"] >= info["shortest_path_m"] - 0.6
    finally:
        env.close()


def test_time_limit_truncates():
    env = NavigationEnv("box", max_episode_s=1.0, control_hz=10.0)
    try:
        env.reset(seed=0)
        flags = [env.step(np.zeros(4, dtype=np.float32))[3] for _ in range(10)]
        assert flags == [False] * 9 + [True]
    finally:
        env.close()


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="scenario"):
        NavigationEnv("forest")
    env = NavigationEnv("box")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, dtype=np.float32))
