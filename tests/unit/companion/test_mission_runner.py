"""MissionRunner + SafetySupervisor on an in-process vehicle double (real time, small delays).

Each test flies one mission through the real runner, supervisor, failsafe and setpoint stream,
injects one fault from the double's knobs or the navigator, and asserts what the vehicle was
commanded and the report's outcome and failsafe timeline. The same faults against emulated and
real autopilots in other processes are in `test_fault_injection.py` and `test_real_sitl.py`.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from companion.control import NavigatorInfo
from companion.control.goal_seeker import GoalSeeker, SeekerLimits
from companion.mission import MissionRunner
from companion.profile import parse_profile
from companion.types import PositionNed, Telemetry, VelocityCommand
from tests.support.vehicle_double import VehicleDouble

FAST_SAFETY = {
    "stop": {"action": "land", "delay_s": 0.5},
    "error": {"action": "hold", "delay_s": 0.3},
    "link": {"action": "hold", "delay_s": 0.5},
    "position": {"timeout_s": 0.3, "action": "land", "delay_s": 0.3},
    "estimator": {"action": "land", "delay_s": 0.3},
    "planner": {"hang_after_s": 0.5, "action": "hold", "delay_s": 0.5},
    "tracking": {"max_error_m_s": 0.7, "after_s": 1.0, "action": "hold", "delay_s": 0.5},
    "battery": {"min_remaining_pct": 20, "action": "land", "delay_s": 0.3},
    "geofence": {"radius_m": 4.0, "stopping_time_s": 0.6, "buffer_m": 0.2, "delay_s": 0.5},
    "goal_hover_s": 0.3,
}


def profile(**overrides: Any):
    data: dict[str, Any] = {
        "name": "runner-test",
        "vehicle": {"type": "px4", "connection": "udpin:127.0.0.1:0", "heartbeat_timeout_s": 0.5},
        "limits": {"max_forward_m_s": 1.0, "takeoff_altitude_m": 1.0, "max_altitude_m": 3.0},
        "rates": {"setpoint_hz": 20, "control_hz": 20, "stale_command_s": 0.3},
        "mission": {"goal": {"north_m": 2.0, "east_m": 0.0}, "timeout_s": 30},
        "safety": FAST_SAFETY,
    }
    for key, value in overrides.items():
        data[key] = {**data.get(key, {}), **value} if isinstance(value, dict) else value
    return parse_profile(data, Path("test.yaml"))


def seeker(goal=(2.0, 0.0)) -> GoalSeeker:
    return GoalSeeker([goal], altitude_m=1.0, limits=SeekerLimits(1.0, 0.5, 0.5, 1.0))


class ScriptedNavigator:
    """Flies forward at `speed` and can raise, hang, or return NaN / inf after `after_s`."""

    def __init__(self, fault: str | None = None, after_s: float = 1.0, speed: float = 0.5):
        self.fault, self.after_s, self.speed = fault, after_s, speed
        self.started: float | None = None
        self.release = threading.Event()
        self.goal = (50.0, 0.0)

    def command(self, telemetry: Telemetry, now_s: float, frame: Any = None) -> VelocityCommand:
        self.started = now_s if self.started is None else self.started
        if self.fault and now_s - self.started >= self.after_s:
            if self.fault == "raise":
                raise RuntimeError("model exploded")
            if self.fault == "hang":
                self.release.wait(30.0)
            if self.fault == "nan":
                return VelocityCommand(math.nan, 0.0, 0.0, 0.0, now_s)
            if self.fault == "inf":
                return VelocityCommand(math.inf, 0.0, 0.0, 0.0, now_s)
            if self.fault == "future":
                return VelocityCommand(0.5, 0.0, 0.0, 0.0, now_s + 10.0)
        return VelocityCommand(self.speed, 0.0, 0.0, 0.0, now_s)

    def reached(self, position: PositionNed) -> bool:
        return False

    def distance_to_goal_m(self, position: PositionNed) -> float:
        return math.hypot(self.goal[0] - position.north_m, self.goal[1] - position.east_m)

    def info(self) -> NavigatorInfo:
        return NavigatorInfo(goal=self.goal)


def fly(profile_, navigator, during=None, timeout_s: float = 40.0, vehicle_class=VehicleDouble):
    """Fly the mission; `during(vehicle, runner)` runs as a task alongside (the fault)."""

    async def main():
        vehicle = vehicle_class(link_timeout_s=0.5)
        await vehicle.connect()
        runner = MissionRunner(profile_, vehicle, navigator)
        fault = asyncio.create_task(during(vehicle, runner)) if during else None
        try:
            result = await asyncio.wait_for(runner.run(), timeout_s)
        finally:
            if fault is not None:
                fault.cancel()
            await vehicle.close()
        return result, vehicle

    return asyncio.run(main())


async def when(predicate, timeout_s: float = 15.0, period_s: float = 0.01) -> float:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition never met")
        await asyncio.sleep(period_s)
    return asyncio.get_running_loop().time()


def timeline(result) -> list[tuple[str, str, str | None]]:
    return [(t["state"], t["action"], t["trigger"]) for t in result.failsafe["timeline"]]


def first_hover_after(vehicle: VehicleDouble, time_s: float) -> float:
    return next(t for t, c in vehicle.setpoints if t >= time_s and c.is_hover)


def test_reaches_the_goal_hovers_then_lands_and_reports_both_distances():
    result, vehicle = fly(profile(), seeker())
    assert result.outcome == "reached" and result.reached_goal
    assert result.arrival_distance_m <= 0.5
    assert math.isfinite(result.final_distance_m)
    assert not vehicle.armed and vehicle.mode == "LAND"
    assert timeline(result) == [
        ("HOLD", "HOVER", "arrived"),
        ("LANDING", "LAND", "arrived"),
        ("DONE", "NONE", "arrived"),
    ]
    assert result.failsafe["end"] == "landed" and result.setpoint_rate_hz > 15


def test_pilot_mode_change_during_takeoff_is_never_overridden():
    async def pilot(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "TAKEOFF")
        await asyncio.sleep(0.2)
        vehicle.pilot_switches_to("POSCTL")

    result, vehicle = fly(profile(), seeker(), during=pilot)
    assert result.outcome == "operator_took_over"
    assert [m for _, m in vehicle.mode_requests] == ["TAKEOFF"]  # no OFFBOARD, no LAND after
    assert vehicle.setpoints == [] and vehicle.mode == "POSCTL"


def test_pilot_mode_change_at_the_goal_is_never_overridden_into_land():
    async def pilot(vehicle: VehicleDouble, runner):
        await when(lambda: runner.supervisor.failsafe.trigger is not None)  # arrived: hovering
        vehicle.pilot_switches_to("POSCTL")
        return vehicle._now()

    result, vehicle = fly(profile(), seeker(), during=pilot)
    assert result.outcome == "operator_took_over"
    assert "LAND" not in [m for _, m in vehicle.mode_requests]
    assert vehicle.mode == "POSCTL" and vehicle.armed


def test_pilot_mode_change_during_landing_stops_every_command():
    async def pilot(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "LAND")
        await asyncio.sleep(0.2)
        vehicle.pilot_switches_to("POSCTL")

    result, vehicle = fly(profile(), seeker(), during=pilot)
    assert result.outcome == "operator_took_over" and vehicle.mode == "POSCTL"
    assert timeline(result)[-1][0] == "OPERATOR"


@pytest.mark.parametrize("fault", ["raise", "nan", "inf", "future"])
def test_a_broken_navigator_hovers_at_once_then_holds(fault):
    navigator = ScriptedNavigator(fault, after_s=0.8)
    result, vehicle = fly(profile(), navigator)
    assert result.outcome == "failsafe" and vehicle.mode == "HOLD"
    trigger = {"raise": "planner_error"}.get(fault, "planner_invalid")
    assert ("HOLD", "HOVER", trigger) in timeline(result)
    assert ("HOLD", "HOLD", trigger) == timeline(result)[-2]
    # Nothing not finite ever reached the vehicle, and no forward motion after the fault.
    values = [v for _, c in vehicle.setpoints for v in (c.forward_m_s, c.yaw_rate_rad_s)]
    assert all(math.isfinite(v) for v in values)
    fault_s = next(t["time_s"] for t in result.failsafe["timeline"] if t["trigger"] == trigger)
    assert all(c.is_hover for c in vehicle.setpoints_after(fault_s + 0.06))


def test_a_hung_navigator_is_abandoned_and_the_mission_still_ends():
    navigator = ScriptedNavigator("hang", after_s=0.8)
    try:
        result, vehicle = fly(profile(), navigator)
    finally:
        navigator.release.set()
    assert result.outcome == "failsafe" and vehicle.mode == "HOLD"
    triggers = {t for _, _, t in timeline(result)}
    assert "planner_hung" in triggers or "planner_stale" in triggers


def test_frozen_position_with_a_live_link_lands():
    async def freeze(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "OFFBOARD")
        await asyncio.sleep(0.5)
        vehicle.knobs.position_frozen = True

    result, vehicle = fly(profile(), ScriptedNavigator(), during=freeze)
    assert ("HOLD", "HOVER", "position") in timeline(result)
    assert result.failsafe["hand_over_mode"] == "land" and not vehicle.armed


def test_estimator_says_no_position_lands():
    async def bad_estimate(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "OFFBOARD")
        vehicle.knobs.estimator_ok = False

    result, _vehicle = fly(profile(), ScriptedNavigator(), during=bad_estimate)
    assert ("LANDING", "LAND", "estimator") in timeline(result)


def test_link_loss_hovers_then_sends_hold_blind_and_stops_streaming():
    async def cut(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "OFFBOARD")
        await asyncio.sleep(0.3)
        vehicle.knobs.link_up = False
        return None

    result, vehicle = fly(profile(), ScriptedNavigator(), during=cut)
    assert result.outcome == "link_lost"
    assert [m for _, m in vehicle.blind] == ["hold"] * 3
    last_blind = vehicle.blind[-1][0]
    # streaming stops with the last mode command: the autopilot's failsafe acts now
    assert vehicle.setpoints_after(last_blind) == []


def test_link_lost_and_restored_within_the_delay_resumes():
    async def blip(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "OFFBOARD")
        await asyncio.sleep(0.3)
        vehicle.knobs.link_up = False
        await asyncio.sleep(0.7)  # silent after 0.3 s, back well before the 1.5 s hover ends
        vehicle.knobs.link_up = True

    slow_hold = profile(safety={"link": {"action": "hold", "delay_s": 1.5}})
    result, _vehicle = fly(slow_hold, seeker(), during=blip)
    assert result.outcome == "reached"
    assert ("HOLD", "HOVER", "link") in timeline(result)
    assert ("NOMINAL", "NONE", None) in timeline(result)


def test_first_stop_hovers_then_lands_second_holds_at_once():
    async def one_stop(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "OFFBOARD")
        await asyncio.sleep(0.3)
        runner.request_stop()

    result, vehicle = fly(profile(), ScriptedNavigator(), during=one_stop)
    assert result.outcome == "stopped" and result.failsafe["hand_over_mode"] == "land"
    assert timeline(result)[:2] == [("HOLD", "HOVER", "stop"), ("LANDING", "LAND", "stop")]

    async def two_stops(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "OFFBOARD")
        await asyncio.sleep(0.3)
        runner.request_stop()
        await asyncio.sleep(0.1)
        runner.request_stop()

    result, vehicle = fly(profile(), ScriptedNavigator(), during=two_stops)
    assert result.outcome == "stopped" and vehicle.mode == "HOLD"
    assert "LAND" not in [m for _, m in vehicle.mode_requests]


def test_stop_before_take_off_never_arms():
    async def stop(vehicle: VehicleDouble, runner):
        runner.request_stop()

    result, vehicle = fly(profile(), seeker(), during=stop)
    assert result.outcome == "stopped" and vehicle.mode_requests == [] and not vehicle.armed


def test_low_battery_lands():
    async def drain(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "OFFBOARD")
        vehicle.knobs.battery_pct = 15.0

    result, vehicle = fly(profile(), ScriptedNavigator(), during=drain)
    assert ("LANDING", "LAND", "battery") in timeline(result) and not vehicle.armed


def test_mission_timeout_lands():
    result, vehicle = fly(profile(mission={"timeout_s": 3.0}), ScriptedNavigator(speed=0.2))
    assert result.outcome == "timeout" and not vehicle.armed


def test_an_exception_in_take_off_still_ends_in_a_known_state_with_a_report():
    async def stall(vehicle: VehicleDouble, runner):
        vehicle.knobs.takeoff_stalls = True

    result, vehicle = fly(profile(), seeker(), during=stall)
    assert result.outcome == "error" and "take-off never completed" in (result.error or "")
    # The error policy's hold, at once (no hovering in take-off); the take-off never left the
    # ground, so the hand-over disarms there rather than holding an armed vehicle.
    assert timeline(result)[0] == ("HOLD", "HOLD", "mission_error")
    assert not vehicle.armed and vehicle.max_height < 0.05
    assert result.failsafe["end"].startswith("not taken off"), result.failsafe["end"]


def test_vehicle_that_does_not_follow_the_command_trips_tracking():
    async def deaf(vehicle: VehicleDouble, runner):
        await when(lambda: vehicle.mode == "OFFBOARD")
        await asyncio.sleep(0.5)
        vehicle.knobs.forced_velocity = (0.0, 1.2, 0.0)  # drifting east at 1.2 m/s

    result, _vehicle = fly(profile(), ScriptedNavigator(speed=0.0), during=deaf)
    assert ("HOLD", "HOVER", "tracking") in timeline(result)


def test_a_navigator_steering_at_the_fence_is_held_inside_it():
    # A 3 m fence, reached about 3 s into the 8 s: time to spare on a busy machine (with the
    # 6 m default the fence came 5 s into 6, and a loaded machine once never got there).
    fence = {**FAST_SAFETY["geofence"], "radius_m": 3.0}
    result, vehicle = fly(
        profile(mission={"timeout_s": 8.0}, safety={"geofence": fence}),
        ScriptedNavigator(speed=1.0),
    )
    assert result.failsafe["closest_fence_margin_m"] > 0.0
    assert result.failsafe["counters"]["fence_cuts"] > 10
    assert math.hypot(vehicle.north, vehicle.east) < 3.0
    assert result.outcome == "timeout"


def test_the_navigator_holds_height_above_the_vehicles_home():
    """The navigator is given the vehicle's home (where it armed), so its altitude hold flies
    above the take-off point even where the autopilot's local origin is elsewhere (PX4)."""

    class RaisedHome(VehicleDouble):
        @property
        def home(self) -> PositionNed:
            return PositionNed(0.0, 0.0, -0.5)

    heights: list[float | None] = []

    class Recording(ScriptedNavigator):
        def command(self, telemetry: Telemetry, now_s: float, frame: Any = None):
            heights.append(telemetry.height_m)
            return super().command(telemetry, now_s, frame)

    navigator = Recording()
    navigator.goal = (0.6, 0.0)  # reached in about a second
    fly(profile(), navigator, vehicle_class=RaisedHome)
    assert heights and all(h is not None for h in heights)
    # The double flies at its take-off altitude (1.0 m above its local origin): 0.5 m above home.
    assert heights[-1] == pytest.approx(0.5, abs=0.15)
