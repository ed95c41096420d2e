"""Randomized flights, in lockstep, of a navigator that steers at the fence.

The supervisor's own command filter (`filter_command`: limits, altitude band, predictive fence)
flies the kinematic multirotor of the simulator (a first-order velocity lag with acceleration
limits, what an autopilot's velocity loop looks like from outside: it brakes at 4 m/s2
horizontally, 3 m/s2 vertically), with one control tick of latency each way. Fences are random
cylinders, sometimes with a polygon inside, and random ceilings; the navigator flies at full
speed on random headings and climbs. The slow trial flies the defaults; the speed trials fly
3, 6 and 10 m/s (10: the most `limits.max_forward_m_s` may be) in the smallest fences profile
validation accepts, with random reaction times, buffers and braking (never more than the
airframe brakes). The real-time version of the same trial, through processes and sockets, is
`bench/bench_geofence.py` (and two flights of it in `test_fault_injection.py`).
"""

from __future__ import annotations

import logging
import math
import random
import statistics
from pathlib import Path
from typing import Any

import pytest

from companion.errors import ConfigError
from companion.profile import parse_profile
from companion.safety.command_filter import SupervisorConfig, filter_command
from companion.safety.from_profile import supervisor_config
from companion.safety.geofence import MAX_PUSH_M_S, Geofence, cut_to_fence
from companion.types import Attitude, PositionNed, Telemetry, VelocityCommand, VelocityNed
from sitl.dynamics import Multirotor, MultirotorLimits

CONTROL_HZ, PHYSICS_HZ, FLIGHT_S = 20, 100, 30.0
SPEED_TRIAL_S = 16.0
SPEEDS_M_S = (3.0, 6.0, 10.0)
FLIGHTS = 50
AIRFRAME_BRAKE_M_S2 = MultirotorLimits().max_horizontal_accel_m_s2  # 4: what the vehicle does


def profile_for(seed: int, limits: dict[str, Any], fence: dict[str, Any]):
    return parse_profile(
        {
            "name": f"fence-trial-{seed}",
            "vehicle": {"type": "px4", "connection": "udpin:127.0.0.1:0"},
            "limits": {"takeoff_altitude_m": 1.0, **limits},
            "safety": {"geofence": fence},
        },
        Path(f"trial-{seed}.yaml"),
    )


def fence_of(fence_yaml: dict[str, Any]) -> Geofence:
    return Geofence(
        radius_m=fence_yaml["radius_m"],
        polygon_ne=tuple((p["north_m"], p["east_m"]) for p in fence_yaml.get("polygon", [])),
        ceiling_m=fence_yaml.get("ceiling_m"),
    )


def random_polygon(rng: random.Random, radius: float, inner: float) -> list[dict[str, float]]:
    count = rng.randint(4, 7)
    step = 2 * math.pi / count  # spread round home (home inside), jittered
    angles = [k * step + rng.uniform(-0.3, 0.3) * step for k in range(count)]
    return [
        {"north_m": r * math.cos(a), "east_m": r * math.sin(a)}
        for a, r in ((a, rng.uniform(inner, radius)) for a in angles)
    ]


