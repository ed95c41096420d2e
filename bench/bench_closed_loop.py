"""Closed-loop rates with the VLFly planner in the real-time SITL (simulator + companion).

Runs `vlfly demo --planner vint` (PX4 flavour, two processes over MAVLink/UDP and H.264/RTP)
on a few box layouts and reports, per flight: achieved setpoint rate (goal: the profile's
20 Hz), achieved plan rate (goal: the checkpoint's 4 Hz frame rate), planner latency p50/p99
per plan (one observation encoding + goal fusion over the route window), stale frames and
planner errors, and whether it reached the goal. Needs the committed checkpoint.

    python bench/bench_closed_loop.py [--json out.json] [--seeds 3 4]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

sys.modules.setdefault("triton", None)  # see tests/conftest.py: EGL + triton's LLVM segfault

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from vlfly_tools.demo import run_demo  # noqa: E402

PROFILE = REPO / "mission_profiles" / "px4_sitl_vlfly.yaml"
PLANNER_FIELDS = (
    "plans",
    "plan_rate_hz",
    "plan_latency_p50_ms",
    "plan_latency_p99_ms",
    "stale_frames",
    "planner_errors",
)


def single_goal_profile(folder: Path) -> Path:
    """The demo's profile with one goal per room, as these seeds were always flown (the demo's
    own room has three since 2026-12-18)."""
    import yaml

    data = yaml.safe_load(PROFILE.read_text())
    data["sitl"]["goals"] = 1
    path = folder / "profile.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path)
    parser.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    parser.add_argument("--gcs-port", type=int, default=14551)
    args = parser.parse_args()
    sys.setswitchinterval(0.001)  # as `vlfly` does at start-up
    rows = []
    for seed in args.seeds:
        with tempfile.TemporaryDirectory() as out:
            report = run_demo(single_goal_profile(Path(out)), Path(out), scenario="box",
                              seed=seed, gcs_port=args.gcs_port, planner="vint")  # fmt: skip
        planner = report["planner"]
        row = {
            "seed": seed,
            "reached_goal": report["reached_goal"],
            "final_distance_m": round(report["final_distance_m"], 2),
            "collisions": report["collisions"],
            "setpoint_rate_hz": round(report["setpoint_rate_hz"], 2),
            **{k: planner.get(k) for k in PLANNER_FIELDS},
        }
        rows.append(row)
        print(f"  seed {seed}: {row}", flush=True)
    print("\nclosed loop, real-time SITL (PX4 emulator, box), VLFly planner")
    print(f"{'seed':>4s} {'reached':>7s} {'setpt Hz':>8s} {'plan Hz':>7s} {'plan p50':>8s} "
          f"{'plan p99':>8s}")  # fmt: skip
    for r in rows:
        print(f"{r['seed']:4d} {r['reached_goal']!s:>7s} {r['setpoint_rate_hz']:8.2f} "
              f"{r['plan_rate_hz'] or 0:7.2f} {r['plan_latency_p50_ms'] or 0:8.1f} "
              f"{r['plan_latency_p99_ms'] or 0:8.1f}")  # fmt: skip
    summary = {
        "bench": "closed_loop",
        "setpoint_rate_hz_median": statistics.median(r["setpoint_rate_hz"] for r in rows),
        "plan_rate_hz_median": statistics.median(r["plan_rate_hz"] or 0 for r in rows),
        "plan_latency_p50_ms_median": statistics.median(
            r["plan_latency_p50_ms"] or 0 for r in rows
        ),
        "rows": rows,
    }
    print(
        f"medians: setpoint {summary['setpoint_rate_hz_median']} Hz, plan "
        f"{summary['plan_rate_hz_median']} Hz, plan latency p50 "
        f"{summary['plan_latency_p50_ms_median']} ms"
    )
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
