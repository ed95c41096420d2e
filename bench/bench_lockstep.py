"""Lockstep simulator speed: physics + forward camera as a multiple of real time, and render fps.

For each scenario family a `NavigationEnv` (160x120 camera, 15 Hz control, one frame rendered per
control step, 5 ms physics substeps with MuJoCo collision checks) flies a carrot-following
expert along the layout's planned path; an episode that ends starts the next seed, so layout
generation, model compile and renderer creation are in the timing too. Also: physics alone
(no camera) and render fps at 85x64 / 160x120 / 320x240. Medians over repeats.

    python bench/bench_lockstep.py [--seconds 20] [--repeats 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

try:
    import sitl  # noqa: F401
except ImportError:  # run from a checkout without the package installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.env import NavigationEnv
from sitl.world import SCENARIOS, CameraConfig, World

CONTROL_HZ = 15.0
RESOLUTIONS = [(85, 64), (160, 120), (320, 240)]
GOAL_REALTIME = 10.0


def expert_action(env: NavigationEnv, info: dict, state: dict) -> np.ndarray:
    """Turn towards the next reference-path point and fly forward (privileged, for timing)."""
    path = np.asarray(env.world.layout.reference_path_ned)
    pos, yaw = info["position_ned"][:2], info["yaw_rad"]
    while state["target"] < len(path) - 1 and np.linalg.norm(path[state["target"]] - pos) < 0.3:
        state["target"] += 1
    d = path[state["target"]] - pos
    err = math.remainder(math.atan2(d[1], d[0]) - yaw, 2 * math.pi)
    return np.array([1.0 * max(0.0, math.cos(err)), 0.0, 0.0, 2.0 * err], dtype=np.float32)


def lockstep_once(scenario: str, sim_seconds: float, first_seed: int) -> dict:
    env = NavigationEnv(scenario, camera=CameraConfig(160, 120), control_hz=CONTROL_HZ)
    steps = round(sim_seconds * CONTROL_HZ)
    episodes, seed = 1, first_seed
    try:
        start = time.perf_counter()
        _, info = env.reset(seed=seed)
        state = {"target": 1}
        for _ in range(steps):
            _, _, terminated, truncated, info = env.step(expert_action(env, info, state))
            if terminated or truncated:
                seed += 1
                episodes += 1
                _, info = env.reset(seed=seed)
                state = {"target": 1}
        wall = time.perf_counter() - start
    finally:
        env.close()
    return {"realtime_factor": steps / CONTROL_HZ / wall, "episodes": episodes, "wall_s": wall}


def physics_once(scenario: str, sim_seconds: float, seed: int) -> float:
    """Real-time factor of kinematics + collision checks alone (no camera)."""
    with World(scenario, seed, camera=None) as world:
        world.reset(start_altitude_m=1.2)
        world.set_velocity_target_body(0.5, 0.0, 0.0, 0.3)  # circle: moves, rarely collides
        steps = round(sim_seconds * CONTROL_HZ)
        start = time.perf_counter()
        for _ in range(steps):
            world.step(1.0 / CONTROL_HZ)
        return steps / CONTROL_HZ / (time.perf_counter() - start)


def render_fps_once(width: int, height: int, seconds: float) -> float:
    with World("furniture", 1, camera=CameraConfig(width, height)) as world:
        world.reset(start_altitude_m=1.2)
        world.render()  # renderer creation is not part of the per-frame cost
        frames, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            world.vehicle.state.yaw_rad += 0.05  # a new view each frame
            world.render()
            frames += 1
        return frames / (time.perf_counter() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=float, default=20.0, help="simulated seconds per scenario and repeat"
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--render-seconds", type=float, default=2.0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()

    lockstep: dict[str, dict] = {}
    for scenario in SCENARIOS:
        runs = [lockstep_once(scenario, args.seconds, 100 * r) for r in range(args.repeats)]
        physics = [physics_once(scenario, args.seconds, r) for r in range(args.repeats)]
        lockstep[scenario] = {
            "realtime_factor_median": statistics.median(r["realtime_factor"] for r in runs),
            "realtime_factor_runs": [r["realtime_factor"] for r in runs],
            "episodes": [r["episodes"] for r in runs],
            "physics_only_realtime_factor_median": statistics.median(physics),
        }
    render: dict[str, float] = {}
    for width, height in RESOLUTIONS:
        runs = [render_fps_once(width, height, args.render_seconds) for _ in range(args.repeats)]
        render[f"{width}x{height}"] = statistics.median(runs)

    print(
        f"\nLockstep at {CONTROL_HZ:g} Hz, camera 160x120,"
        f" {args.seconds:g} s simulated x {args.repeats} repeats"
    )
    print("| scenario | x real time (median) | physics only (x real time) | goal >= 10x |")
    print("|---|---|---|---|")
    for scenario, r in lockstep.items():
        met = "yes" if r["realtime_factor_median"] >= GOAL_REALTIME else "NO"
        print(
            f"| {scenario} | {r['realtime_factor_median']:.1f} |"
            f" {r['physics_only_realtime_factor_median']:.0f} | {met} |"
        )
    print("\n| resolution | render fps (median) |")
    print("|---|---|")
    for res, fps in render.items():
        print(f"| {res} | {fps:.0f} |")

    if args.json is not None:
        report = {
            "benchmark": "lockstep",
            "machine": {
                "platform": platform.platform(),
                "cpus": os.cpu_count(),
                "mujoco_gl": os.environ.get("MUJOCO_GL"),
            },
            "control_hz": CONTROL_HZ,
            "camera": "160x120",
            "sim_seconds_per_run": args.seconds,
            "repeats": args.repeats,
            "lockstep": lockstep,
            "render_fps_median": render,
            "goal_realtime_factor": GOAL_REALTIME,
            "goal_met": all(
                r["realtime_factor_median"] >= GOAL_REALTIME for r in lockstep.values()
            ),
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