def fly(
    config: SupervisorConfig,
    fence: Geofence,
    rng: random.Random,
    *,
    speed: float,
    climbs: tuple[float, ...] = (0.0, 0.0, -0.5, 0.3),
    flight_s: float = FLIGHT_S,
    airframe: MultirotorLimits | None = None,
    straight: bool = False,
    drift_m_s: float = 0.0,
    sigma_m_s: float = 0.0,
) -> tuple[float, int]:
    """(closest approach to the fence in metres over the flight, commands cut).

    `straight`: due north at full speed, level, the whole flight (the issue's reproduction).
    `drift_m_s`: the position the supervisor sees drifts off the truth at this speed, in a
    random direction (a dead-reckoned Tello); `sigma_m_s` is how fast its stated 1-sigma
    uncertainty grows."""
    drift_heading = rng.uniform(-math.pi, math.pi)
    assert fence.margin_m(0.0, 0.0, 1.0) > 0.0  # every trial starts inside its fence
    yaw0 = 0.0 if straight else rng.uniform(-math.pi, math.pi)
    vehicle = Multirotor(airframe, position_ned=(0.0, 0.0, -1.0), yaw_rad=yaw0)
    vehicle.state.on_ground = False
    home = PositionNed(0.0, 0.0, 0.0)
    heading, climb, next_turn = yaw0, 0.0, 0.0 if not straight else math.inf
    pending = VelocityCommand.hover(0.0)  # one tick of latency to the autopilot
    closest, cuts = math.inf, 0
    steps = PHYSICS_HZ // CONTROL_HZ
    for tick in range(int(flight_s * CONTROL_HZ)):
        now = tick / CONTROL_HZ
        st = vehicle.state
        n, e, d = (float(v) for v in st.position_ned)
        closest = min(closest, fence.margin_m(n, e, -d))
        drift = drift_m_s * now
        seen_n, seen_e = n + drift * math.cos(drift_heading), e + drift * math.sin(drift_heading)
        telemetry = Telemetry(
            time_s=now,
            position_ned=PositionNed(seen_n, seen_e, d),
            position_uncertainty_m=sigma_m_s * now,
            velocity_ned=VelocityNed(*(float(v) for v in st.velocity_ned)),
            position_time_s=now,
            attitude=Attitude(0.0, 0.0, float(st.yaw_rad), float(st.yaw_rate_rad_s)),
            autopilot_connected=True,
        )
        if now >= next_turn:
            heading = rng.uniform(-math.pi, math.pi)
            climb = rng.choice(climbs)
            next_turn = now + rng.uniform(1.5, 4.0)
        error = math.remainder(heading - float(st.yaw_rad), 2 * math.pi)
        wanted = VelocityCommand(speed, 0.0, climb, max(-0.6, min(0.6, 2 * error)), now)
        result = filter_command(wanted, telemetry, home, config)
        cuts += result.fence_cut
        vehicle.set_velocity_target_body(
            pending.forward_m_s, pending.right_m_s, pending.down_m_s, pending.yaw_rate_rad_s
        )
        pending = result.command
        for _ in range(steps):
            vehicle.step(1.0 / PHYSICS_HZ)
    return closest, cuts


def fly_slow(seed: int, drift_m_s: float = 0.0, sigma_m_s: float = 0.0) -> tuple[float, int]:
    """The defaults' trial: 0.5-2 m/s in 3-8 m fences, reaction 1 s, buffer 0.3 m."""
    rng = random.Random(seed)
    radius = rng.uniform(3.0, 8.0)
    polygon = random_polygon(rng, radius, 2.5) if rng.random() < 0.4 else []
    fence_yaml = {"radius_m": radius, "polygon": polygon, "ceiling_m": rng.uniform(2.0, 4.0)}
    speed = rng.uniform(0.5, 2.0)
    fence_yaml |= {"stopping_time_s": 1.0, "buffer_m": 0.3}
    # The speed the fence allows (validation refuses more): a smaller fence, a slower flight.
    speed = min(speed, 0.95 * fastest_in(radius, fence_yaml))
    limits = {"max_forward_m_s": speed, "max_vertical_m_s": 0.5, "max_altitude_m": 5.0}
    config = supervisor_config(profile_for(seed, limits, fence_yaml), uses_camera=False)
    return fly(config, fence_of(fence_yaml), rng, speed=speed, drift_m_s=drift_m_s,
               sigma_m_s=sigma_m_s)  # fmt: skip


def fastest_in(radius: float, fence_yaml: dict[str, Any]) -> float:
    """The fastest horizontal speed the validation lets this fence hold (20 Hz setpoints)."""
    from companion.safety.geofence import DEFAULT_BRAKE_M_S2, fastest_stoppable_m_s

    return fastest_stoppable_m_s(
        radius - fence_yaml.get("buffer_m", 0.3),
        reaction_s=fence_yaml.get("stopping_time_s", 1.0),
        latency_s=1.0 / CONTROL_HZ,
        brake_m_s2=fence_yaml.get("brake_m_s2", DEFAULT_BRAKE_M_S2),
    )


def smallest_radius(speed: float, fence_yaml: dict[str, Any]) -> float:
    """The smallest cylinder that validation accepts for `speed` (found by bisection on the
    validation's own rule, so the trial sits on the boundary the profile check draws)."""
    low, high = 0.01, 500.0
    for _ in range(60):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if fastest_in(mid, fence_yaml) <= speed else (low, mid)
    return high


