"""50 randomized flights, in lockstep, of a navigator that steers at the fence.

The supervisor's own command filter (`filter_command`: limits, altitude band, predictive fence)
flies the kinematic multirotor of the simulator (a first-order velocity lag with acceleration
limits, what an autopilot's velocity loop looks like from outside), with one control tick of
latency each way. Fences are random cylinders, sometimes with a polygon inside, and random
ceilings; the navigator flies at full speed on random headings and climbs. The real-time
version of the same trial, through processes and sockets, is `bench/bench_geofence.py` (and two
flights of it in `test_fault_injection.py`).
"""

from __future__ import annotations

import math
import random
from pathlib import Path

from companion.mission import supervisor_config
from companion.profile import parse_profile
from companion.safety.geofence import MAX_PUSH_M_S, Geofence, cut_to_fence
from companion.safety.supervisor import filter_command
from companion.types import Attitude, PositionNed, Telemetry, VelocityCommand, VelocityNed
from sitl.dynamics import Multirotor

CONTROL_HZ, PHYSICS_HZ, FLIGHT_S = 20, 100, 30.0


def random_fence(rng: random.Random) -> tuple[dict, Geofence]:
    radius = rng.uniform(3.0, 8.0)
    polygon = []
    if rng.random() < 0.4:
        count = rng.randint(4, 7)
        step = 2 * math.pi / count  # spread round home (home inside), jittered
        angles = [k * step + rng.uniform(-0.3, 0.3) * step for k in range(count)]
        polygon = [
            {"north_m": r * math.cos(a), "east_m": r * math.sin(a)}
            for a, r in ((a, rng.uniform(2.5, radius)) for a in angles)
        ]
    fence = {"radius_m": radius, "polygon": polygon, "ceiling_m": rng.uniform(2.0, 4.0)}
    return fence, Geofence(
        radius_m=radius,
        polygon_ne=tuple((p["north_m"], p["east_m"]) for p in polygon),
        ceiling_m=fence["ceiling_m"],
    )


def fly_one(seed: int, drift_m_s: float = 0.0, sigma_m_s: float = 0.0) -> tuple[float, int]:
    """(closest approach to the fence in metres over the flight, commands cut).

    `drift_m_s`: the position the supervisor sees drifts off the truth at this speed, in a
    random direction (a dead-reckoned Tello); `sigma_m_s` is how fast its stated 1-sigma
    uncertainty grows."""
    rng = random.Random(seed)
    drift_heading = rng.uniform(-math.pi, math.pi)
    fence_yaml, fence = random_fence(rng)
    speed = rng.uniform(0.5, 2.0)
    profile = parse_profile(
        {
            "name": f"fence-trial-{seed}",
            "vehicle": {"type": "px4", "connection": "udpin:127.0.0.1:0"},
            "limits": {
                "max_forward_m_s": speed,
                "max_vertical_m_s": 0.5,
                "takeoff_altitude_m": 1.0,
                "max_altitude_m": 5.0,
            },
            "safety": {"geofence": {**fence_yaml, "stopping_time_s": 1.0, "buffer_m": 0.3}},
        },
        Path(f"trial-{seed}.yaml"),
    )
    config = supervisor_config(profile, uses_camera=False)
    assert fence.margin_m(0.0, 0.0, 1.0) > 0.0  # every trial starts inside its fence
    vehicle = Multirotor(position_ned=(0.0, 0.0, -1.0), yaw_rad=rng.uniform(-math.pi, math.pi))
    vehicle.state.on_ground = False
    home = PositionNed(0.0, 0.0, 0.0)
    heading, climb, next_turn = rng.uniform(-math.pi, math.pi), 0.0, 0.0
    pending = VelocityCommand.hover(0.0)  # one tick of latency to the autopilot
    closest, cuts = math.inf, 0
    steps = PHYSICS_HZ // CONTROL_HZ
    for tick in range(int(FLIGHT_S * CONTROL_HZ)):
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
            climb = rng.choice([0.0, 0.0, -0.5, 0.3])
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


def test_fifty_randomized_flights_at_the_fence_never_breach_it():
    results = [fly_one(seed) for seed in range(50)]
    closest = [c for c, _ in results]
    assert min(closest) > 0.0, sorted(closest)[:5]  # 0 breaches
    assert all(cuts > 0 for _, cuts in results)  # every flight pushed at the fence
    # Close to it, not far from it: the cut is not so cautious that nothing gets near.
    assert sorted(closest)[len(closest) // 2] < 1.0


def test_a_drifting_dead_reckoned_position_stays_inside_when_its_uncertainty_is_stated():
    """The Tello's case: the position drifts 5 cm/s off the truth. Stated as an uncertainty
    growing 3 cm/s (1-sigma; the fence shrinks by 2 sigma) no flight breaches; the same drift
    unstated breaches (what the inflation is for)."""
    stated = [fly_one(seed, drift_m_s=0.05, sigma_m_s=0.03)[0] for seed in range(25)]
    unstated = [fly_one(seed, drift_m_s=0.05)[0] for seed in range(25)]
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
