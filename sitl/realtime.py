"""`vlfly sim`: the MuJoCo world, an emulated autopilot and the camera stream, in real time.

One process, one thread for the world (MuJoCo's GL context belongs to the thread that made
it): physics at 200 Hz, the autopilot at 100 Hz, the camera rendered at its frame rate and
handed to the H.264/RTP encoder thread. Towards the companion it looks like the real SITL of
that autopilot (ports and behaviour in sitl/autopilot/), plus video on UDP 5600. With
`--vehicle tello` it is an emulated Tello instead (sitl/tello/): SDK commands on UDP 8889,
state to the client's 8890 and, after `streamon`, raw H.264 to its 11111.

Writes, when asked, the scene description (JSON) once the sockets are open, and a summary with
the simulator's ground truth (collisions, track) on exit (SIGINT/SIGTERM or --duration).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from companion.vehicle.tello_protocol import COMMAND_PORT, STATE_PORT, VIDEO_PORT
from sitl.autopilot.runner import (
    VEHICLES,
    add_fault_arguments,
    build_autopilot,
    parse_param,
    run_forever,
    signing_key_from,
)
from sitl.autopilot.transport import LinkSpec
from sitl.realtime_follow import add_follow_arguments
from sitl.sim_output import (
    GroundTruthRecorder,
    finish_run,
    run_summary,
    scene_description,
    write_json_atomic,
)
from sitl.tello.drone import EmulatedTello
from sitl.tello.server import TelloServer
from sitl.world import SCENARIOS, CameraConfig, World, generate_layout

log = logging.getLogger("sitl.realtime")

SEVERITY_WARNING = 4


class SimulatedVehicle:
    """Adapts `World` for the runner: steps physics and reports new collisions."""

    def __init__(self, world: World, on_collision) -> None:
        self.world = world
        self.on_collision = on_collision

    @property
    def state(self):
        return self.world.state

    def set_velocity_target_ned(self, north, east, down, yaw_rate) -> None:
        self.world.set_velocity_target_ned(north, east, down, yaw_rate)

    def set_velocity_target_body(self, forward, right, down, yaw_rate) -> None:
        self.world.set_velocity_target_body(forward, right, down, yaw_rate)

    def place(self, position_ned, yaw_rad):
        return self.world.place(position_ned, yaw_rad)

    def step(self, dt_s: float) -> None:
        result = self.world.step(dt_s)
        if result.new_collision:
            self.on_collision(result)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="vlfly sim", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", choices=(*VEHICLES, "tello"), default="px4")
    ap.add_argument("--scenario", choices=SCENARIOS, default="box")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--goals", type=int, default=1, help="candidate goal panels in the room (1-5)")
    ap.add_argument(
        "--link",
        action="append",
        type=LinkSpec.parse,
        help="replace the default MAVLink links: udp:LISTEN[:HOST:PORT][@profile] "
        "or tcp:PORT[@profile]; repeatable (see python -m sitl.autopilot --help)",
    )
    ap.add_argument("--tello-host", default="127.0.0.1", help="tello: address to listen on")
    ap.add_argument("--tello-command-port", type=int, default=COMMAND_PORT, help="0: any free")
    ap.add_argument("--tello-state-port", type=int, default=STATE_PORT, help="the client's")
    ap.add_argument("--tello-battery", type=float, default=100.0, help="battery at start, %%")
    ap.add_argument("--system-id", type=int, default=1)
    ap.add_argument(
        "--param", action="append", type=parse_param, default=[], help="autopilot NAME=VALUE"
    )
    ap.add_argument("--camera-width", type=int, default=160)
    ap.add_argument("--camera-height", type=int, default=120)
    ap.add_argument("--camera-fov", type=float, default=82.6, help="horizontal, degrees")
    ap.add_argument("--camera-fps", type=float, default=15.0)
    ap.add_argument("--video-host", default="127.0.0.1")
    ap.add_argument(
        "--video-port",
        type=int,
        default=None,
        help="0 disables video; default 5600 (RTP), for a Tello 11111 (raw H.264 to the client)",
    )
    ap.add_argument("--sdp", type=Path, default=None, help="write the stream's SDP here")
    ap.add_argument(
        "--scene-json",
        type=Path,
        default=None,
        help="write the scene (layout, home) here once the sockets are open",
    )
    ap.add_argument(
        "--summary-json",
        type=Path,
        default=None,
        help="write ground truth (collisions, track) here on exit",
    )
    ap.add_argument("--duration", type=float, default=None, help="exit after this many s")
    ap.add_argument("--log-level", default="WARNING")
    add_fault_arguments(ap)
    add_follow_arguments(ap)
    args = ap.parse_args(argv)
    if args.follow and args.vehicle == "tello":
        ap.error("--follow renders at a MAVLink autopilot's pose: it does not take --vehicle tello")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.video_port is None:
        args.video_port = VIDEO_PORT if args.vehicle == "tello" else 5600
    logging.basicConfig(
        level=args.log_level.upper(),
        stream=sys.stderr,
        format="%(asctime)s sim %(levelname)s %(message)s",
    )
    camera = CameraConfig(args.camera_width, args.camera_height, args.camera_fov)
    layout = generate_layout(args.scenario, args.seed, args.goals) if args.goals > 1 else None
    world = World(
        args.scenario, args.seed, camera=camera if args.video_port else None, layout=layout
    )
    layout = world.layout
    # Start on the floor at the layout's start pose, facing its start yaw.
    recorder = GroundTruthRecorder(world)
    autopilot = None

    def on_collision(result) -> None:
        st = world.state
        recorder.sample(st.time_s, True)
        north, east = st.position_ned[0], st.position_ned[1]
        text = f"SIM: collision {result.collisions} at N{north:.1f} E{east:.1f}"
        log.warning(text)
        if autopilot is not None:
            autopilot.send_statustext(SEVERITY_WARNING, text)

    if args.follow:
        from sitl.realtime_follow import run_following

        return run_following(args, world, recorder, camera)
    vehicle = SimulatedVehicle(world, on_collision)
    if args.vehicle == "tello":
        return _run_tello(args, world, vehicle, recorder, camera)
    try:
        autopilot = build_autopilot(
            args.vehicle,
            vehicle,
            args.link,
            system_id=args.system_id,
            params=dict(args.param),
            origin_offset_ned=args.origin_offset,
            record_path=args.record,
            signing_key=signing_key_from(args.signing_key),
        )
    except (OSError, ValueError) as error:
        print(f"error: cannot start the {args.vehicle} autopilot: {error}", file=sys.stderr)
        world.close()
        return 2

    streamer = None
    if args.video_port:
        from sitl.video import RtpH264Streamer  # PyAV loads only when video is on

        streamer = RtpH264Streamer(
            args.video_host,
            args.video_port,
            camera.width,
            camera.height,
            args.camera_fps,
            sdp_path=args.sdp,
        )
    if args.scene_json:
        video = None
        if streamer is not None:
            sdp = str(args.sdp) if args.sdp else None
            video = {"host": args.video_host, "port": args.video_port, "sdp": sdp}
        write_json_atomic(args.scene_json, scene_description(args, world, video))
    print(
        f"READY {args.vehicle} scenario={args.scenario} seed={args.seed} "
        f"goal={layout.goal_item!r} at N{layout.goal_north_m:.1f} E{layout.goal_east_m:.1f}",
        flush=True,
    )

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    frame_period = 1.0 / args.camera_fps
    next_frame = [time.monotonic()]

    def on_tick(now_s: float) -> None:
        recorder.sample(world.state.time_s, False)
        if streamer is not None and now_s >= next_frame[0]:
            next_frame[0] = max(next_frame[0] + frame_period, now_s - frame_period)
            exposure_time_s = time.time()  # a camera stamps the exposure, not the readout
            streamer.send(world.render(), exposure_time_s)

    started = time.monotonic()
    try:
        run_forever(autopilot, vehicle, duration_s=args.duration, stop=stop, on_tick=on_tick)
    finally:
        stats = autopilot.stats
        video = None
        if streamer is not None:
            video = {"frames_sent": streamer.frames_sent, "frames_dropped": streamer.frames_dropped}
        summary = run_summary(args, world, recorder, started, video)
        summary["autopilot_stats"] = stats.as_dict() if hasattr(stats, "as_dict") else vars(stats)
        if streamer is not None:
            streamer.close()
        autopilot.close()
        world.close()
        finish_run(args, summary)
    return 0


def _run_tello(
    args: argparse.Namespace,
    world: World,
    vehicle: SimulatedVehicle,
    recorder: GroundTruthRecorder,
    camera: CameraConfig,
) -> int:
    """The emulated Tello flying the world's body; video starts on `streamon`, towards the
    client that sent it (as the drone does), and stops on `streamoff`."""
    drone = EmulatedTello(battery_pct=args.tello_battery, body=vehicle)
    try:
        server = TelloServer(drone, args.tello_host, args.tello_command_port, args.tello_state_port)
    except OSError as error:
        print(f"error: cannot start the emulated Tello: {error}", file=sys.stderr)
        world.close()
        return 2
    video = {"port": args.video_port, "format": "raw-h264"} if args.video_port else None
    if args.scene_json:
        scene = scene_description(args, world, video, drone.power_on_yaw_rad)
        scene["tello"] = {"command_port": server.command_port, "state_port": server.state_port}
        write_json_atomic(args.scene_json, scene)
    layout = world.layout
    print(
        f"READY tello scenario={args.scenario} seed={args.seed} command_port="
        f"{server.command_port} goal={layout.goal_item!r} at N{layout.goal_north_m:.1f} "
        f"E{layout.goal_east_m:.1f}",
        flush=True,
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    streamer = None
    frames_sent = frames_dropped = 0
    frame_period = 1.0 / args.camera_fps
    next_frame = time.monotonic()
    started = time.monotonic()
    try:
        while not stop.is_set():
            if args.duration is not None and time.monotonic() - started >= args.duration:
                break
            server.poll()
            recorder.sample(world.state.time_s, False)
            now = time.monotonic()
            wanted = bool(args.video_port) and drone.streaming and server.client is not None
            if wanted and streamer is None:
                from sitl.video import RawH264UdpStreamer  # PyAV loads only when video is on

                streamer = RawH264UdpStreamer(
                    server.client[0], args.video_port, camera.width, camera.height, args.camera_fps
                )
            elif not wanted and streamer is not None:
                frames_sent += streamer.frames_sent
                frames_dropped += streamer.frames_dropped
                streamer.close()
                streamer = None
            if streamer is not None and now >= next_frame:
                next_frame = max(next_frame + frame_period, now - frame_period)
                streamer.send(world.render(), time.time())
    finally:
        if streamer is not None:
            frames_sent += streamer.frames_sent
            frames_dropped += streamer.frames_dropped
            streamer.close()
        server.close()
        video = {"frames_sent": frames_sent, "frames_dropped": frames_dropped}
        summary = run_summary(args, world, recorder, started, video)
        summary["tello_stats"] = server.summary()
        world.close()
        finish_run(args, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