def fly_fast(seed: int, speed: float) -> tuple[float, int]:
    """One speed trial: a random profile as aggressive as validation allows at `speed`."""
    rng = random.Random(seed * 1000 + int(speed * 10))
    fence_yaml: dict[str, Any] = {
        "stopping_time_s": rng.uniform(0.2, 1.0),
        "buffer_m": rng.choice([0.0, rng.uniform(0.0, 0.5)]),
        # Never more than the airframe brakes (4 m/s2 horizontally, 3 vertically).
        "brake_m_s2": rng.uniform(2.0, 3.0),
        "ceiling_m": rng.uniform(3.0, 6.0),
    }
    radius = smallest_radius(speed, fence_yaml) * rng.uniform(1.001, 1.3)
    fence_yaml["radius_m"] = radius
    if rng.random() < 0.3:
        fence_yaml["polygon"] = random_polygon(rng, radius, 0.5 * radius)
    limits = {"max_forward_m_s": speed, "max_lateral_m_s": 0.0, "max_vertical_m_s": 1.0,
              "max_altitude_m": 8.0}  # fmt: skip
    config = supervisor_config(profile_for(seed, limits, fence_yaml), uses_camera=False)
    airframe = MultirotorLimits(max_horizontal_speed_m_s=speed + 1.0)
    return fly(config, fence_of(fence_yaml), rng, speed=speed, climbs=(0.0, 0.0, -1.0, 0.6),
               flight_s=SPEED_TRIAL_S, airframe=airframe)  # fmt: skip


def test_fifty_randomized_flights_at_the_fence_never_breach_it():
    results = [fly_slow(seed) for seed in range(FLIGHTS)]
    closest = [c for c, _ in results]
    assert min(closest) > 0.0, sorted(closest)[:5]  # 0 breaches
    assert all(cuts > 0 for _, cuts in results)  # every flight pushed at the fence
    # Close to it, not far from it: the cut is not so cautious that nothing gets near.
    assert statistics.median(closest) < 1.0


@pytest.mark.parametrize("speed", SPEEDS_M_S)
def test_fifty_flights_at_the_highest_speeds_a_profile_may_set_never_breach(speed):
    """Each flight: `speed` in a cylinder 0-30 % over the smallest that validation accepts,
    reaction 0.2-1 s, buffer 0-0.5 m, braking 2-3 m/s2 assumed (the airframe does 4)."""
    results = [fly_fast(seed, speed) for seed in range(FLIGHTS)]
    closest = [c for c, _ in results]
    assert min(closest) > 0.0, sorted(closest)[:5]  # 0 breaches
    assert all(cuts > 0 for _, cuts in results)  # the fence did the stopping
    # Not so cautious that nothing gets near (the nearest boundary: mostly the ceiling;
    # horizontally a fast vehicle is kept further out, docs/safety.md "Fence sizing").
    assert statistics.median(closest) < 0.5 * speed


def straight_at(profile_data: dict[str, Any], *, speed: float, flight_s: float = 15.0) -> float:
    profile = parse_profile(profile_data, Path("straight.yaml"))
    config = supervisor_config(profile, uses_camera=False)
    airframe = MultirotorLimits(max_horizontal_speed_m_s=speed + 2.0)
    fence = Geofence(radius_m=profile.safety.geofence.radius_m, ceiling_m=4.0)
    closest, _ = fly(config, fence, random.Random(0), speed=speed, flight_s=flight_s,
                     airframe=airframe, straight=True)  # fmt: skip
    return closest


def straight_profile(speed: float, radius: float, **fence: float) -> dict[str, Any]:
    return {
        "name": "straight",
        "vehicle": {"type": "px4", "connection": "udpin:127.0.0.1:0"},
        "limits": {"max_forward_m_s": speed, "takeoff_altitude_m": 1.0, "max_altitude_m": 3.0},
        "safety": {"geofence": {"radius_m": radius, "ceiling_m": 4.0, **fence}},
    }


