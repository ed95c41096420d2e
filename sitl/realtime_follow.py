"""`vlfly sim --follow URL`: the world and camera at an external autopilot's pose.

The run loop of pose following (`sitl.pose_follow` has the link, the clock and the frames): no
emulated autopilot and no physics here; a real PX4 or ArduCopter SITL flies, this process
reads its pose, checks the vehicle against the scene, renders the camera at the pose's time
and streams it as `vlfly sim` does (H.264 over RTP), and writes the same scene file and
ground-truth summary, plus the pose link's own figures (rate, pose age per frame).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time

from sitl.pose_follow import POSE_SOURCES, MavlinkPoseLink, Pose, PoseAnchor, percentile
from sitl.sim_output import (
    GroundTruthRecorder,
    finish_run,
    run_summary,
    scene_description,
    write_json_atomic,
)
from sitl.world import CameraConfig, World

log = logging.getLogger("sitl.realtime")

AT_REST_M_S = 0.2  # the anchoring pose must be this still: the vehicle is on its start
SETTLE_S = 3.0  # ... and its estimate must have stayed within these for this long
SETTLED_M = 0.05
SETTLED_RAD = 0.02


def add_follow_arguments(ap: argparse.ArgumentParser) -> None:
    group = ap.add_argument_group("pose following (an external autopilot flies)")
    group.add_argument(
        "--follow",
        metavar="URL",
        help="render at a real SITL autopilot's pose read from this MAVLink URL (e.g. "
        "udpin:0.0.0.0:19410, PX4 SIH's display link; tcp:127.0.0.1:5763, an ArduCopter "
        "SERIALn) instead of emulating one; see docs/simulator.md",
    )
    group.add_argument(
        "--pose-rate",
        type=float,
        default=100.0,
        help="LOCAL_POSITION_NED and ATTITUDE rate asked, Hz (PX4 SIH under load: pose age "
        "p95 47 ms at 50 Hz, 40 ms at 100 Hz)",
    )
    group.add_argument(
        "--pose-source",
        choices=POSE_SOURCES,
        default="estimate",
        help="estimate: LOCAL_POSITION_NED + ATTITUDE (what the autopilot believes); truth: "
        "HIL_STATE_QUATERNION, the simulator's own state (PX4 SIH's display link sends it), "
        "where the camera physically is",
    )
    group.add_argument(
        "--follow-timeout",
        type=float,
        default=120.0,
        help="s to wait for the autopilot's pose to settle at rest (its start)",
    )


def _wait_for_settled_pose(
    link: MavlinkPoseLink, timeout_s: float, stop: threading.Event, settle_s: float = SETTLE_S
) -> Pose | None:
    """The first pose after ``settle_s`` of the vehicle at rest with a still estimate.

    Why still: a real autopilot's local position moves for a while after boot with the vehicle
    on the ground (PX4 SIH: about 2.5 m in the 3 s after "Ready for takeoff", 0.3 m after 10 s;
    `../shared/sitl-bin/README.md`). Anchored earlier, the layout would be that far off.
    """
    deadline = time.monotonic() + timeout_s
    window: list[Pose] = []
    last: Pose | None = None
    while not stop.is_set() and time.monotonic() < deadline:
        pose = link.wait_for_pose(0.5, newer_than=last)
        if pose is None:
            continue
        last = pose
        if math.hypot(*pose.velocity_ned) > AT_REST_M_S:
            window.clear()
            continue
        window.append(pose)
        window = [p for p in window if p.boot_time_s >= pose.boot_time_s - settle_s]
        first = window[0]
        moved = math.dist(first.local_ned, pose.local_ned)
        turned = abs(math.remainder(pose.yaw_rad - first.yaw_rad, 2 * math.pi))
        if moved > SETTLED_M or turned > SETTLED_RAD:
            window = [pose]
        elif pose.boot_time_s - first.boot_time_s >= settle_s * 0.95:
            return pose
    return None


def run_following(
    args: argparse.Namespace, world: World, recorder: GroundTruthRecorder, camera: CameraConfig
) -> int:
    """Follow, render and stream until SIGINT/SIGTERM or ``--duration``; 0 on a clean stop."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        link = MavlinkPoseLink(args.follow, rate_hz=args.pose_rate, source=args.pose_source).start()
    except (OSError, ValueError) as error:
        print(f"error: cannot open the pose link {args.follow!r}: {error}", file=sys.stderr)
        world.close()
        return 2
    layout = world.layout
    print(f"following {args.follow}: waiting for the autopilot's pose to settle", flush=True)
    first = _wait_for_settled_pose(link, args.follow_timeout, stop)
    if first is None:
        seen = link.stats.positions
        print(
            f"error: no settled pose from {args.follow} within {args.follow_timeout:.0f} s "
            f"({seen} LOCAL_POSITION_NED seen): is the autopilot running, and this its port?",
            file=sys.stderr,
        )
        link.close()
        world.close()
        return 2
    anchor = PoseAnchor.at_start(first, layout.start_ned, layout.start_yaw_rad)
    boot0 = first.boot_time_s

    def place(pose: Pose):
        position, yaw = anchor.world_pose(pose)
        since_s = pose.boot_time_s - boot0
        return world.follow_pose(position, yaw, since_s, anchor.world_velocity(pose))

    place(first)
    streamer = None
    if args.video_port:
        from sitl.video import RtpH264Streamer  # PyAV loads only when video is on

        streamer = RtpH264Streamer(
            args.video_host, args.video_port, camera.width, camera.height, args.camera_fps,
            sdp_path=args.sdp,
        )  # fmt: skip
    if args.scene_json:
        video = None
        if streamer is not None:
            sdp = str(args.sdp) if args.sdp else None
            video = {"host": args.video_host, "port": args.video_port, "sdp": sdp}
        scene = scene_description(args, world, video, anchor.yaw_offset_rad)
        scene["follow"] = {"url": args.follow, "local_origin_ned": list(anchor.local_origin_ned)}
        write_json_atomic(args.scene_json, scene)
    print(
        f"READY follow {args.follow} scenario={args.scenario} seed={args.seed} "
        f"goal={layout.goal_item!r} at N{layout.goal_north_m:.1f} E{layout.goal_east_m:.1f}",
        flush=True,
    )
    ages_ms: list[float] = []
    render_ms: list[float] = []
    frame_period = 1.0 / args.camera_fps
    next_frame = time.monotonic()
    started = time.monotonic()
    last = first
    try:
        while not stop.is_set():
            if args.duration is not None and time.monotonic() - started >= args.duration:
                break
            pose = link.wait_for_pose(min(frame_period, 2.0 / args.pose_rate), newer_than=last)
            if pose is not None:
                last = pose
                result = place(pose)
                recorder.sample(world.state.time_s, result.new_collision)
                if result.new_collision:
                    st = world.state
                    log.warning(
                        "SIM: collision %d at N%.1f E%.1f (the autopilot flies on: it cannot "
                        "see the scene)", result.collisions, st.position_ned[0],
                        st.position_ned[1],
                    )  # fmt: skip
            now = time.monotonic()
            # A frame is rendered right after a new pose arrives (the camera triggers on the
            # pose), or with the last one when poses stop (the stream goes on, its age shows).
            fresh = pose is not None or now - next_frame > 2.0 / args.pose_rate
            if streamer is not None and now >= next_frame and fresh:
                next_frame = max(next_frame + frame_period, now - frame_period)
                # The age when the camera "exposes" (the render starts); rendering and
                # encoding come after, as a real camera's readout does, and the companion
                # measures that part itself from the frame's capture time.
                ages_ms.append((time.time() - last.wall_time_s) * 1000.0)
                rendered_at = time.monotonic()
                image = world.render()
                render_ms.append((time.monotonic() - rendered_at) * 1000.0)
                streamer.send(image, last.wall_time_s)  # the frame carries its pose's time
    finally:
        video = None
        if streamer is not None:
            video = {"frames_sent": streamer.frames_sent, "frames_dropped": streamer.frames_dropped}
        summary = run_summary(args, world, recorder, started, video)
        summary["vehicle"] = "external"
        summary["pose_link"] = {
            "url": args.follow,
            **link.stats.as_dict(),
            "rate_asked_hz": args.pose_rate,
            "source": args.pose_source,
            "position_rate_hz": round(link.measured_rate_hz(32), 1),
            "attitude_rate_hz": round(link.measured_rate_hz(30), 1),
            "truth_rate_hz": round(link.measured_rate_hz(115), 1),
        }
        summary["pose_age_ms"] = {
            "frames": len(ages_ms),
            "p50": percentile(ages_ms, 50),
            "p95": percentile(ages_ms, 95),
            "max": max(ages_ms) if ages_ms else None,
            "render_p50": percentile(render_ms, 50),
        }
        if streamer is not None:
            streamer.close()
        link.close()
        world.close()
        finish_run(args, summary)
    return 0
