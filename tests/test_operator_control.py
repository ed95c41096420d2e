"""Operator commands and the pilot's sticks on the in-process runner: what each does, when.

The rules live in `OperatorControl`, whatever the channel; these tests fly the real runner,
supervisor and setpoint stream on the vehicle double and ask through that one door. The
channels themselves (MAVLink, MQTT) fly in other processes in `test_operator_mavlink.py` and
`test_operator_mqtt.py`.
"""

from __future__ import annotations

import asyncio

from companion.operator.control import OperatorCommand, Outcome
from companion.operator.rc import StickWatcher
from tests.test_mission_runner import ScriptedNavigator, first_hover_after, fly, profile, when

P, R, A, L, S = (
    OperatorCommand.PAUSE,
    OperatorCommand.RESUME,
    OperatorCommand.ABORT,
    OperatorCommand.LAND,
    OperatorCommand.STATUS,
)


def test_pause_hovers_resume_flies_abort_lands_and_every_answer_has_a_reason():
    replies = {}

    async def operator(vehicle, runner):
        control = runner.operator
        replies["preflight pause"] = control.handle(P, "test")
        await when(lambda: runner.supervisor.navigating)
        await asyncio.sleep(0.5)
        replies["resume unpaused"] = control.handle(R, "test")
        replies["pause"] = control.handle(P, "test")
        replies["pause_s"] = asyncio.get_running_loop().time()
        await asyncio.sleep(1.0)
        replies["pause again"] = control.handle(P, "test")
        replies["state"] = control.status()["state"]
        replies["resume"] = control.handle(R, "test")
        replies["resume_s"] = asyncio.get_running_loop().time()
        await asyncio.sleep(0.5)
        replies["abort"] = control.handle(A, "test")
        replies["abort again"] = control.handle(A, "test")
        replies["pause while ending"] = control.handle(P, "test")
        replies["control"] = control

    result, vehicle = fly(profile(), ScriptedNavigator(), during=operator)
    replies["after"] = replies["control"].handle(R, "test")  # the mission is over
    replies["status"] = replies["control"].handle(S, "test")
    outcomes = {k: v.outcome for k, v in replies.items() if hasattr(v, "outcome")}
    assert outcomes == {
        "preflight pause": Outcome.REJECTED,
        "resume unpaused": Outcome.REJECTED,
        "pause": Outcome.ACCEPTED,
        "pause again": Outcome.ACCEPTED,
        "resume": Outcome.ACCEPTED,
        "abort": Outcome.IN_PROGRESS,
        "abort again": Outcome.IN_PROGRESS,
        "pause while ending": Outcome.REJECTED,
        "after": Outcome.REJECTED,
        "status": Outcome.ACCEPTED,
    }
    assert "not airborne" in replies["preflight pause"].reason
    assert "not paused" in replies["resume unpaused"].reason
    assert replies["pause again"].reason == "already paused"
    assert replies["state"] == "PAUSED"
    assert "over" in replies["after"].reason
    assert result.outcome == "aborted" and vehicle.mode == "LAND"
    hover = first_hover_after(vehicle, replies["pause_s"])
    assert hover - replies["pause_s"] <= 0.1  # the next tick, at 20 Hz
    during_pause = [c for t, c in vehicle.setpoints if hover <= t < replies["resume_s"]]
    assert during_pause and all(c.is_hover for c in during_pause)
    moving = [t for t, c in vehicle.setpoints if t >= replies["resume_s"] and not c.is_hover]
    assert moving and moving[0] - replies["resume_s"] <= 0.1
    states = [t["state"] for t in result.failsafe["timeline"]]
    assert states[:2] == ["PAUSED", "NOMINAL"] and "LANDING" in states
    assert result.operator["pause:accepted"] == 2 and result.operator["abort:in_progress"] == 2


def test_land_now_hands_straight_to_the_autopilots_land():
    async def operator(vehicle, runner):
        await when(lambda: runner.supervisor.navigating)
        await asyncio.sleep(0.3)
        assert runner.operator.handle(L, "test").outcome is Outcome.IN_PROGRESS

    result, vehicle = fly(profile(), ScriptedNavigator(), during=operator)
    assert result.outcome == "landed_on_command" and vehicle.mode == "LAND"
    assert result.failsafe["timeline"][0]["action"] == "LAND"  # no hover first


def test_a_pause_nobody_ends_hands_over_to_the_autopilots_hold():
    async def operator(vehicle, runner):
        await when(lambda: runner.supervisor.navigating)
        runner.operator.handle(P, "test")

    result, vehicle = fly(
        profile(operator={"pause_timeout_s": 1.0}), ScriptedNavigator(), during=operator
    )
    assert result.outcome == "paused_too_long" and vehicle.mode == "HOLD"
    assert [t["state"] for t in result.failsafe["timeline"]][:2] == ["PAUSED", "HOLD"]


def test_stick_watcher_measures_from_rest_once_per_deflection():
    watcher = StickWatcher(channels=[1, 2, 3, 4], threshold_us=150)
    assert watcher.update([1500, 1500, 1000, 1500]) is None  # the rest position
    assert watcher.update([1600, 1500, 1100, 1500]) is None  # under the threshold
    moved = watcher.update([1500, 1700, 1000, 1500])
    assert moved == "ch2 1700 us (rest 1500)"
    assert watcher.update([1500, 1720, 1000, 1500]) is None  # the same deflection
    assert watcher.update([1500, 1500, 1000, 1500]) is None
    assert watcher.update([1500, 1500, 1400, 1500]) is not None  # a new one
    assert StickWatcher([5], 100).update([1500] * 4) is None  # a channel not there: no rest


def _sticks(vehicle, channels):
    vehicle._hub.update(rc_channels_us=tuple(channels), rc_time_s=vehicle.telemetry.time_s + 1e-6)


def test_the_pilots_sticks_pause_or_take_over_as_the_profile_says():
    async def pilot(vehicle, runner):
        await when(lambda: runner.supervisor.navigating)
        for _ in range(5):
            _sticks(vehicle, [1500, 1500, 1000, 1500])
            await asyncio.sleep(0.05)
        for _ in range(5):
            _sticks(vehicle, [1500, 1800, 1000, 1500])
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.3)
        pilot.state = runner.operator.status()["state"]
        runner.operator.handle(A, "test")

    result, _ = fly(profile(operator={"rc": {"enabled": True}}), ScriptedNavigator(), pilot)
    assert pilot.state == "PAUSED" and result.outcome == "aborted"
    assert "RC sticks (ch2 1800 us" in result.failsafe["timeline"][0]["reason"]

    async def pilot_takes(vehicle, runner):
        await when(lambda: runner.supervisor.navigating)
        for channels in ([1500, 1500, 1000, 1500], [1500, 1500, 1500, 1500]):
            for _ in range(5):
                _sticks(vehicle, channels)
                await asyncio.sleep(0.05)

    rc = {"rc": {"enabled": True, "action": "takeover"}}
    result, vehicle = fly(profile(operator=rc), ScriptedNavigator(), pilot_takes)
    assert result.outcome == "operator_took_over" and vehicle.mode == "HOLD"
    assert result.failsafe["timeline"][0]["trigger"] == "rc_takeover"
