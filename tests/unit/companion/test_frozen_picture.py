"""The frozen-camera detector: a repeated picture trips it, a slowly changing one must not.

What PX4 SIH flew into: braking at 0.1-0.2 m/s, each rendered frame differed from the one before
by less than the tolerance; and hovering, its estimate's velocity read 0.2 m/s back and forth.
A detector that compared neighbouring frames and trusted the velocity called the live camera
frozen in 4 of 10 demo flights.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.safety.monitors import FrozenPictureDetector
from companion.types import Attitude, PositionNed, Telemetry, VelocityNed

FPS = 15.0


def _telemetry(speed_m_s: float, yaw_rate_rad_s: float = 0.0) -> Telemetry:
    return Telemetry(
        velocity_ned=VelocityNed(speed_m_s, 0.0, 0.0),
        attitude=Attitude(0.0, 0.0, 0.0, yaw_rate_rad_s),
    )


def _fly(detector: FrozenPictureDetector, frames: list[np.ndarray], tel: Telemetry) -> float:
    """Feed frames at the camera's rate; return the longest frozen time seen."""
    longest = 0.0
    for i, frame in enumerate(frames):
        longest = max(longest, detector.update(i / FPS, frame, i, tel))
    return longest


def _grey(level: float) -> np.ndarray:
    return np.full((120, 160, 3), level, dtype=np.float32).astype(np.uint8)


def test_a_repeated_picture_while_moving_counts_as_frozen() -> None:
    frames = [_grey(100.0)] * int(2 * FPS)
    longest = _fly(FrozenPictureDetector(), frames, _telemetry(0.5))
    assert longest >= 1.8


def test_a_repeated_picture_while_hovering_does_not_count() -> None:
    frames = [_grey(100.0)] * int(2 * FPS)
    assert _fly(FrozenPictureDetector(), frames, _telemetry(0.05)) == 0.0


def test_turning_in_place_counts_as_motion() -> None:
    frames = [_grey(100.0)] * int(2 * FPS)
    assert _fly(FrozenPictureDetector(), frames, _telemetry(0.0, yaw_rate_rad_s=0.4)) >= 1.8


def test_a_slow_drift_that_changes_each_frame_by_less_than_the_tolerance_is_not_frozen() -> None:
    # Each frame is brighter by 0.2 grey levels: under the 0.5 tolerance frame to frame, but
    # 3 grey levels a second. Compared with its neighbour, every frame looks unchanged.
    frames = [np.full((120, 160, 3), 100.0 + 0.2 * i, dtype=np.float32) for i in range(45)]
    assert _fly(FrozenPictureDetector(), frames, _telemetry(0.2)) < 0.5


def test_a_change_after_a_freeze_resets_the_count() -> None:
    detector = FrozenPictureDetector()
    frozen = _fly(detector, [_grey(100.0)] * 15, _telemetry(0.5))
    assert frozen > 0.8
    assert detector.update(2.0, _grey(140.0), 99, _telemetry(0.5)) == 0.0


def _at(north: float, yaw: float = 0.0, speed: float = 0.0) -> Telemetry:
    return Telemetry(
        position_ned=PositionNed(north, 0.0, -1.2),
        velocity_ned=VelocityNed(speed, 0.0, 0.0),
        attitude=Attitude(0.0, 0.0, yaw, 0.0),
    )


def test_with_a_pose_a_repeated_picture_is_frozen_once_the_vehicle_has_moved() -> None:
    detector = FrozenPictureDetector()
    frozen = [detector.update(i / FPS, _grey(100.0), i, _at(0.5 * i / FPS)) for i in range(30)]
    assert frozen[5] == 0.0  # 0.17 m: not yet moved far enough to tell
    assert frozen[-1] == pytest.approx(29 / FPS)  # since the picture last changed


def test_with_a_pose_a_repeated_picture_while_turning_is_frozen() -> None:
    detector = FrozenPictureDetector()
    frozen = [detector.update(i / FPS, _grey(100.0), i, _at(0.0, 0.4 * i / FPS)) for i in range(30)]
    assert frozen[-1] > 1.5


def test_a_hover_whose_estimate_velocity_swings_is_not_motion() -> None:
    # PX4 SIH hovering: the estimate's velocity swings +-0.25 m/s, the position stays put.
    detector = FrozenPictureDetector()
    frozen = [
        detector.update(i / FPS, _grey(100.0), i, _at(0.02 * (i % 2), speed=0.25 * (-1) ** i))
        for i in range(60)
    ]
    assert max(frozen) == 0.0


def test_a_gap_without_frames_is_not_a_frozen_picture() -> None:
    # Frames stop for 2 s while the vehicle turns (a starved renderer): the stale-camera
    # monitor's case; the picture itself never repeated.
    detector = FrozenPictureDetector()
    detector.update(0.0, _grey(100.0), 0, _at(0.0, 0.0))
    gap = [detector.update(t, None, None, _at(0.0, 0.4 * t)) for t in (0.5, 1.0, 1.5, 2.0)]
    assert max(gap) == 0.0
    assert detector.update(2.1, _grey(140.0), 1, _at(0.0, 0.84)) == 0.0
