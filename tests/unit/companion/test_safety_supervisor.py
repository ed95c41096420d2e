"""The safety supervisor by itself: `SafetySupervisor` on the in-process `VehicleDouble`, with
the `SupervisorConfig` a profile gives (`supervisor_config`), and no mission runner.

The test plays the runner's part (the phases, home, the navigator's commands, a stop, an
operator's event) and asserts what reached the vehicle: the setpoints and the mode requests
the double recorded, and the failsafe's state, timeline and the way the mission ended.
Thresholds are short: each test flies a second or two of real time on the event loop.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from companion.profile import parse_profile
from companion.safety.failsafe import Action, State, Trigger
from companion.safety.from_profile import supervisor_config
from companion.safety.supervisor import Phase, SafetySupervisor, SupervisorConfig
from companion.types import VelocityCommand
from tests.support.vehicle_double import VehicleDouble

pytestmark = pytest.mark.timeout(60)

SAFETY: dict[str, Any] = {
    "stop": {"action": "land", "delay_s": 0.3},
    "error": {"action": "hold", "delay_s": 0.3},
    "link": {"action": "hold", "delay_s": 0.5},
    "position": {"timeout_s": 0.3, "action": "land", "delay_s": 0.3},
    "planner": {"hang_after_s": 0.5, "action": "hold", "delay_s": 0.3},
    "geofence": {"radius_m": 4.0, "stopping_time_s": 0.5, "buffer_m": 0.2, "delay_s": 0.5},
    "goal_hover_s": 0.3,
}
LEAVE_S = 15.0  # the most one test's flight may take


def config(**safety: Any) -> SupervisorConfig:
    """The supervisor's config from a profile (the `safety` sections given replace SAFETY's)."""
    data: dict[str, Any] = {
        "name": "supervisor-test",
        "vehicle": {"type": "px4", "connection": "udpin:127.0.0.1:0", "heartbeat_timeout_s": 0.5},
        "limits": {
            "max_forward_m_s": 1.0,
            "max_lateral_m_s": 0.5,
            "max_vertical_m_s": 0.5,
            "takeoff_altitude_m": 1.0,
            "max_altitude_m": 3.0,
        },
        "rates": {"setpoint_hz": 20, "control_hz": 20, "stale_command_s": 0.3},
        "mission": {"goal": {"north_m": 2.0, "east_m": 0.0}, "timeout_s": 30},
        "safety": {**SAFETY, **safety},
    }
    return supervisor_config(parse_profile(data, Path("test.yaml")), uses_camera=False)


Body = Callable[[SafetySupervisor, VehicleDouble], Awaitable[None]]


def flying(
    cfg: SupervisorConfig, body: Body, vehicle: VehicleDouble | None = None
) -> tuple[VehicleDouble, SafetySupervisor]:
    """The vehicle armed at 1 m in the companion's mode and the supervisor streaming in
    MISSION, as the runner leaves them after the take-off; then `body`, then the supervisor
    closed (its stream stopped)."""

    async def main() -> tuple[VehicleDouble, SafetySupervisor]:
        double = vehicle or VehicleDouble(link_timeout_s=0.5)
        await double.connect()
        try:
            double.armed, double.down = True, -1.0
            await asyncio.sleep(0.05)  # telemetry: armed, in the air
            async with SafetySupervisor(double, cfg) as supervisor:
                supervisor.set_home(double.home)
                supervisor.enter_phase(Phase.TAKEOFF)
                supervisor.enter_phase(Phase.MISSION)
                await double.start_velocity_control()
                supervisor.navigation_started()
                await asyncio.wait_for(body(supervisor, double), LEAVE_S)
            return double, supervisor
        finally:
            await double.close()

    return asyncio.run(main())


async def navigate(
    supervisor: SafetySupervisor, command: Callable[[float], VelocityCommand], seconds: float
) -> None:
    """The navigator's part: a fresh command every 50 ms for `seconds`."""
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    while loop.time() < end and not supervisor.final.is_set():
        supervisor.planner_started()
        supervisor.planner_returned(command(time.monotonic()))
        await asyncio.sleep(0.05)


def forward(speed: float, right: float = 0.0, yaw_rate: float = 0.0):
    return lambda now: VelocityCommand(speed, right, 0.0, yaw_rate, now)


