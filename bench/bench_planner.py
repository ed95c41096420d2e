"""Planner step latency (p50 / p99) with and without the observation-encoding cache.

Runs `VintPlanner.step` on random 160x120 RGB frames (preprocessing included) for ViNT
(EfficientNet-B0, random weights: latency only), ViNTLite (EfficientNet-Lite0) and the
committed trained checkpoint (256-d tokens), with a fixed torch thread count. Goal: p50 <= 33 ms
with the cache (camera rate). Also the cost of one route-following plan with the committed
checkpoint: one observation encoding plus the goal fusion of every node in the window
(radius 2: 5 nodes), which is what `VlflyNavigator` runs per plan, alone and with
`mirror_average` (the frame and its mirror image, batched). And the same calls on PyTorch and
on ONNX Runtime (`planner.backend: onnxruntime`), as a ratio. The machine is shared, so
numbers are upper bounds on what an idle machine does.

    python bench/bench_planner.py [--json out.json] [--steps 60] [--warmup 8] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.modules.setdefault("triton", None)  # see tests/conftest.py: EGL + triton's LLVM segfault

import numpy as np  # noqa: E402
import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from models.planner.inference import VintPlanner  # noqa: E402
from models.planner.vint import ViNT, ViNTLite  # noqa: E402

GOAL_P50_MS = 33.0


def measure(model: ViNT, use_cache: bool, steps: int, warmup: int, threads: int) -> dict:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(16, 120, 160, 3), dtype=np.uint8)
    planner = VintPlanner(model, threads=threads, use_cache=use_cache)
    planner.set_goal(frames[0])
    return time_calls(lambda i: planner.step(frames[i % len(frames)]), steps, warmup)


def time_calls(call, steps: int, warmup: int) -> dict:
    """p50 / p99 / mean wall time of ``call(i)`` over ``steps`` calls after ``warmup``."""
    times_ms = []
    for i in range(warmup + steps):
        start = time.perf_counter()
        call(i)
        if i >= warmup:
            times_ms.append((time.perf_counter() - start) * 1e3)
    arr = np.asarray(times_ms)
    return {
        "p50_ms": float(np.percentile(arr, 50)),
        "p99_ms": float(np.percentile(arr, 99)),
        "mean_ms": float(arr.mean()),
        "steps": steps,
    }


def measure_route_plan(
    model: ViNT, nodes: int, steps: int, warmup: int, threads: int, mirror_average: bool = False
) -> dict:
    from companion.control.vlfly_navigator import VintGoalScorer

    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, size=(16, 120, 160, 3), dtype=np.uint8)
    planner = VintPlanner(model, threads=threads)
    scorer = VintGoalScorer(planner, list(frames[:nodes]), mirror_average=mirror_average)
    window = list(range(nodes))
    stats = time_calls(lambda i: scorer(frames[i % len(frames)], window), steps, warmup)
    return {**stats, "nodes": nodes, "mirror_average": mirror_average}


def measure_backends(model: ViNT, steps: int, warmup: int, threads: int, cache: Path) -> list:
    """The same scorer calls on PyTorch and on ONNX Runtime, interleaved call by call (so load
    on the machine hits both alike): 1 node (a plain step), 5 nodes, 5 nodes mirrored."""
    from companion.control.vlfly_navigator import VintGoalScorer
    from models.planner.checkpoint import DEFAULT_CHECKPOINT
    from models.planner.onnx_backend import onnx_planner

    rng = np.random.default_rng(2)
    frames = rng.integers(0, 256, size=(16, 120, 160, 3), dtype=np.uint8)
    backends = {
        "torch": VintPlanner(model, threads=threads),
        "onnxruntime": onnx_planner(model, DEFAULT_CHECKPOINT, threads, cache),
    }
    rows = []
    for nodes, mirror in ((1, False), (5, False), (5, True)):
        scorers = {
            name: VintGoalScorer(planner, list(frames[:nodes]), mirror_average=mirror)
            for name, planner in backends.items()
        }
        times: dict[str, list[float]] = {name: [] for name in scorers}
        for i in range(warmup + steps):
            for name, scorer in scorers.items():
                start = time.perf_counter()
                scorer(frames[i % len(frames)], list(range(nodes)))
                if i >= warmup:
                    times[name].append((time.perf_counter() - start) * 1e3)
        p50 = {name: float(np.median(t)) for name, t in times.items()}
        rows.append(
            {
                "nodes": nodes,
                "mirror_average": mirror,
                "torch_p50_ms": p50["torch"],
                "onnxruntime_p50_ms": p50["onnxruntime"],
                "speedup": p50["torch"] / p50["onnxruntime"],
                "steps": steps,
            }
        )
        print(f"  {nodes} node(s) mirror={mirror}: torch {p50['torch']:.1f} ms, onnxruntime "
              f"{p50['onnxruntime']:.1f} ms ({rows[-1]['speedup']:.2f}x)", flush=True)  # fmt: skip
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--warmup", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--onnx-cache", type=Path, default=REPO / "out" / "onnx",
                        help="where the ONNX graphs go (exported once per checkpoint)")  # fmt: skip
    args = parser.parse_args()

    from models.planner.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint

    torch.manual_seed(0)
    models = {"vint_b0": ViNT().eval(), "vint_lite0": ViNTLite().eval()}
    trained = None
    if DEFAULT_CHECKPOINT.is_file():
        trained = load_checkpoint(DEFAULT_CHECKPOINT)
        models["sitl_ckpt"] = trained
    rows = []
    for name, model in models.items():
        for use_cache in (True, False):
            row = {"model": name, "cache": use_cache}
            row.update(measure(model, use_cache, args.steps, args.warmup, args.threads))
            rows.append(row)
            print(f"  {name:11s} cache={use_cache!s:5s} p50 {row['p50_ms']:.1f} ms", flush=True)

    route_plans = []
    if trained is not None:
        for mirror in (False, True):
            plan = measure_route_plan(trained, 5, args.steps, args.warmup, args.threads, mirror)
            route_plans.append(plan)
            print(f"  route plan, 5 nodes, mirror={mirror}: p50 {plan['p50_ms']:.1f} ms")

    backends = []
    if trained is not None:
        print("PyTorch vs ONNX Runtime, the committed checkpoint, same calls interleaved:")
        backends = measure_backends(trained, args.steps, args.warmup, args.threads, args.onnx_cache)

    print(f"\nplanner step latency, {args.threads} torch threads, {os.cpu_count()} CPUs")
    print(f"{'model':12s} {'cache':6s} {'p50 ms':>8s} {'p99 ms':>8s} {'mean ms':>8s}  goal")
    for r in rows:
        verdict = ("ok" if r["p50_ms"] <= GOAL_P50_MS else "MISS") if r["cache"] else "-"
        print(
            f"{r['model']:12s} {r['cache']!s:6s} {r['p50_ms']:8.1f} {r['p99_ms']:8.1f} "
            f"{r['mean_ms']:8.1f}  {verdict}"
        )
    for plan in route_plans:
        name = "route+mirror" if plan["mirror_average"] else "route plan"
        print(
            f"{name:12s} {'5 nod':6s} {plan['p50_ms']:8.1f} "
            f"{plan['p99_ms']:8.1f} {plan['mean_ms']:8.1f}  (4 Hz plans: < 250 ms)"
        )
    if args.json:
        report = {
            "bench": "planner",
            "threads": args.threads,
            "cpus": os.cpu_count(),
            "machine": platform.processor() or platform.machine(),
            "torch": torch.__version__,
            "goal_p50_ms_cached": GOAL_P50_MS,
            "rows": rows,
            "route_plan_5_nodes": route_plans[0] if route_plans else None,
            "route_plan_5_nodes_mirrored": route_plans[1] if route_plans else None,
            "torch_vs_onnxruntime": backends,
        }
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
