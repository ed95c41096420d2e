"""Ray against the process pool it replaced: wall time of the same lockstep episodes, same run.

Each engine runs the same episodes from cold (its start-up counted: Ray's local instance and
actors, or the pool's spawned processes), in alternating order over ``--repeats``. Also checks
that both flew every layout to the same outcome. The goal (issue 33): Ray's overhead at most 10 %
on 40 episodes.

    python bench/bench_engine.py [--method vlfly] [--episodes 40] [--workers 2] [--repeats 1]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import os
import platform
import statistics
import sys
import time
from pathlib import Path

try:
    import sitl  # noqa: F401
except ImportError:  # run from a checkout without the package installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.engine import Engine
from sitl.eval.runner import EpisodeOptions, resolve_method, run_episode
from sitl.eval.seeds import eval_seeds

GOAL_OVERHEAD = 0.10


def _job(args: tuple):
    return run_episode(*args)


def process_pool(jobs: list[tuple], workers: int) -> list:
    """What `vlfly eval --workers N` did before Ray: spawned processes, `pool.map`."""
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        return list(pool.map(_job, jobs))


def ray_engine(jobs: list[tuple], workers: int) -> list:
    with Engine(workers) as engine:
        results = dict(engine.run(run_episode, jobs))
    return [results[i] for i in range(len(jobs))]


def outcomes(results: list) -> list[tuple]:
    return [(r.layout_seed, r.metrics().success, round(r.final_distance_m, 9)) for r in results]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--method", default="vlfly")
    ap.add_argument("--scenario", default="box")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # both engines' workers: one thread each
    spec = resolve_method(args.method)
    seeds = eval_seeds(args.scenario, args.episodes, 0)
    jobs = [(spec, args.scenario, s, EpisodeOptions(), args.method) for s in seeds]
    walls: dict[str, list[float]] = {"process_pool": [], "ray": []}
    seen: dict[str, list[tuple]] = {}
    for repeat in range(args.repeats):
        order = ("process_pool", "ray") if repeat % 2 == 0 else ("ray", "process_pool")
        for name in order:
            run = process_pool if name == "process_pool" else ray_engine
            started = time.perf_counter()
            results = run(jobs, args.workers)
            walls[name].append(time.perf_counter() - started)
            seen[name] = outcomes(results)
            print(f"{name}: {walls[name][-1]:.1f} s", flush=True)
    pool_s, ray_s = (statistics.median(walls[k]) for k in ("process_pool", "ray"))
    overhead = ray_s / pool_s - 1.0
    same = seen["process_pool"] == seen["ray"]
    print(f"\n| engine | episodes | workers | wall (median of {args.repeats}) |")
    print("|---|---:|---:|---:|")
    print(f"| process pool | {args.episodes} | {args.workers} | {pool_s:.1f} s |")
    print(f"| Ray (local) | {args.episodes} | {args.workers} | {ray_s:.1f} s |")
    print(f"Ray / pool = {ray_s / pool_s:.3f} (overhead {100 * overhead:+.1f} %, goal <= "
          f"{100 * GOAL_OVERHEAD:.0f} %); same outcomes on every layout: {same}")  # fmt: skip
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "method": args.method, "scenario": args.scenario, "episodes": args.episodes,
            "workers": args.workers, "repeats": args.repeats, "wall_s": walls,
            "median_s": {"process_pool": pool_s, "ray": ray_s}, "overhead": overhead,
            "goal_overhead": GOAL_OVERHEAD, "same_outcomes": same,
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        }, indent=1))  # fmt: skip
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