def test_six_m_s_with_a_short_reaction_and_no_buffer_stops_inside_a_20_m_fence():
    """Issue 30, finding 4: this profile validated and flew 3.6 m through the fence (the cut
    looked 6 x 0.2 = 1.2 m ahead and assumed an instant stop)."""
    data = straight_profile(6.0, 20.0, stopping_time_s=0.2, buffer_m=0.0)
    closest = straight_at(data, speed=6.0)
    assert closest > 0.0, f"breached by {-closest:.2f} m"


def test_ten_m_s_with_the_defaults_is_refused_in_a_20_m_fence_and_flies_inside_a_wide_one():
    """Issue 30, finding 4: 10 m/s with the default reaction (1 s) validated in a 20 m fence
    and breached it by 0.25 m. Stopping from 10 m/s takes 10 x (1 + 0.05) m + 10^2 / (2 x 2.5) m
    + 0.3 m = 30.8 m: refused, naming the fields; in 32 m it flies and stops inside."""
    with pytest.raises(ConfigError) as info:
        parse_profile(straight_profile(10.0, 20.0), Path("fast.yaml"))
    message = str(info.value)
    for name in ("fast.yaml", "safety.geofence.radius_m", "limits.max_forward_m_s",
                 "stopping_time_s", "brake_m_s2", "30.8"):  # fmt: skip
        assert name in message, message
    assert straight_at(straight_profile(10.0, 32.0), speed=10.0) > 0.0


def test_the_autopilots_limits_cap_the_axes_and_the_braking(caplog):
    """What the autopilot says at connect (PX4 MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_* /
    MPC_ACC_HOR) caps the profile's limits and the fence's braking, each with a warning that
    names both values; unknown values (None) cap nothing."""
    from companion.vehicle.base import AutopilotLimits

    data = straight_profile(3.0, 30.0)
    data["limits"] |= {"max_lateral_m_s": 2.0, "max_vertical_m_s": 2.0}
    profile = parse_profile(data, Path("caps.yaml"))
    plain = supervisor_config(profile, uses_camera=False)
    assert plain.limits.max_forward_m_s == 3.0 and plain.fence_brake_m_s2 == 2.5
    unknown = supervisor_config(profile, uses_camera=False, autopilot=AutopilotLimits())
    assert unknown.limits == plain.limits and unknown.fence_brake_m_s2 == 2.5
    px4 = AutopilotLimits(
        horizontal_speed_m_s=2.5,
        up_speed_m_s=1.5,
        down_speed_m_s=1.0,
        horizontal_accel_m_s2=1.8,
        source=("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR"),
    )
    with caplog.at_level(logging.WARNING, logger="companion.safety.from_profile"):
        capped = supervisor_config(profile, uses_camera=False, autopilot=px4)
    lim = capped.limits
    assert (lim.max_forward_m_s, lim.max_lateral_m_s, lim.max_vertical_m_s) == (2.5, 2.0, 1.0)
    assert capped.fence_brake_m_s2 == 1.8
    text = caplog.text
    assert "limits.max_forward_m_s 3.00" in text and "2.50 m/s" in text
    assert "limits.max_vertical_m_s 2.00" in text and "1.50 m/s" in text  # up, then down
    assert "limits.max_vertical_m_s 1.50" in text and "1.00 m/s" in text
    assert "brake_m_s2 2.50" in text and "1.80 m/s2" in text and "MPC_ACC_HOR" in text
    assert "max_lateral_m_s" not in text  # 2.0 is under 2.5: nothing to cap
    # An autopilot that accelerates harder than the profile assumes changes nothing.
    hard = AutopilotLimits(horizontal_accel_m_s2=6.0, source=("MPC_ACC_HOR",))
    assert supervisor_config(profile, uses_camera=False, autopilot=hard).fence_brake_m_s2 == 2.5


