"""Randomized real-time flights of a navigator that steers at the geofence: breaches and the
closest approach, measured by the autopilot.

Each flight is the fault-injection rig (`tests/fault_harness.py`): the emulated PX4 in its own
process recording what it flies, `vlfly fly` in another with the `fence_pusher` navigator (full
speed on a random heading, a new one every 2-4 s) inside a random cylinder of 3-6 m, for 10 s.
The distance from home is read from the autopilot's record (its truth, not the companion's
telemetry). The lockstep version of the same trial runs in the tests
(`tests/test_geofence_trials.py`).

    python bench/bench_geofence.py [--flights 50] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]  # the rig and its navigators live with the tests

from fault_harness import companion, rig, write_profile  # noqa: E402


def fly(seed: int) -> dict[str, float]:
    rng = random.Random(seed)
    radius = round(rng.uniform(3.0, 6.0), 2)
    planner = {
        "type": "python",
        "target": "fault_navigators:fence_pusher",
        "options": {"seed": seed, "turn_every_s": rng.uniform(2.0, 4.0)},
    }
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        with rig("px4", tmp_path) as r:
            profile = write_profile(
                tmp_path,
                r,
                planner=planner,
                mission={"timeout_s": 10},
                safety={"geofence": {"radius_m": radius, "ceiling_m": 3.0}},
            )
            with companion(tmp_path, profile) as comp:
                comp.wait(90)
            report = comp.report()
            poses = r.records("pose")
    farthest = max(math.hypot(p["ned"][0], p["ned"][1]) for p in poses)
    return {
        "seed": seed,
        "radius_m": radius,
        "farthest_m": round(farthest, 3),
        "closest_approach_m": round(radius - farthest, 3),
        "fence_cuts": report["failsafe"]["counters"]["fence_cuts"],
        "outcome": report["outcome"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=50)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    started = time.monotonic()
    flights = []
    for seed in range(args.flights):
        flights.append(fly(seed))
        f = flights[-1]
        print(f"flight {seed:2d}: fence {f['radius_m']:.2f} m, farthest {f['farthest_m']:.2f} m,"
              f" {f['fence_cuts']} cuts, {f['outcome']}", flush=True)  # fmt: skip
    approach = [f["closest_approach_m"] for f in flights]
    summary = {
        "flights": len(flights),
        "breaches": sum(a <= 0.0 for a in approach),
        "closest_approach_min_m": min(approach),
        "closest_approach_median_m": statistics.median(approach),
        "fence_cuts_median": statistics.median(f["fence_cuts"] for f in flights),
        "wall_time_s": round(time.monotonic() - started, 1),
    }
    print(
        f"\n{summary['flights']} flights, {summary['breaches']} breaches; closest approach "
        f"min {summary['closest_approach_min_m']:.2f} m, median "
        f"{summary['closest_approach_median_m']:.2f} m; {summary['wall_time_s']:.0f} s"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"summary": summary, "flights": flights}, indent=1))
    return 0 if summary["breaches"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
