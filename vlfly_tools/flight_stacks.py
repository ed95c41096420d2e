"""The VLFly mission in real time on each flight stack, layout by layout (issue 32).

``python -m vlfly_tools.flight_stacks --episodes 10 --json out/stacks.json`` flies the same fresh
box layouts (route mode, the defaults, one goal) with `vlfly demo` on: the emulated PX4
(`vlfly sim --vehicle px4`), the real PX4 SIH and the real ArduCopter SITL (`vlfly sim
--follow`, from VLFLY_REAL_SITL_DIR; a stack whose binaries are absent is skipped with a
reason). A fresh autopilot boots for every layout, as on a real aircraft's power-up. Each
episode is judged on the simulator's ground truth as the lockstep table is: success is
arriving within the success radius without a collision, SPL from the flown track; plus the
planner's plan rate and, when following, the pose age per frame.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sitl import real_sitl
from sitl.eval.metrics import spl
from sitl.eval.seeds import eval_seeds

REPO = Path(__file__).resolve().parents[1]
STACKS = ("emulated-px4", "px4-sih", "arducopter")
INSTANCE = 7
DEFAULT_SEED_OFFSET = 40_000  # box 140000+: flown for nothing before (docs/evaluation.md)


@contextlib.contextmanager
def _stack(name: str) -> Iterator[tuple[str, dict[str, Any], str | None]]:
    """(base profile, vehicle overrides, follow URL) with the stack's autopilot running."""
    if name == "emulated-px4":
        yield "px4_sitl_vlfly.yaml", {}, None
    elif name == "px4-sih":
        with real_sitl.px4_sih(INSTANCE, settle_s=10.0):
            vehicle = {"connection": f"udpin:0.0.0.0:{14540 + INSTANCE}",
                       "autopilot_system_id": INSTANCE + 1}  # fmt: skip
            yield "px4_sitl_vlfly.yaml", vehicle, f"udpin:0.0.0.0:{19410 + INSTANCE}"
    elif name == "arducopter":
        with real_sitl.arducopter(INSTANCE, speedup=1):
            serial0 = f"tcp:127.0.0.1:{5760 + 10 * INSTANCE}"
            vehicle = {"connection": serial0, "ready_timeout_s": 120}
            yield "ardupilot_sitl_vlfly.yaml", vehicle, f"tcp:127.0.0.1:{5763 + 10 * INSTANCE}"
    else:
        raise ValueError(f"unknown stack {name!r}; choose from {', '.join(STACKS)}")


def _profile(base: str, vehicle: dict[str, Any], into: Path) -> Path:
    data = yaml.safe_load((REPO / "mission_profiles" / base).read_text())
    data["vehicle"].update(vehicle)
    data["sitl"]["goals"] = 1  # route mode in one-goal rooms, as the planner's table
    path = into / "profile.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _track_length_m(summary: dict[str, Any]) -> float:
    points = np.array([(n, e) for _, n, e, _ in summary.get("track_world", [])], dtype=float)
    if len(points) < 2:
        return 0.0
    return float(np.hypot(*np.diff(points, axis=0).T).sum())


def fly_episode(stack: str, seed: int, out_dir: Path) -> dict[str, Any]:
    """One layout on one stack: the row of the table (see the module doc)."""
    from vlfly_tools.demo import run_demo

    out_dir.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    with _stack(stack) as (base, vehicle, follow):
        profile = _profile(base, vehicle, out_dir)
        report = run_demo(profile, out_dir, scenario="box", seed=seed, planner="vint",
                          follow=follow)  # fmt: skip
    summary = json.loads((out_dir / "sim_summary.json").read_text())
    collisions = int(report.get("collisions") or 0)
    success = bool(report["reached_goal"]) and collisions == 0
    shortest = float(report["shortest_path_m"])
    length = _track_length_m(summary)
    planner = report.get("planner") or {}
    ages = (report.get("simulator") or {}).get("pose_age_ms") or {}
    return {
        "stack": stack,
        "seed": seed,
        "success": success,
        "outcome": report["outcome"],
        "collisions": collisions,
        "arrival_distance_m": report.get("arrival_distance_m"),
        "spl": spl(success, shortest, length) if length > 0 else 0.0,
        "path_m": round(length, 3),
        "shortest_path_m": shortest,
        "plan_rate_hz": planner.get("plan_rate_hz"),
        "takeoff_scan_s": planner.get("takeoff_scan_s"),
        "pose_age_p95_ms": ages.get("p95"),
        "wall_s": round(time.monotonic() - started, 1),
    }


def table(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per stack: success rate, SPL, median plan rate and pose age p95, collisions."""

    def median(values: list[Any]) -> float | None:
        finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
        return float(np.median(finite)) if finite else None

    out = {}
    for stack in dict.fromkeys(r["stack"] for r in rows):
        mine = [r for r in rows if r["stack"] == stack]
        out[stack] = {
            "episodes": len(mine),
            "SR": float(np.mean([r["success"] for r in mine])),
            "SPL": float(np.mean([r["spl"] for r in mine])),
            "collisions": sum(r["collisions"] for r in mine),
            "plan_rate_hz_median": median([r["plan_rate_hz"] for r in mine]),
            "pose_age_p95_ms_median": median([r["pose_age_p95_ms"] for r in mine]),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vlfly_tools.flight_stacks", description=__doc__)
    ap.add_argument("--episodes", type=int, default=10, help="box layouts per stack")
    ap.add_argument("--seed-offset", type=int, default=DEFAULT_SEED_OFFSET)
    ap.add_argument("--stack", action="append", choices=STACKS, help="default: all three")
    ap.add_argument("--workdir", type=Path, default=None, help="keep each flight's files here")
    ap.add_argument("--json", type=Path, required=True, help="rows and table; JSON lines beside")
    args = ap.parse_args(argv)
    stacks = args.stack or list(STACKS)
    skipped = {}
    for stack in stacks:
        kind = {"px4-sih": "px4", "arducopter": "arducopter"}.get(stack)
        if kind is not None:
            try:
                real_sitl.require(kind)
            except real_sitl.RealSitlUnavailable as missing:
                skipped[stack] = str(missing)
    stacks = [s for s in stacks if s not in skipped]
    rows: list[dict[str, Any]] = []
    lines = args.json.with_suffix(".jsonl")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as cleanup:
        workdir = args.workdir or Path(cleanup.enter_context(tempfile.TemporaryDirectory()))
        for seed in eval_seeds("box", args.episodes, args.seed_offset):
            for stack in stacks:  # interleaved: a slow spell of the machine hits every stack
                row = fly_episode(stack, seed, workdir / f"{stack}_{seed}")
                rows.append(row)
                with lines.open("a") as f:
                    f.write(json.dumps(row) + "\n")
                print(json.dumps(row), flush=True)
    result = {"rows": rows, "table": table(rows), "skipped": skipped}
    args.json.write_text(json.dumps(result, indent=1))
    print(json.dumps(result["table"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
