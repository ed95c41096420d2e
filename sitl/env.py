"""Lockstep navigation environment (Gymnasium API) over ``sitl.world.World``.

Lockstep: the simulated clock advances only in ``step``, so episodes run as fast as the CPU
renders, for evaluation and training-data generation. Real-time mode (separate processes, real
sockets) lives elsewhere and reuses the same ``World``.

Action: body-frame velocity and yaw rate [forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s], held
for one control period. Observation: ``{"image": HxWx3 uint8}`` from the forward camera. ``info``
carries privileged data (pose, goal, distance, collisions, clock) for metrics and experts; a
policy under evaluation must not read it.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from sitl.dynamics import MultirotorLimits
from sitl.world import DEFAULT_CAMERA, SCENARIOS, CameraConfig, World


class NavigationEnv(gymnasium.Env):
    """Fly from the layout's start to its goal. ``reset(seed=s)`` builds layout ``s``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}  # noqa: RUF012 (Gymnasium API)

    def __init__(
        self,
        scenario: str = "box",
        camera: CameraConfig = DEFAULT_CAMERA,
        control_hz: float = 15.0,
        flight_altitude_m: float = 1.2,
        max_episode_s: float = 60.0,
        success_radius_m: float = 0.5,
        limits: MultirotorLimits | None = None,
        physics_dt_s: float = 0.005,
        collision_penalty: float = 1.0,
        success_bonus: float = 10.0,
        render_mode: str | None = None,
    ) -> None:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
        if control_hz <= 0 or max_episode_s <= 0:
            raise ValueError("control_hz and max_episode_s must be positive")
        if render_mode not in (None, "rgb_array"):
            raise ValueError("render_mode must be None or 'rgb_array'")
        self.scenario = scenario
        self.camera = camera
        self.control_hz = control_hz
        self.flight_altitude_m = flight_altitude_m
        self.max_episode_s = max_episode_s
        self.success_radius_m = success_radius_m
        self.limits = limits or MultirotorLimits()
        self.physics_dt_s = physics_dt_s
        self.collision_penalty = collision_penalty
        self.success_bonus = success_bonus
        self.render_mode = render_mode
        lim = self.limits
        high = np.array(
            [
                lim.max_horizontal_speed_m_s,
                lim.max_horizontal_speed_m_s,
                lim.max_vertical_speed_m_s,
                lim.max_yaw_rate_rad_s,
            ],
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-high, high, dtype=np.float32)
        self.observation_space = spaces.Dict(
            {"image": spaces.Box(0, 255, (camera.height, camera.width, 3), dtype=np.uint8)}
        )
        self.world: World | None = None
        self._distance_m = 0.0
        self._path_length_m = 0.0

    # --- helpers -------------------------------------------------------------------------

    def _distance(self) -> float:
        assert self.world is not None
        pos = self.world.state.position_ned
        lay = self.world.layout
        return math.hypot(lay.goal_north_m - pos[0], lay.goal_east_m - pos[1])

    def _obs(self) -> dict[str, np.ndarray]:
        assert self.world is not None
        return {"image": self.world.render()}

    def _info(self, collided: bool = False) -> dict[str, Any]:
        assert self.world is not None
        st, lay = self.world.state, self.world.layout
        return {
            "scenario": lay.scenario,
            "layout_seed": lay.seed,
            "position_ned": st.position_ned.copy(),
            "yaw_rad": st.yaw_rad,
            "goal_ned": np.array([lay.goal_north_m, lay.goal_east_m, -self.flight_altitude_m]),
            "goal_item": lay.goal_item,
            "distance_to_goal_m": self._distance_m,
            "collided": collided,
            "collisions": self.world.collisions,
            "sim_time_s": st.time_s,
            "path_length_m": self._path_length_m,
            "shortest_path_m": lay.shortest_path_m,
        }

    # --- Gymnasium API -------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """``seed`` picks the layout (and seeds ``np_random``); without one a layout seed is
        drawn from ``np_random``; ``options={"layout_seed": k}`` picks the layout directly,
        ``options={"layout": L}`` is the layout itself (multi-goal, or flown to another goal)."""
        super().reset(seed=seed)
        options = options or {}
        if "layout" in options:
            layout = options["layout"]
            if self.world is None:
                self.world = World(
                    self.scenario,
                    layout.seed,
                    self.camera,
                    self.limits,
                    self.physics_dt_s,
                    layout=layout,
                )
            self.world.reset(start_altitude_m=self.flight_altitude_m, layout=layout)
            self._distance_m = self._distance()
            self._path_length_m = 0.0
            return self._obs(), self._info()
        if "layout_seed" in options:
            layout_seed = int(options["layout_seed"])
        elif seed is not None:
            layout_seed = int(seed)
        else:
            layout_seed = int(self.np_random.integers(0, 2**31 - 1))
        if self.world is None:
            self.world = World(
                self.scenario, layout_seed, self.camera, self.limits, self.physics_dt_s
            )
        self.world.reset(layout_seed, start_altitude_m=self.flight_altitude_m)
        self._distance_m = self._distance()
        self._path_length_m = 0.0
        return self._obs(), self._info()

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        a = np.clip(np.asarray(action, dtype=float), self.action_space.low, self.action_space.high)
        before = self.world.state.position_ned.copy()
        self.world.set_velocity_target_body(float(a[0]), float(a[1]), float(a[2]), float(a[3]))
        result = self.world.step(1.0 / self.control_hz)
        self._path_length_m += float(np.linalg.norm(self.world.state.position_ned - before))
        previous, self._distance_m = self._distance_m, self._distance()
        terminated = self._distance_m <= self.success_radius_m
        truncated = not terminated and result.time_s >= self.max_episode_s - 1e-9
        reward = previous - self._distance_m
        reward -= self.collision_penalty * float(result.new_collision)
        reward += self.success_bonus * float(terminated)
        return self._obs(), float(reward), terminated, truncated, self._info(result.collided)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.world is None:
            return None
        return self.world.render()

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
