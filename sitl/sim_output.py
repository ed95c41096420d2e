"""What a `vlfly sim` run writes: the scene file, the ground-truth track and the run summary.

Shared by the emulated-autopilot, Tello and pose-following runs, so a companion (or `vlfly
demo`) reads the same files whichever drives the vehicle.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

from sitl.world import World


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """Atomically, so a reader polling for the file never sees half of it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)


class GroundTruthRecorder:
    """Samples the simulator's own pose and collision events for the run summary."""

    def __init__(self, world: World, period_s: float = 0.1) -> None:
        self.world = world
        self.period_s = period_s
        self.track: list[tuple[float, float, float, float]] = []
        self.collision_points: list[tuple[float, float]] = []
        self._next_s = 0.0

    def sample(self, now_s: float, result_collided: bool) -> None:
        st = self.world.state
        if result_collided:
            self.collision_points.append((float(st.position_ned[0]), float(st.position_ned[1])))
        if now_s >= self._next_s:
            self._next_s = now_s + self.period_s
            north, east, down = (float(v) for v in st.position_ned)
            self.track.append((round(st.time_s, 3), north, east, down))


def run_summary(
    args: argparse.Namespace,
    world: World,
    recorder: GroundTruthRecorder,
    started: float,
    video: dict[str, int] | None,
) -> dict[str, Any]:
    """The simulator's ground truth for the run summary (before the world closes)."""
    return {
        "scenario": args.scenario,
        "seed": args.seed,
        "vehicle": args.vehicle,
        "wall_time_s": time.monotonic() - started,
        "sim_time_s": world.state.time_s,
        "collisions": world.collisions,
        "collision_points_world_ne": recorder.collision_points,
        "track_world": recorder.track,
        "final_world_ned": [float(v) for v in world.state.position_ned],
        "video": video,
    }


def finish_run(args: argparse.Namespace, summary: dict[str, Any]) -> None:
    if args.summary_json:
        write_json_atomic(args.summary_json, summary)
    print(
        "SUMMARY " + json.dumps({k: summary[k] for k in ("collisions", "sim_time_s")}),
        flush=True,
    )


def scene_description(
    args: argparse.Namespace,
    world: World,
    video: dict[str, Any] | None,
    local_frame_yaw_rad: float = 0.0,
) -> dict[str, Any]:
    """What the companion's side needs to know about the world, in the vehicle's local frame:
    the autopilots' is north/east from home; the Tello's has x along its power-on heading."""
    layout = world.layout
    home = [float(v) for v in world.state.position_ned]
    c, s = math.cos(local_frame_yaw_rad), math.sin(local_frame_yaw_rad)

    def local(north: float, east: float) -> list[float]:
        dn, de = north - home[0], east - home[1]
        return [c * dn + s * de, -s * dn + c * de]

    return {
        "vehicle": args.vehicle,
        "layout": layout.to_dict(),
        "home_world_ned": home,
        "local_frame_yaw_rad": local_frame_yaw_rad,
        "goal_local_ne": local(layout.goal_north_m, layout.goal_east_m),
        "goals_local_ne": {g.item: local(g.north_m, g.east_m) for g in layout.goals},
        "reference_path_local_ne": [local(n, e) for n, e in layout.reference_path_ned],
        "video": video,
    }