def test_the_cut_looks_as_far_as_the_vehicle_needs_to_stop():
    """A straight approach at 6 m/s, 20 Hz: reaction 0.2 s + one setpoint (0.05 s) at 6 m/s is
    1.5 m, braking at 2.5 m/s2 is 7.2 m: with the fence 8.8 m ahead the command stands, at
    8.6 m it is cut; the measured speed counts when it is above the command's."""
    fence = Geofence(radius_m=20.0)

    def cut(north: float, forward: float, measured: float = 0.0) -> bool:
        command = VelocityCommand(forward, 0.0, 0.0, 0.0, 0.0)
        _, reasons = cut_to_fence(command, fence, north_m=north, east_m=0.0, altitude_m=1.0,
                                  yaw_rad=0.0, stopping_time_s=0.2, buffer_m=0.0,
                                  brake_m_s2=2.5, latency_s=0.05,
                                  speed_m_s=measured)  # fmt: skip
        return any("fence ahead" in r for r in reasons)

    assert not cut(20.0 - 8.8, 6.0)
    assert cut(20.0 - 8.6, 6.0)
    assert not cut(20.0 - 8.6, 1.0)  # slower: 0.25 + 0.2 m
    assert cut(20.0 - 8.6, 1.0, measured=6.0)  # ... but still flying 6 m/s
    assert not cut(20.0 - 8.6, -6.0, measured=6.0)  # inwards is always allowed


def test_a_drifting_dead_reckoned_position_stays_inside_when_its_uncertainty_is_stated():
    """The Tello's case: the position drifts 5 cm/s off the truth. Stated as an uncertainty
    growing 3 cm/s (1-sigma; the fence shrinks by 2 sigma) no flight breaches; the same drift
    unstated breaches (what the inflation is for)."""
    stated = [fly_slow(seed, drift_m_s=0.05, sigma_m_s=0.03)[0] for seed in range(25)]
    unstated = [fly_slow(seed, drift_m_s=0.05)[0] for seed in range(25)]
    assert min(stated) > 0.0, sorted(stated)[:5]
    assert min(unstated) < 0.0


def test_inside_the_buffer_the_outward_part_goes_and_an_inward_push_comes_back():
    """Zero velocity is no position hold: at the buffer a command loses what runs at the fence
    and gains a push inwards (the real PX4 once drifted 0.4 m past a fence on zero velocity)."""
    fence = Geofence(radius_m=3.0, polygon_ne=((-2.0, -5.0), (2.0, -5.0), (2.0, 5.0), (-2.0, 5.0)))

    def cut(north, east, forward, right, yaw=0.0):
        command = VelocityCommand(forward, right, 0.0, 0.0, 0.0)
        out, reasons = cut_to_fence(command, fence, north_m=north, east_m=east, altitude_m=1.0,
                                    yaw_rad=yaw, stopping_time_s=1.0, buffer_m=0.3)  # fmt: skip
        return out, reasons

    # Well inside, along the polygon's north edge (2 m): untouched.
    out, reasons = cut(1.0, 0.0, 0.0, 0.5)
    assert (out.forward_m_s, out.right_m_s, reasons) == (0.0, 0.5, [])
    # Within the push band, before the buffer (0.5 m from the edge): a gentle push only.
    out, _ = cut(1.5, 0.0, 0.0, 0.0)
    assert math.isclose(out.forward_m_s, -2.0 * (0.6 - 0.5)) and out.right_m_s == 0.0, out
    # 0.1 m from the north edge, flying east along it: the east part stays, a full push south comes.
    out, reasons = cut(1.9, 0.0, 0.0, 0.5)
    assert out.right_m_s == 0.5 and math.isclose(out.forward_m_s, -MAX_PUSH_M_S), out
    assert any("near the fence" in r for r in reasons)
    # Heading east (yaw 90 deg) along that edge: the vehicle's right is south, so the push
    # comes on its right and its forward speed stays.
    out, _ = cut(1.9, 0.0, 1.0, 0.0, yaw=math.pi / 2)
    assert math.isclose(out.forward_m_s, 1.0) and math.isclose(out.right_m_s, MAX_PUSH_M_S), out
    # Heading north, at the edge: the outward command is gone, only the push is left.
    out, _ = cut(1.9, 0.0, 1.0, 0.0)
    assert math.isclose(out.forward_m_s, -MAX_PUSH_M_S) and math.isclose(
        out.right_m_s, 0.0, abs_tol=1e-9
    ), out
    # Past the cylinder (3 m; the polygon reaches 5 m east): the full push back west.
    out, _ = cut(0.0, 3.2, 0.0, 0.0)
    assert math.isclose(out.right_m_s, -MAX_PUSH_M_S) and math.isclose(out.forward_m_s, 0.0)
    # Moving inwards is never slowed.
    out, _ = cut(1.9, 0.0, -1.0, 0.0)
    assert out.forward_m_s < -1.0
