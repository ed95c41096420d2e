"""Randomized real-time flights of a navigator that steers at the geofence, at the speeds a
profile may set: breaches and the closest approach, measured by the autopilot.

Each flight is the fault-injection rig (`tests/support/fault_harness.py`): the emulated PX4 in its
own process recording what it flies, `vlfly fly` in another with the `fence_pusher` navigator (full
speed on a random heading, a new one every 2-4 s). At each speed (`--speeds`, default 3 6 10 m/s;
10 is the most `limits.max_forward_m_s` may be) the cylinder is 0-30 % over the smallest that
profile validation accepts with the default fence settings (reaction 1 s, braking 2.5 m/s2,
buffer 0.3 m; docs/safety.md "Fence sizing"); `--speeds 1` with `--radius-m 3-6` is the old
default trial. The emulated airframe (`sitl.dynamics`, 3 m/s by default) gets its speed limit
raised above the fastest speed flown, so the speed is really flown (the summary says how fast).
The distance from home is read from the autopilot's record (its truth, not the companion's
telemetry). The lockstep version of the same trial runs in the tests
(`tests/unit/companion/test_geofence_trials.py`).

    python bench/bench_geofence.py [--flights 50] [--speeds 3 6 10] [--json out.json]
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO)]  # the rig and its navigators live with the tests

from companion.safety.geofence import DEFAULT_BRAKE_M_S2, stopping_distance_m  # noqa: E402
from tests.support import fault_harness  # noqa: E402
from tests.support.fault_harness import companion, rig, write_profile  # noqa: E402

#: Set in the emulator's environment: its airframe's horizontal speed limit (m/s).
AIRFRAME_ENV = "VLFLY_BENCH_AIRFRAME_M_S"
REACTION_S, BUFFER_M, SETPOINT_HZ = 1.0, 0.3, 20.0  # the defaults, and the rig's 20 Hz


def run_emulator(speed_m_s: float) -> int:
    """`python -m sitl.autopilot`, with the airframe allowed `speed_m_s` (this module is the
    emulator's entry point when `AIRFRAME_ENV` is set: see `fly`)."""
    import sitl.dynamics
    from sitl.autopilot.__main__ import main as emulator_main

    original = sitl.dynamics.MultirotorLimits
    sitl.dynamics.MultirotorLimits = functools.partial(  # type: ignore[misc]
        original, max_horizontal_speed_m_s=speed_m_s
    )
    return emulator_main(sys.argv[1:])


def smallest_radius_m(speed_m_s: float) -> float:
    """The smallest cylinder validation accepts for `speed_m_s` with the default fence."""
    stop = stopping_distance_m(
        speed_m_s, reaction_s=REACTION_S, latency_s=1.0 / SETPOINT_HZ, brake_m_s2=DEFAULT_BRAKE_M_S2
    )
    return stop + BUFFER_M + 1e-3


def fly(seed: int, speed: float, radius_range: tuple[float, float] | None) -> dict[str, Any]:
    rng = random.Random(seed * 1000 + round(speed * 10))
    if radius_range is None:
        radius = round(smallest_radius_m(speed) * rng.uniform(1.001, 1.3), 2)
    else:
        radius = round(rng.uniform(*radius_range), 2)
    planner = {
        "type": "python",
        "target": "tests.support.fault_navigators:fence_pusher",
        "options": {"seed": seed, "turn_every_s": rng.uniform(2.0, 4.0)},
    }
    os.environ[AIRFRAME_ENV] = str(speed + 2.0)
    emulator = functools.partial(fault_harness.EmulatorProcess, module="bench.bench_geofence")
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        fault_harness.EmulatorProcess = emulator  # the rig starts this module as its emulator
        try:
            with rig("px4", tmp_path) as r:
                profile = write_profile(
                    tmp_path,
                    r,
                    planner=planner,
                    mission={"timeout_s": 10 if speed <= 3 else 15},
                    safety={"geofence": {"radius_m": radius, "ceiling_m": 3.0,
                                         "stopping_time_s": REACTION_S, "buffer_m": BUFFER_M}},
                )  # fmt: skip
                data = yaml.safe_load(profile.read_text())  # the rig flies 1 m/s: this speed
                data["limits"] |= {"max_forward_m_s": speed, "max_lateral_m_s": 0.0}
                profile.write_text(yaml.safe_dump(data, sort_keys=False))
                with companion(tmp_path, profile) as comp:
                    comp.wait(120)
                report = comp.report()
                poses = r.records("pose")
        finally:
            fault_harness.EmulatorProcess = emulator.func
    farthest = max(math.hypot(p["ned"][0], p["ned"][1]) for p in poses)
    fastest = max(math.hypot(p["vel"][0], p["vel"][1]) for p in poses)
    return {
        "seed": seed,
        "speed_m_s": speed,
        "radius_m": radius,
        "farthest_m": round(farthest, 3),
        "fastest_m_s": round(fastest, 2),
        "closest_approach_m": round(radius - farthest, 3),
        "fence_cuts": report["failsafe"]["counters"]["fence_cuts"],
        "outcome": report["outcome"],
    }


def summarize(flights: list[dict[str, Any]]) -> dict[str, Any]:
    approach = [f["closest_approach_m"] for f in flights]
    return {
        "flights": len(flights),
        "breaches": sum(a <= 0.0 for a in approach),
        "closest_approach_min_m": min(approach),
        "closest_approach_median_m": statistics.median(approach),
        "fastest_median_m_s": statistics.median(f["fastest_m_s"] for f in flights),
        "fence_cuts_median": statistics.median(f["fence_cuts"] for f in flights),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=50, help="per speed")
    parser.add_argument("--speeds", type=float, nargs="+", default=[3.0, 6.0, 10.0])
    parser.add_argument("--radius-m", default=None, help="LOW-HIGH: a fixed range instead")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    radius_range = None
    if args.radius_m:
        low, high = (float(v) for v in args.radius_m.split("-"))
        radius_range = (low, high)
    started = time.monotonic()
    flights: list[dict[str, Any]] = []
    summaries = {}
    for speed in args.speeds:
        at_speed = []
        for seed in range(args.flights):
            f = fly(seed, speed, radius_range)
            at_speed.append(f)
            print(f"{speed:4.1f} m/s flight {seed:2d}: fence {f['radius_m']:.2f} m, farthest "
                  f"{f['farthest_m']:.2f} m, fastest {f['fastest_m_s']:.2f} m/s, "
                  f"{f['fence_cuts']} cuts, {f['outcome']}", flush=True)  # fmt: skip
        flights += at_speed
        s = summaries[str(speed)] = summarize(at_speed)
        print(f"{speed:.1f} m/s: {s['flights']} flights, {s['breaches']} breaches; closest "
              f"approach min {s['closest_approach_min_m']:.2f} m, median "
              f"{s['closest_approach_median_m']:.2f} m; fastest flown (median) "
              f"{s['fastest_median_m_s']:.2f} m/s", flush=True)  # fmt: skip
    wall = round(time.monotonic() - started, 1)
    print(f"\n{len(flights)} flights in {wall:.0f} s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        summary = {"speeds": summaries, "wall_time_s": wall}
        args.json.write_text(json.dumps({"summary": summary, "flights": flights}, indent=1))
    return 0 if all(s["breaches"] == 0 for s in summaries.values()) else 1


if __name__ == "__main__":
    airframe = os.environ.get(AIRFRAME_ENV)
    if airframe is not None and "--vehicle" in sys.argv:  # started by `fly` as the emulator
        sys.exit(run_emulator(float(airframe)))
    sys.exit(main())
