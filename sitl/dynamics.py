"""Kinematic multirotor: tracks a velocity + yaw-rate target with a first-order lag.

Why kinematic and hand-written: the companion only ever commands velocities, and a real
autopilot's velocity loop behaves, seen from outside, like a first-order lag with acceleration
and speed limits. A rigid-body rotor model (MuJoCo's actuators) would add tuning and nothing the
companion can observe. MuJoCo is still used for the scene, collisions and the camera (see
`sitl.world`).

Frames: world NED (north, east, down), floor at down = 0; yaw clockwise from north.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class MultirotorLimits:
    max_horizontal_speed_m_s: float = 3.0
    max_vertical_speed_m_s: float = 1.5
    max_horizontal_accel_m_s2: float = 4.0
    max_vertical_accel_m_s2: float = 3.0
    max_yaw_rate_rad_s: float = 1.5
    max_yaw_accel_rad_s2: float = 6.0
    velocity_time_constant_s: float = 0.2
    yaw_rate_time_constant_s: float = 0.1
    ceiling_m: float = 20.0


@dataclass
class MultirotorState:
    time_s: float = 0.0
    position_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    on_ground: bool = True

    @property
    def altitude_m(self) -> float:
        return -float(self.position_ned[2])


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def body_to_ned(forward: float, right: float, yaw_rad: float) -> tuple[float, float]:
    """Rotate a horizontal body-frame (forward, right) vector into (north, east) by yaw."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * forward - s * right, s * forward + c * right


def _limit_norm(vec: np.ndarray, max_norm: float) -> np.ndarray:
    norm = float(np.linalg.norm(vec))
    return vec if norm <= max_norm or norm == 0.0 else vec * (max_norm / norm)


class Multirotor:
    """A point-mass multirotor with yaw, a floor and a ceiling."""

    def __init__(
        self,
        limits: MultirotorLimits | None = None,
        position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
    ) -> None:
        self.limits = limits or MultirotorLimits()
        self.state = MultirotorState()
        self._target_velocity_ned = np.zeros(3)
        self._target_yaw_rate = 0.0
        self.reset(position_ned, yaw_rad)

    def reset(self, position_ned: tuple[float, float, float], yaw_rad: float) -> None:
        self.state = MultirotorState(
            time_s=0.0,
            position_ned=np.array(position_ned, dtype=float),
            velocity_ned=np.zeros(3),
            yaw_rad=wrap_pi(yaw_rad),
            yaw_rate_rad_s=0.0,
            on_ground=position_ned[2] >= 0.0,
        )
        self._target_velocity_ned = np.zeros(3)
        self._target_yaw_rate = 0.0

    def set_velocity_target_ned(
        self, north_m_s: float, east_m_s: float, down_m_s: float, yaw_rate_rad_s: float
    ) -> None:
        """Set the velocity the vehicle's (emulated) velocity controller tracks."""
        lim = self.limits
        horizontal = _limit_norm(np.array([north_m_s, east_m_s]), lim.max_horizontal_speed_m_s)
        down = float(np.clip(down_m_s, -lim.max_vertical_speed_m_s, lim.max_vertical_speed_m_s))
        self._target_velocity_ned = np.array([horizontal[0], horizontal[1], down])
        self._target_yaw_rate = float(
            np.clip(yaw_rate_rad_s, -lim.max_yaw_rate_rad_s, lim.max_yaw_rate_rad_s)
        )

    def set_velocity_target_body(
        self, forward_m_s: float, right_m_s: float, down_m_s: float, yaw_rate_rad_s: float
    ) -> None:
        north, east = body_to_ned(forward_m_s, right_m_s, self.state.yaw_rad)
        self.set_velocity_target_ned(north, east, down_m_s, yaw_rate_rad_s)

    @property
    def target_velocity_ned(self) -> np.ndarray:
        return self._target_velocity_ned.copy()

    def step(self, dt_s: float) -> MultirotorState:
        """Advance by dt_s seconds (semi-implicit Euler) and return the new state."""
        lim, st = self.limits, self.state
        # First-order lag towards the target, with the acceleration it implies clipped.
        accel = (self._target_velocity_ned - st.velocity_ned) / max(
            lim.velocity_time_constant_s, dt_s
        )
        accel[:2] = _limit_norm(accel[:2], lim.max_horizontal_accel_m_s2)
        max_up = lim.max_vertical_accel_m_s2
        accel[2] = float(np.clip(accel[2], -max_up, max_up))
        velocity = st.velocity_ned + accel * dt_s
        yaw_accel = (self._target_yaw_rate - st.yaw_rate_rad_s) / max(
            lim.yaw_rate_time_constant_s, dt_s
        )
        yaw_accel = float(np.clip(yaw_accel, -lim.max_yaw_accel_rad_s2, lim.max_yaw_accel_rad_s2))
        yaw_rate = st.yaw_rate_rad_s + yaw_accel * dt_s

        position = st.position_ned + velocity * dt_s
        on_ground = False
        if position[2] >= 0.0:  # floor: no sinking, no sliding while resting on it
            position[2] = 0.0
            on_ground = velocity[2] >= 0.0
            if on_ground:
                velocity = np.zeros(3)
                yaw_rate = 0.0
        if position[2] < -lim.ceiling_m:
            position[2] = -lim.ceiling_m
            velocity[2] = max(0.0, velocity[2])
        self.state = MultirotorState(
            time_s=st.time_s + dt_s,
            position_ned=position,
            velocity_ned=velocity,
            yaw_rad=wrap_pi(st.yaw_rad + yaw_rate * dt_s) if not on_ground else st.yaw_rad,
            yaw_rate_rad_s=yaw_rate,
            on_ground=on_ground,
        )
        return self.state
