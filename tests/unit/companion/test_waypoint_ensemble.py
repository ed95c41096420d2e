"""WaypointEnsemble: earlier plans carried by dead reckoning and averaged for the same moment."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.waypoint_ensemble import WaypointEnsemble
from companion.types import VelocityCommand


def straight_plan(offset: float = 0.0) -> np.ndarray:
    """Waypoints k+1 units ahead (1 m/s at 0.25 m spacing, 4 Hz), `offset` units to the left."""
    return np.array([[k + 1.0, offset, 1.0, 0.0] for k in range(5)])


def test_first_plan_is_flown_as_predicted():
    ensemble = WaypointEnsemble(2, scale_m=0.25, period_s=0.25)
    assert np.allclose(ensemble.add(straight_plan(0.3), 2), straight_plan(0.3)[2])
    assert ensemble.last_joined == 0


def test_consistent_plans_average_to_the_same_waypoint():
    """Flying straight at 1 m/s, the plan 0.25 s old predicts the same point (its index 3)."""
    ensemble = WaypointEnsemble(2, scale_m=0.25, period_s=0.25)
    ensemble.add(straight_plan(), 2)
    ensemble.advance(VelocityCommand(1.0, 0.0, 0.0, 0.0, 0.0), 0.25)
    assert np.allclose(ensemble.add(straight_plan(), 2), [3.0, 0.0, 1.0, 0.0])
    assert ensemble.last_joined == 1


def test_disagreeing_plans_are_averaged():
    ensemble = WaypointEnsemble(1, scale_m=0.25, period_s=0.25)
    ensemble.add(straight_plan(1.0), 2)  # one unit left
    ensemble.advance(VelocityCommand(1.0, 0.0, 0.0, 0.0, 0.0), 0.25)
    mean = ensemble.add(straight_plan(-1.0), 2)  # one unit right
    assert mean[:2] == pytest.approx([3.0, 0.0])


def test_a_turn_rotates_the_earlier_plan_into_the_new_frame():
    """After turning 90 degrees left in place, a point ahead lies to the right (y < 0)."""
    ensemble = WaypointEnsemble(1, scale_m=0.25, period_s=0.25)
    ensemble.add(straight_plan(), 0)
    # NED yaw rate is clockwise positive: -pi/2 rad/s for 1 s is a quarter turn left.
    ensemble.advance(VelocityCommand(0.0, 0.0, 0.0, -math.pi / 2, 0.0), 1.0)
    new_plan = np.array([[0.0, -(k + 1.0), 0.0, -1.0] for k in range(5)])
    mean = ensemble.add(new_plan, 0)  # the old plan 1 s = 4 steps old: its waypoint 4
    assert mean[:2] == pytest.approx([0.0, -3.0], abs=1e-9)  # (-1 and -5 averaged)
    assert mean[2:] == pytest.approx([0.0, -1.0], abs=1e-9)  # the heading turned too


def test_plans_beyond_their_horizon_do_not_join():
    ensemble = WaypointEnsemble(4, scale_m=0.25, period_s=0.25)
    ensemble.add(straight_plan(), 2)
    ensemble.advance(VelocityCommand(1.0, 0.0, 0.0, 0.0, 0.0), 0.75)  # 3 steps: index 5 needed
    assert np.allclose(ensemble.add(straight_plan(2.0), 2), straight_plan(2.0)[2])
    assert ensemble.last_joined == 0


def test_reset_forgets_earlier_plans():
    ensemble = WaypointEnsemble(2, scale_m=0.25, period_s=0.25)
    ensemble.add(straight_plan(1.0), 2)
    ensemble.reset()
    ensemble.advance(VelocityCommand(1.0, 0.0, 0.0, 0.0, 0.0), 0.25)
    assert np.allclose(ensemble.add(straight_plan(-1.0), 2), straight_plan(-1.0)[2])


@pytest.mark.parametrize("kwargs", [{"plans": 0}, {"scale_m": 0.0}, {"period_s": -1.0}])
def test_bad_settings_are_refused(kwargs):
    settings = {"plans": 1, "scale_m": 0.25, "period_s": 0.25, **kwargs}
    with pytest.raises(ValueError):
        WaypointEnsemble(**settings)


def test_position_only_waypoints_are_averaged_too():
    ensemble = WaypointEnsemble(1, scale_m=0.25, period_s=0.25)
    ensemble.add(straight_plan(1.0)[:, :2], 2)
    ensemble.advance(VelocityCommand(1.0, 0.0, 0.0, 0.2, 0.0), 0.25)
    assert ensemble.add(straight_plan(-1.0)[:, :2], 2).shape == (2,)
    with pytest.raises(ValueError, match="waypoints must be"):
        ensemble.add(np.zeros(4), 2)
