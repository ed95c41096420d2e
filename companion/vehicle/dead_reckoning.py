"""Dead reckoning for a vehicle that reports velocity but no position (the Tello).

A constant-velocity Kalman filter (filterpy) over north / east position and velocity, fed the
drone's ground velocities. Position is never observed, so its covariance only grows: that
growth is the honest answer to "where are we", and the safety supervisor inflates the
geofence by it and stops the mission when it passes a bound. Height needs no filter (the
drone measures it). Time is passed in, so tests replay a flight exactly.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter


class DeadReckoning:
    """North / east from velocity. `velocity_noise_m_s` is the reported velocity's 1-sigma
    error (the Tello's is quantised to 0.1 m/s); `accel_noise_m_s2` the unmodelled
    acceleration between reports. A Kalman filter takes errors as independent from report to
    report, but a rounding error or a sensor bias repeats: `velocity_bias_m_s` (1-sigma) adds
    an error that grows linearly with flight time, so the stated uncertainty does not shrink
    below what such a bias can do."""

    def __init__(
        self,
        velocity_noise_m_s: float = 0.06,
        accel_noise_m_s2: float = 0.5,
        velocity_bias_m_s: float = 0.01,
    ) -> None:
        self.velocity_noise_m_s = velocity_noise_m_s
        self.accel_noise_m_s2 = accel_noise_m_s2
        self.velocity_bias_m_s = velocity_bias_m_s
        self.moving_time_s = 0.0
        self._kf = KalmanFilter(dim_x=4, dim_z=2)  # x = [north, east, v_north, v_east]
        self._kf.H = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
        self._kf.R = np.eye(2) * velocity_noise_m_s**2
        self._time_s: float | None = None
        self.reset()

    def reset(self, north_m: float = 0.0, east_m: float = 0.0) -> None:
        """Here, exactly (at power-on or take-off the position is the origin by definition)."""
        self._kf.x = np.array([north_m, east_m, 0.0, 0.0])
        self._kf.P = np.diag([0.0, 0.0, 0.1, 0.1])
        self._time_s = None
        self.moving_time_s = 0.0

    def update(
        self, v_north_m_s: float, v_east_m_s: float, now_s: float, *, moving: bool = True
    ) -> None:
        """One velocity report at `now_s`. `moving=False` (on the ground, motors off) holds the
        position, and its uncertainty does not grow: a landed drone does not drift."""
        if self._time_s is not None:
            dt = now_s - self._time_s
            if dt > 0:
                self._predict(dt, moving)
                self.moving_time_s += dt if moving else 0.0
        if self._time_s is None or now_s > self._time_s:
            self._time_s = now_s
        if not moving:
            v_north_m_s = v_east_m_s = 0.0
        self._kf.update(np.array([v_north_m_s, v_east_m_s]))

    def _predict(self, dt: float, moving: bool) -> None:
        kf = self._kf
        kf.F = np.array(
            [[1.0, 0.0, dt, 0.0], [0.0, 1.0, 0.0, dt], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
        )
        if moving:
            # White acceleration noise on each axis (the discrete constant-velocity model).
            q = self.accel_noise_m_s2**2
            block = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]) * q
            Q = np.zeros((4, 4))
            Q[np.ix_([0, 2], [0, 2])] = block
            Q[np.ix_([1, 3], [1, 3])] = block
            kf.predict(Q=Q)
        else:
            kf.x[2:] = 0.0
            kf.predict(F=np.eye(4), Q=np.zeros((4, 4)))

    @property
    def position_ne(self) -> tuple[float, float]:
        return float(self._kf.x[0]), float(self._kf.x[1])

    @property
    def velocity_ne(self) -> tuple[float, float]:
        return float(self._kf.x[2]), float(self._kf.x[3])

    @property
    def position_sigma_m(self) -> float:
        """1-sigma horizontal uncertainty along the worst direction: the filter's (largest
        eigenvalue) with the repeated-bias term added."""
        eigenvalues = np.linalg.eigvalsh(self._kf.P[:2, :2])
        bias_m = self.velocity_bias_m_s * self.moving_time_s
        return math.sqrt(max(0.0, float(eigenvalues[-1])) + bias_m**2)
