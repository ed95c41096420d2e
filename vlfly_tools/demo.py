"""`vlfly demo`: fly a SITL mission end to end over real sockets and report it.

Two processes, as on a real aircraft: the simulator (`python -m sitl.realtime`, the emulated
autopilot + world + camera stream) and this companion process, which talks to it only through
MAVLink and RTP. The simulator tells us the scene through a JSON file it writes (the layout and
the planned reference path) and its ground truth (collisions) through a summary file on exit.

Two planners: `goal_seeker` flies the planned reference path as telemetry waypoints (the
foundation's check of the flight stack); `vint` is the VLFly planner: a route is first recorded
by flying the privileged expert through the same layout in the lockstep simulator (as a user
pre-records one), then the companion flies it from the camera stream alone.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.app import CameraLog, fly_mission
from companion.builders import build_goal_seeker, build_vlfly_navigator
from companion.cli import write_json
from companion.control import Navigator
from companion.control.config import GoalSeekerPlannerConfig, VintPlannerConfig
from companion.errors import ConfigError, VlflyError
from companion.grounding import GroundingOutcome
from companion.profile import MissionProfile, load_profile
from companion.sim_config import SitlConfig
from companion.types import PositionNed
from vlfly_tools.report import plot_trajectory

log = logging.getLogger(__name__)

FOLLOW_TIMEOUT_S = 150.0  # an ArduCopter SITL is armable about 40 s after boot, PX4 after ~10


def _port_of(url: str) -> int:
    try:
        return int(url.rsplit(":", 1)[1])
    except (IndexError, ValueError):
        raise ConfigError(f"vehicle.connection {url!r}: the demo needs a UDP or TCP port") from None


def sim_link_args(profile: MissionProfile, gcs_port: int = 14550) -> list[str]:
    """The simulator's MAVLink links (or Tello ports) that match the profile's vehicle."""
    vehicle = profile.vehicle
    if vehicle.type == "tello":
        if vehicle.host not in ("127.0.0.1", "localhost"):
            raise ConfigError(f"vehicle.host {vehicle.host!r}: the emulated Tello is on 127.0.0.1")
        return [
            "--tello-command-port", str(vehicle.command_port),
            "--tello-state-port", str(vehicle.state_port),
        ]  # fmt: skip
    url, port = profile.vehicle.connection, _port_of(profile.vehicle.connection)
    if profile.vehicle.type == "mavsdk":
        if not url.startswith("udpin://"):
            raise ConfigError(f"vehicle.connection {url!r}: PX4 SITL needs udpin://0.0.0.0:PORT")
        links = [f"udp:0:127.0.0.1:{port}@onboard", f"udp:0:127.0.0.1:{gcs_port}@normal"]
    elif profile.vehicle.type == "px4":
        if not url.startswith("udpin:"):
            raise ConfigError(f"vehicle.connection {url!r}: PX4 SITL needs udpin:0.0.0.0:PORT")
        links = [f"udp:0:127.0.0.1:{port}@onboard", f"udp:0:127.0.0.1:{gcs_port}@normal"]
    else:
        if not url.startswith("tcp:"):
            raise ConfigError(f"vehicle.connection {url!r}: ArduPilot SITL needs tcp:HOST:PORT")
        links = [f"tcp:{port}@ardupilot", f"udp:0:127.0.0.1:{gcs_port}@ardupilot_gcs"]
    return [arg for link in links for arg in ("--link", link)]


def sim_vehicle(profile: MissionProfile) -> str:
    """What `vlfly sim --vehicle` emulates for the profile (MAVSDK flies PX4)."""
    return "px4" if profile.vehicle.type == "mavsdk" else profile.vehicle.type


class SimulatorProcess:
    """Owns the simulator child process: start, wait for its scene file, stop cleanly."""

    def __init__(self, args: list[str], log_path: Path) -> None:
        self.args = args
        self.log_path = log_path
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> SimulatorProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl.realtime", *self.args],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            # Its own process group: a Ctrl-C at the terminal reaches the companion only, whose
            # supervisor then stops the flight in the simulator that is still running.
            start_new_session=True,
        )
        return self

    def log_tail(self, lines: int = 15) -> str:
        text = self.log_path.read_text(errors="replace") if self.log_path.exists() else ""
        return "\n".join(text.splitlines()[-lines:])

    def wait_for_file(self, path: Path, timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if path.exists():
                return json.loads(path.read_text())
            if self.proc is not None and self.proc.poll() is not None:
                raise VlflyError(
                    f"the simulator exited with code {self.proc.returncode}:\n{self.log_tail()}"
                )
            time.sleep(0.05)
        raise VlflyError(
            f"the simulator did not start within {timeout_s:.0f} s:\n{self.log_tail()}"
        )

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


def _save_camera_samples(camera_log: CameraLog, path: Path) -> None:
    if not camera_log.samples:
        return
    import numpy as np
    from PIL import Image

    strip = np.concatenate([f.image_rgb for f in camera_log.samples], axis=1)
    Image.fromarray(strip).save(path)


def _vlfly_navigator(
    profile: MissionProfile,
    sitl: SitlConfig,
    scenario: str,
    seed: int,
    scene: dict[str, Any],
    route: Path | None = None,
    goal_item: str | None = None,
) -> Navigator:
    """The camera-only navigator over ``route`` (a folder: the grounded one of a route pool),
    or over a route recorded now with the lockstep expert (same layout and camera). The goal
    position is given for the report only, never to steer."""
    if route is not None:
        from companion.control.route import load_route

        images = load_route(route).images
    else:
        from sitl.eval.vlfly_method import record_route
        from sitl.world import generate_layout

        images, _ = record_route(generate_layout(scenario, seed, sitl.goals), sitl_camera(sitl))
    navigator = build_vlfly_navigator(profile, images)
    goals = scene.get("goals_local_ne") or {}
    goal_ne = goals.get(goal_item) or scene["goal_local_ne"]
    navigator.goal_position = PositionNed(*goal_ne, 0.0)
    return navigator


def _layout_for(layout: dict[str, Any], goal_item: str) -> dict[str, Any]:
    """The scene's layout as flown to ``goal_item`` (one of a multi-goal layout's goals)."""
    from sitl.world import Layout

    return Layout.from_dict(layout).with_goal(goal_item).to_dict()


def sitl_camera(sitl: SitlConfig) -> Any:
    from sitl.world import CameraConfig

    return CameraConfig(sitl.camera_width, sitl.camera_height, sitl.camera_fov_deg)


def grounded_route(grounding: GroundingOutcome | None) -> Path | None:
    """The route folder a grounding over a route pool chose (None: an image pool, or none)."""
    if grounding is None or grounding.ranking.best.route is None:
        return None
    return grounding.ranking.best.path.parent


def record_scene_routes(profile_path: Path, out_dir: Path, scenario: str | None,
                        seed: int | None) -> Path | None:  # fmt: skip
    """For a multi-goal scene (`sitl.goals` > 1): a route to every candidate goal, recorded by
    the lockstep expert in the same layout and camera, as the pool grounding chooses from.
    None for a single-goal scene (the demo grounds over the profile's pool)."""
    from sitl.expert_routes import record_pool_in_sim

    profile = load_profile(profile_path)
    sitl = profile.sitl or SitlConfig()
    if sitl.goals <= 1:
        return None
    scenario, seed = scenario or sitl.scenario, sitl.seed if seed is None else seed
    routes = out_dir / "routes"
    if routes.is_dir():  # the demo's own output from an earlier run: recorded afresh
        shutil.rmtree(routes)
    return record_pool_in_sim(scenario, seed, sitl.goals, routes,
                              camera=sitl_camera(sitl))  # fmt: skip


def _planner_report(navigator: Navigator) -> dict[str, Any]:
    stats = getattr(navigator, "planning_stats", None)
    if stats is None:
        return {"type": "goal_seeker"}
    route, trace = navigator.route, getattr(navigator, "route_trace", [])
    return {
        "type": "vint",
        "route_nodes": len(route),
        "goal_threshold": route.arrival_threshold,
        **stats(),
        "route_trace": trace,
    }


def run_demo(
    profile_path: Path,
    out_dir: Path,
    json_path: Path | None = None,
    scenario: str | None = None,
    seed: int | None = None,
    gcs_port: int = 14550,
    grounding: GroundingOutcome | None = None,
    planner: str | None = None,
    progress: Callable[[str], None] | None = None,
    follow: str | None = None,
    pose_source: str = "estimate",
) -> dict[str, Any]:
    """Start the simulator, fly the mission, write the report; returns the report dict.

    ``planner`` ("goal_seeker" / "vint") overrides the profile's `planner.type`. ``follow`` (a
    MAVLink URL) flies against an autopilot the user started (a real PX4 or ArduCopter SITL):
    the simulator emulates none and renders the camera at that autopilot's pose read there
    (`sitl.pose_follow`; ``pose_source`` "estimate" or "truth"), and the companion connects
    to it as the profile says.
    """
    profile = load_profile(profile_path)
    if planner == "vint" and profile.planner.type != "vint":
        profile = profile.model_copy(update={"planner": VintPlannerConfig(type="vint")})
    elif planner == "goal_seeker":
        seeker = GoalSeekerPlannerConfig(type="goal_seeker")
        profile = profile.model_copy(update={"planner": seeker})
    sitl = profile.sitl or SitlConfig()
    scenario, seed = scenario or sitl.scenario, sitl.seed if seed is None else seed
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("scene.json", "sim_summary.json", "camera.sdp"):
        (out_dir / stale).unlink(missing_ok=True)
    scene_path, summary_path = out_dir / "scene.json", out_dir / "sim_summary.json"
    sdp_path = out_dir / "camera.sdp"
    args = [
        "--vehicle", sim_vehicle(profile), "--scenario", scenario, "--seed", str(seed),
        "--goals", str(sitl.goals),
        "--scene-json", str(scene_path), "--summary-json", str(summary_path),
        "--camera-width", str(sitl.camera_width), "--camera-height", str(sitl.camera_height),
        "--camera-fov", str(sitl.camera_fov_deg), "--camera-fps", str(sitl.camera_fps),
    ]  # fmt: skip
    if follow is not None:
        if profile.vehicle.type == "tello":
            raise ConfigError("--follow renders at a MAVLink autopilot's pose: not for a Tello")
        args += ["--follow", follow, "--follow-timeout", str(FOLLOW_TIMEOUT_S)]
        args += ["--pose-source", pose_source]
    else:
        args += sim_link_args(profile, gcs_port)
    if profile.camera.type == "rtp":
        args += ["--video-port", str(profile.camera.port), "--sdp", str(sdp_path)]
    elif profile.camera.type == "tello":
        args += ["--video-port", str(profile.camera.port)]
    else:
        args += ["--video-port", "0"]
    started = time.monotonic()
    with SimulatorProcess(args, out_dir / "sim.log") as sim:
        # Following, the scene is written once the autopilot's first pose at rest is in.
        scene = sim.wait_for_file(scene_path, timeout_s=60 + (FOLLOW_TIMEOUT_S if follow else 0))
        goal_item = scene["layout"]["goal_item"]
        route = grounded_route(grounding)
        if route is not None:  # grounded over the scene's route pool: fly the chosen route
            goal_item = route.name.replace("_", " ")
        elif grounding is not None and grounding.item != goal_item:
            raise VlflyError(
                f"the instruction {grounding.instruction!r} grounds to {grounding.item!r}, but "
                f"this scenario's goal shows {goal_item!r}: not flying (choose another --seed "
                "or instruction)"
            )
        if profile.planner.type == "vint":
            navigator = _vlfly_navigator(profile, sitl, scenario, seed, scene, route, goal_item)
            plan = f"following a recorded route of {len(navigator.route)} images by camera"
        else:
            waypoints = [tuple(p) for p in scene["reference_path_local_ne"][1:]]
            waypoints = waypoints or [tuple(scene["goal_local_ne"])]
            navigator = build_goal_seeker(profile, waypoints)
            plan = f"flying {len(waypoints)} waypoint(s)"
        goal_ne = (scene.get("goals_local_ne") or {}).get(goal_item) or scene["goal_local_ne"]
        among = f" (one of {sitl.goals} goals)" if sitl.goals > 1 else ""
        print(
            f"simulator up: {profile.vehicle.type} {scenario} seed {seed}, goal "
            f"'{goal_item}'{among} {math.hypot(*goal_ne):.1f} m away; {plan}",
            flush=True,
        )
        result, camera_log = asyncio.run(
            fly_mission(
                profile,
                navigator,
                sdp_path=sdp_path if scene.get("video") and profile.camera.type == "rtp" else None,
                progress=progress,
                goal=grounding.goal_summary() if grounding else None,
                recording=out_dir / "flight.mcap",
            )
        )
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    home = scene["home_world_ned"]
    layout = _layout_for(scene["layout"], goal_item)
    report: dict[str, Any] = {
        **result.summary(),
        "collisions": summary.get("collisions"),
        "scenario": scenario,
        "seed": seed,
        "vehicle": profile.vehicle.type,
        "goal_item": goal_item,
        "shortest_path_m": layout["shortest_path_m"],
        "wall_time_s": time.monotonic() - started,
        "camera": camera_log.summary() if camera_log else None,
        "grounding": grounding.to_dict(top_k=5) if grounding else None,
        "item": grounding.item if grounding else None,
        "probability": grounding.ranking.best.p if grounding else None,
        "goals": sitl.goals,
        "planner": _planner_report(navigator),
        "simulator": {
            k: summary[k]
            for k in ("sim_time_s", "autopilot_stats", "video", "pose_link", "pose_age_ms")
            if k in summary
        },
    }
    # A camera-only navigator decides "arrived" itself; success is judged on the truth, where
    # it arrived (the landing that follows may drift a little).
    arrived_near = result.arrival_distance_m <= profile.mission.success_radius_m
    if result.outcome == "reached" and not arrived_near:
        report["outcome"] = "arrived_off_goal"
    report["reached_goal"] = result.outcome == "reached" and arrived_near
    yaw0 = scene.get("local_frame_yaw_rad", 0.0)
    c, s = math.cos(yaw0), math.sin(yaw0)
    track_world = [
        (home[0] + c * p.north_m - s * p.east_m, home[1] + s * p.north_m + c * p.east_m)
        for p in result.track
    ]
    plot_trajectory(
        out_dir / "trajectory.png",
        title=f"{profile.vehicle.type} SITL, {scenario} seed {seed}: {result.outcome}, "
        f"{report['collisions']} collision(s)",
        track_world_ne=track_world,
        goal_world_ne=(layout["goal_north_m"], layout["goal_east_m"]),
        start_world_ne=(layout["start_north_m"], layout["start_east_m"]),
        scene=layout,
        truth_world_ne=[(p[1], p[2]) for p in summary.get("track_world", [])],
        collisions_world_ne=summary.get("collision_points_world_ne", []),
        success_radius_m=profile.mission.success_radius_m,
    )
    if camera_log:
        _save_camera_samples(camera_log, out_dir / "camera.png")
    write_json(out_dir / "report.json", report)
    if json_path is not None:
        write_json(json_path, report)
    return report


def _format_planner(planner: dict[str, Any]) -> str:
    if planner.get("type") != "vint":
        return "goal_seeker (reference path from telemetry)"
    return (
        f"vint: {planner['plans']} plans at {planner['plan_rate_hz']} Hz (latency p50 "
        f"{planner['plan_latency_p50_ms']} ms) over {planner['route_nodes']} route images, "
        f"{planner['stale_frames']} stale frames, {planner['planner_errors']} errors; goal "
        f"image's nearest predicted distance {planner.get('min_goal_distance')} (arrival below "
        f"{planner.get('goal_threshold')}); arrival: {planner.get('arrival') or 'none'}"
        + _format_scan(planner.get("takeoff_scan_s"))
    )


def _format_scan(seconds: float | None) -> str:
    """The take-off scan's part of the planner line ('' when the profile turned it off)."""
    return "" if seconds is None else f"; take-off scan {seconds:.1f} s"


def _metres(value: float, missing: str) -> str:
    return missing if value is None or not math.isfinite(value) else f"{value:.2f} m"


def _format_failsafe(failsafe: dict[str, Any]) -> str:
    timeline = failsafe.get("timeline") or []
    steps = " -> ".join(f"{t['state']}/{t['action']}" for t in timeline) or "nominal throughout"
    return f"{failsafe.get('end') or 'no end recorded'}; {steps}"


def format_report(report: dict[str, Any], out_dir: Path) -> str:
    camera = report.get("camera") or {}
    rows = [
        ("outcome", report["outcome"]),
        ("reached goal", report["reached_goal"]),
        ("arrival distance", _metres(report["arrival_distance_m"], "never arrived")),
        ("final distance", f"{report['final_distance_m']:.2f} m (after landing)"),
        ("failsafe", _format_failsafe(report.get("failsafe") or {})),
        ("path length", f"{report['path_length_m']:.2f} m"),
        ("shortest path", f"{report['shortest_path_m']:.2f} m"),
        ("collisions", report["collisions"]),
        ("setpoint rate", f"{report['setpoint_rate_hz']:.1f} Hz"),
        ("mission time", f"{report['duration_s']:.1f} s"),
        ("camera frames", f"{camera.get('frames')} (age p50 {camera.get('frame_age_p50_ms')} ms)"),
        ("planner", _format_planner(report.get("planner") or {})),
        ("plot", out_dir / "trajectory.png"),
        ("report", out_dir / "report.json"),
    ]  # fmt: skip
    if report.get("mcap"):
        rows.append(("recording", f"{report['mcap']} (vlfly replay / vlfly report; Foxglove)"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)