async def when(predicate: Callable[[], bool], timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition never met"
        await asyncio.sleep(0.001)


async def ended(supervisor: SafetySupervisor, timeout_s: float = 5.0) -> None:
    await asyncio.wait_for(supervisor.final.wait(), timeout_s)


def now() -> float:
    return asyncio.get_running_loop().time()  # the clock the double records with


def modes(vehicle: VehicleDouble) -> list[str]:
    return [mode for _, mode in vehicle.mode_requests]


def first_request(vehicle: VehicleDouble, mode: str) -> float:
    return next(t for t, m in vehicle.mode_requests if m == mode)


def timeline(supervisor: SafetySupervisor) -> list[tuple[str, str, str | None]]:
    return [(t["state"], t["action"], t["trigger"]) for t in supervisor.report().timeline]


def test_the_config_built_from_a_profile_carries_its_policies_and_thresholds():
    cfg = config()
    policies = cfg.policies
    assert (policies[Trigger.STOP].action, policies[Trigger.STOP].delay_s) == (Action.LAND, 0.3)
    assert policies[Trigger.STOP_NOW].action is Action.HOLD
    assert policies[Trigger.STOP_NOW].delay_s == 0.0
    assert policies[Trigger.ABORT].action is Action.LAND  # an abort ends as a stop does
    assert policies[Trigger.PLANNER_STALE].action is Action.HOLD
    assert cfg.thresholds.planner_stale_s == 0.3 and cfg.thresholds.link_timeout_s == 0.5
    assert cfg.fence.enabled and cfg.fence_stopping_time_s == 0.5
    assert cfg.limits.max_forward_m_s == 1.0 and cfg.rate_hz == 20


def test_a_navigator_command_reaches_the_vehicle_through_the_limits():
    async def body(supervisor: SafetySupervisor, vehicle: VehicleDouble) -> None:
        t0 = now()
        await navigate(supervisor, forward(3.0, right=-2.0, yaw_rate=0.1), 0.5)
        sent = vehicle.setpoints_after(t0)
        moving = [c for c in sent if not c.is_hover]
        assert len(moving) >= 5, sent
        for c in moving:  # clipped axis by axis to the profile's limits; the yaw rate kept
            assert (c.forward_m_s, c.right_m_s, c.down_m_s) == pytest.approx((1.0, -0.5, 0.0))
            assert c.yaw_rate_rad_s == pytest.approx(0.1)
        assert supervisor.counters.limited_ticks >= len(moving)
        assert supervisor.last_sent == moving[-1]
        assert supervisor.failsafe.state is State.NOMINAL and not supervisor.is_ending

    vehicle, supervisor = flying(config(), body)
    assert modes(vehicle) == ["OFFBOARD"] and vehicle.north > 0.2  # it flew, nothing handed over
    assert timeline(supervisor) == []


def test_a_stale_planner_hovers_then_hands_over_to_hold():
    async def body(supervisor: SafetySupervisor, vehicle: VehicleDouble) -> None:
        await navigate(supervisor, forward(0.5), 0.4)
        silent = now()  # the navigator stops answering
        await ended(supervisor)
        hovering = next(t for t, c in vehicle.setpoints if t >= silent and c.is_hover)
        assert hovering - silent <= 0.3 + 0.2  # stale after 0.3 s: hover from the next tick
        assert all(c.is_hover for c in vehicle.setpoints_after(hovering))
        held = first_request(vehicle, "HOLD")
        assert 0.3 - 0.06 <= held - hovering <= 0.3 + 0.4  # the planner policy's delay
        assert vehicle.setpoints[-1][0] <= held + 0.15  # no setpoint once the hold is shown
        count = len(vehicle.setpoints)
        await asyncio.sleep(0.2)
        assert len(vehicle.setpoints) == count

    vehicle, supervisor = flying(config(), body)
    assert modes(vehicle) == ["OFFBOARD", "HOLD"] and vehicle.mode == "HOLD" and vehicle.armed
    # "in <mode>": the mode the vehicle shows when the request returns
    assert supervisor.end == "in HOLD" and supervisor.ended_in_known_state
    assert timeline(supervisor)[:2] == [
        ("HOLD", "HOVER", "planner_stale"),
        ("HOLD", "HOLD", "planner_stale"),
    ]
    assert timeline(supervisor)[-1][0] == "DONE"
    report = supervisor.report()
    assert (report.deciding_trigger, report.hand_over_mode) == ("planner_stale", "hold")


def test_the_fence_cuts_a_command_that_would_fly_out():
    async def body(supervisor: SafetySupervisor, vehicle: VehicleDouble) -> None:
        vehicle.north = 3.2  # 0.8 m inside the 4 m fence; the navigator flies out at 1 m/s
        await asyncio.sleep(0.05)
        t0 = now()
        await navigate(supervisor, forward(1.0), 0.5)
        sent = vehicle.setpoints_after(t0)
        assert len(sent) >= 5
        assert max(c.forward_m_s for c in sent) <= 1e-9  # cut to hover (or pushed back in)
        assert supervisor.counters.fence_cuts >= 5
        assert 0.0 < supervisor.fence_margin_m <= 0.8 + 1e-6
        assert supervisor.failsafe.state is State.NOMINAL  # inside: a cut, not a trigger

    vehicle, supervisor = flying(config(), body)
    assert vehicle.north <= 3.2 + 0.05  # it never flew on towards the fence
    margin = supervisor.report().closest_fence_margin_m
    assert margin is not None and 0.0 < margin <= 0.8


def test_an_operators_abort_is_decided_at_once_and_answered_with_the_state_after_it():
    # A slow stream (2 Hz): a setpoint within 0.1 s of the abort is decide_now's, not (but one
    # time in five) a scheduled tick's.
    cfg = dataclasses.replace(config(), rate_hz=2.0)

    async def body(supervisor: SafetySupervisor, vehicle: VehicleDouble) -> None:
        await navigate(supervisor, forward(0.5), 0.6)
        assert supervisor.failsafe.state is State.NOMINAL
        before, t0 = len(vehicle.setpoints), now()
        after = supervisor.post_event(Trigger.ABORT, "operator: abort")
        # Answered with the state after the abort's transition (no await in between).
        assert after is not None and after.state is State.HOLD and after.is_ending
        assert Trigger.ABORT in after.posted and not after.is_over
        assert supervisor.failsafe.state is State.HOLD and supervisor.is_ending
        assert supervisor.last_sent is not None and supervisor.last_sent.is_hover
        await when(lambda: len(vehicle.setpoints) > before)
        sent_at, first = vehicle.setpoints[before]
        assert first.is_hover and sent_at - t0 < 0.1  # sent between two ticks
        assert supervisor.post_event(Trigger.ABORT, "again") is None  # posted once
        await ended(supervisor)

    vehicle, supervisor = flying(cfg, body)
    assert modes(vehicle) == ["OFFBOARD", "LAND"] and not vehicle.armed
    assert supervisor.end == "landed"
    assert timeline(supervisor)[:2] == [("HOLD", "HOVER", "abort"), ("LANDING", "LAND", "abort")]


def test_a_second_stop_request_holds_at_once():
    cfg = config(stop={"action": "land", "delay_s": 2.0})

    async def body(supervisor: SafetySupervisor, vehicle: VehicleDouble) -> None:
        await navigate(supervisor, forward(0.5), 0.3)
        t1 = now()
        assert supervisor.request_stop() == 1
        await asyncio.sleep(0.2)  # the first: hover, its land after 2 s
        assert supervisor.failsafe.state is State.HOLD and modes(vehicle) == ["OFFBOARD"]
        assert all(c.is_hover for c in vehicle.setpoints_after(t1 + 0.06))
        t2 = now()
        assert supervisor.request_stop() == 2
        await ended(supervisor)
        assert first_request(vehicle, "HOLD") - t2 < 0.5  # at once, not after the stop's 2 s

    vehicle, supervisor = flying(cfg, body)
    assert modes(vehicle) == ["OFFBOARD", "HOLD"] and vehicle.armed  # held, not landed
    assert ("HOLD", "HOLD", "stop_now") in timeline(supervisor)
    assert supervisor.end == "in HOLD" and supervisor.report().deciding_trigger == "stop_now"


def test_a_refused_hand_over_mode_is_retried_then_the_stream_stops():
    vehicle = VehicleDouble(link_timeout_s=0.5)
    vehicle.knobs.refuse_modes = frozenset({"HOLD"})
    cfg = dataclasses.replace(
        config(stop={"action": "land", "delay_s": 5.0}), handover_timeout_s=1.2
    )

    async def body(supervisor: SafetySupervisor, double: VehicleDouble) -> None:
        await navigate(supervisor, forward(0.5), 0.2)
        supervisor.request_stop()
        supervisor.request_stop()  # hold now: the double refuses HOLD
        await ended(supervisor)
        stopped, count = now(), len(double.setpoints)
        await asyncio.sleep(0.3)
        assert len(double.setpoints) == count, "a setpoint after the stream stopped"
        assert double.setpoints[-1][0] <= stopped

    vehicle, supervisor = flying(cfg, body, vehicle)
    holds = [t for t, m in vehicle.mode_requests if m == "HOLD"]
    assert len(holds) >= 3  # asked again every 0.5 s until the hand-over's 1.2 s ran out
    assert 1.2 <= holds[-1] - holds[0] <= 1.2 + 1.0
    assert all(c.is_hover for t, c in vehicle.setpoints if t >= holds[0])  # hovering meanwhile
    assert "refused" in supervisor.end and supervisor.end.endswith("stopped streaming")
    assert "LAND" not in modes(vehicle)
