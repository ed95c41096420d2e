"""A hand-over is final in every phase (issue 30, findings 1-3), on the in-process double.

The runner and the supervisor around the flight: a stop decided between arming and the take-off
command must never climb and must end disarmed; a RETURN decided during the climb must never
be undone by the companion's own OFFBOARD; the companion's own LAND during a climb is no
take-over. The same against the emulated and real autopilots over MAVLink is in
`test_handover_mavlink.py` and `test_real_sitl.py`.
"""

from __future__ import annotations

import asyncio

import pytest

from companion.errors import SafetyTrip
from companion.operator.control import OperatorCommand
from tests.support.vehicle_double import VehicleDouble
from tests.unit.companion.test_mission_runner import ScriptedNavigator, fly, profile, when


def _requests_after(vehicle, time_s: float) -> list[str]:
    return [mode for t, mode in vehicle.mode_requests if t >= time_s]


def test_a_stop_between_arming_and_take_off_never_climbs_and_disarms():
    stopped_at: list[float] = []

    async def stop_once_armed(vehicle, runner):
        await when(lambda: vehicle.armed, period_s=0.001)
        stopped_at.append(asyncio.get_running_loop().time())
        runner.request_stop()

    nav = ScriptedNavigator()
    result, vehicle = fly_with_knobs(profile(), nav, stop_once_armed, takeoff_param_s=0.3)
    assert stopped_at, "the vehicle never armed"
    assert "TAKEOFF" not in _requests_after(vehicle, stopped_at[0])
    assert "OFFBOARD" not in [mode for _, mode in vehicle.mode_requests]
    assert vehicle.max_height < 0.05 and not vehicle.armed
    assert vehicle.disarm_requests, "a stop on the ground disarms"
    assert result.outcome == "stopped"
    assert result.failsafe["end"].startswith("not taken off")
    assert nav.started is None  # the navigator never flew


def test_a_stop_during_a_slow_arm_is_not_undone_by_the_late_arm():
    """The arm's answer comes after the stop: the vehicle is disarmed again, and stays so."""

    async def stop_while_arming(vehicle, runner):
        await when(lambda: vehicle.arm_requests, period_s=0.001)
        runner.request_stop()

    result, vehicle = fly_with_knobs(
        profile(), ScriptedNavigator(), stop_while_arming, arm_delay_s=0.4
    )
    assert [mode for _, mode in vehicle.mode_requests] == []
    assert vehicle.max_height < 0.05 and not vehicle.armed
    assert result.outcome == "stopped"


def fly_with_knobs(profile_, navigator, during, **knobs):
    async def set_then(vehicle, runner):
        for name, value in knobs.items():
            setattr(vehicle.knobs, name, value)
        await during(vehicle, runner)

    # The knobs are set before the runner's first await reaches the vehicle (wait_ready).
    return fly(profile_, navigator, during=set_then, timeout_s=30)


@pytest.mark.parametrize("action", ["return", "land"])
def test_an_abort_during_the_climb_is_never_undone_by_offboard(action):
    aborted_at: list[float] = []

    async def abort_in_the_climb(vehicle, runner):
        await when(lambda: vehicle.mode == "TAKEOFF" and -vehicle.down > 0.5)
        aborted_at.append(asyncio.get_running_loop().time())
        reply = runner.operator.handle(OperatorCommand.ABORT, "test GCS")
        assert reply.accepted, reply

    stop = {"action": action, "delay_s": 0.5}
    result, vehicle = fly_with_knobs(
        profile(limits={"takeoff_altitude_m": 2.0}, safety={"stop": stop}),
        ScriptedNavigator(),
        abort_in_the_climb,
        return_alt_m=4.0,  # RTL climbs past the take-off altitude, as PX4's does
    )
    assert aborted_at
    assert "OFFBOARD" not in [mode for _, mode in vehicle.mode_requests]
    expected = "RETURN" if action == "return" else "LAND"
    assert _requests_after(vehicle, aborted_at[0]) == [expected]
    assert result.outcome == "aborted"
    assert result.failsafe["final_state"] != "OPERATOR"
    assert result.failsafe["end"] == "landed" and not vehicle.armed


def test_the_companions_own_land_during_the_climb_is_no_take_over():
    async def land_in_the_climb(vehicle, runner):
        await when(lambda: vehicle.mode == "TAKEOFF" and -vehicle.down > 0.4)
        assert runner.operator.handle(OperatorCommand.LAND, "test GCS").accepted

    result, vehicle = fly_with_knobs(
        profile(limits={"takeoff_altitude_m": 2.0}), ScriptedNavigator(), land_in_the_climb
    )
    assert result.outcome == "landed_on_command"
    assert result.failsafe["final_state"] == "DONE" and result.failsafe["end"] == "landed"
    assert "OFFBOARD" not in [mode for _, mode in vehicle.mode_requests]


def test_the_base_latch_refuses_arming_take_off_and_offboard_after_a_hand_over():
    async def main():
        vehicle = VehicleDouble()
        await vehicle.connect()
        try:
            vehicle.latch_hand_over("stop: test")
            for step in (vehicle.arm(), vehicle.takeoff(2.0), vehicle.start_velocity_control()):
                with pytest.raises(SafetyTrip, match="stop: test"):
                    await step
            assert vehicle.mode_requests == [] and not vehicle.armed
        finally:
            await vehicle.close()

    asyncio.run(main())
