"""The Tello paths: video frame age (raw H.264 over UDP) and the `rc` stick stream's timing.

    python bench/bench_tello.py [--seconds 10] [--json out.json]

Frame age: a sender process (`python -m sitl.video --raw`, the test pattern, or the simulator
with `--vehicle tello`, MuJoCo render stamped at render start) sends raw H.264 in Tello-sized
datagrams; `TelloVideoSource` decodes each frame when its last datagram arrives. Age = decoded
time - capture time (from the SEI), so it covers encode, send, receive, decode and RGB
conversion. The real Tello adds its own encoder and Wi-Fi, which no emulator has.

`rc` stream: `TelloVehicle` + `SetpointStreamer` at 20 Hz towards an emulated Tello in another
process that timestamps every `rc` datagram on arrival; idle, and with a planner stand-in
(numpy matmuls in a worker thread, which release the GIL like torch does) beside it. Reported:
rate achieved at the drone and |interval - period| p50 / p99. Goal: p99 < 5 ms, as for MAVLink.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the stand-in is one worker thread

import argparse
import asyncio
import json
import multiprocessing as mp
import platform
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from stream_stats import interval_stats, numpy_work  # noqa: E402

from companion.camera.tello_video import TelloVideoSource  # noqa: E402
from companion.streamer import SetpointStreamer  # noqa: E402
from companion.types import VelocityCommand  # noqa: E402
from companion.vehicle.tello import TelloVehicle  # noqa: E402

GOAL_FRAME_P50_MS = 60.0
GOAL_RC_P99_MS = 5.0


# --- frame age -------------------------------------------------------------------------------


def _sender(kind: str, port: int, width: int, height: int, fps: float, seconds: float):
    if kind == "pattern":
        cmd = [sys.executable, "-m", "sitl.video", "--raw", "--port", str(port)]
        cmd += ["--width", str(width), "--height", str(height), "--fps", str(fps)]
        return [*cmd, "--seconds", str(seconds + 3)]
    cmd = [sys.executable, "-m", "sitl.realtime", "--vehicle", "tello", "--video-port", str(port)]
    cmd += ["--tello-command-port", "0", "--tello-state-port", "9"]
    cmd += ["--camera-width", str(width), "--camera-height", str(height)]
    return [*cmd, "--camera-fps", str(fps), "--duration", str(seconds + 10)]


async def frame_age(kind: str, width: int, height: int, fps: float, seconds: float) -> dict:
    ages: list[float] = []
    async with TelloVideoSource(0, bind_host="127.0.0.1") as source:
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        cmd = _sender(kind, source.port, width, height, fps, seconds)
        proc = await asyncio.create_subprocess_exec(
            *cmd, cwd=REPO, env=env, stdout=asyncio.subprocess.PIPE
        )
        try:
            if kind == "simulator":  # the emulated Tello streams after `command`, `streamon`
                line = (await proc.stdout.readline()).decode()
                command_port = int(line.split("command_port=")[1].split()[0])
                await asyncio.to_thread(_streamon, command_port)
            await source.wait_first_frame(timeout_s=20)
            await asyncio.sleep(0.5)  # past start-up
            start = time.monotonic()
            async for frame in source.frames(timeout_s=5):
                ages.append(frame.age_s * 1e3)
                if time.monotonic() - start >= seconds:
                    break
            elapsed = time.monotonic() - start
        finally:
            proc.kill()
            await proc.wait()
        stats = source.stats
    a = np.asarray(ages)
    return {
        "source": kind,
        "resolution": f"{width}x{height}",
        "fps_target": fps,
        "fps_received": round(len(a) / elapsed, 2),
        "age_p50_ms": round(float(np.percentile(a, 50)), 2),
        "age_p99_ms": round(float(np.percentile(a, 99)), 2),
        "age_max_ms": round(float(a.max()), 2),
        "frames_skipped": stats.frames_skipped,
        "decode_errors": stats.decode_errors,
        "datagrams": stats.packets_received,
    }


def _streamon(command_port: int) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(2.0)
        for text in (b"command", b"streamon"):
            sock.sendto(text, ("127.0.0.1", command_port))
            assert sock.recv(64) == b"ok"


# --- rc stream -------------------------------------------------------------------------------


def drone_main(conn: Any, state_port: int, seconds_max: float) -> None:
    """An emulated Tello that notes when each `rc` datagram arrives."""
    from sitl.tello.drone import EmulatedTello
    from sitl.tello.server import TelloServer

    drone = EmulatedTello()
    arrivals: list[float] = []
    answer = drone.command

    def noted(data: bytes, now_s: float) -> bytes | None:
        if data.startswith(b"rc "):
            arrivals.append(time.monotonic())
        return answer(data, now_s)

    drone.command = noted  # type: ignore[method-assign]
    server = TelloServer(drone, "127.0.0.1", 0, state_port)
    conn.send(server.command_port)
    start = time.monotonic()
    while time.monotonic() - start < seconds_max and not conn.poll():
        server.poll()  # its own 5 ms tick; select wakes at once on a datagram
    server.close()
    conn.send(arrivals)


def _load(stop: threading.Event) -> None:
    while not stop.is_set():
        numpy_work(20)


async def rc_stream(load: bool, seconds: float, rate_hz: float = 20.0) -> dict:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        state_port = s.getsockname()[1]
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=drone_main, args=(child, state_port, seconds + 30))
    proc.start()
    command_port = parent.recv()
    stop = threading.Event()
    worker = threading.Thread(target=_load, args=(stop,), daemon=True) if load else None
    vehicle = TelloVehicle("127.0.0.1", command_port=command_port, state_port=state_port,
                           bind_host="127.0.0.1")  # fmt: skip
    try:
        async with vehicle:
            await vehicle.arm()
            await vehicle.takeoff(1.0)
            await vehicle.start_velocity_control()
            if worker is not None:
                worker.start()
            async with SetpointStreamer(vehicle, rate_hz=rate_hz) as streamer:
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    streamer.set(VelocityCommand(0.2, 0.0, 0.0, 0.1, time.monotonic()))
                    await asyncio.sleep(0.05)
            sender = streamer.stats
            stop.set()
            await vehicle.land()
    finally:
        stop.set()
        parent.send("stop")
        arrivals = parent.recv()
        proc.join(10)
    # Only the streamer's stretch: from the first rc to the last.
    return {
        "load": "numpy worker" if load else "idle",
        "rate_hz": rate_hz,
        **interval_stats(arrivals, 1.0 / rate_hz, digits=3),
        # The same at the sender, to tell the companion's timing from the receiver's.
        "sender_interval_error_p99_ms": round(sender.interval_error_p99_s * 1e3, 3),
        "sender_achieved_rate_hz": round(sender.achieved_rate_hz, 2),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per configuration")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()

    video = [
        asyncio.run(frame_age("pattern", 320, 240, 30.0, args.seconds)),
        asyncio.run(frame_age("pattern", 960, 720, 30.0, args.seconds)),
        asyncio.run(frame_age("simulator", 160, 120, 15.0, args.seconds)),
    ]
    rc = [asyncio.run(rc_stream(load, args.seconds)) for load in (False, True)]
    print(f"| video source | resolution | fps | frame age p50 (ms) | p99 (ms) | p50 < "
          f"{GOAL_FRAME_P50_MS:g} ms |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for r in video:
        ok = "yes" if r["age_p50_ms"] < GOAL_FRAME_P50_MS else "no"
        print(f"| {r['source']} | {r['resolution']} | {r['fps_received']} | {r['age_p50_ms']} | "
              f"{r['age_p99_ms']} | {ok} |")  # fmt: skip
    print()
    print(f"| rc stream | rate at the drone (Hz) | interval error p50 (ms) | p99 (ms) | max (ms) "
          f"| p99 at the sender (ms) | p99 < {GOAL_RC_P99_MS:g} ms |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for r in rc:
        ok = "yes" if r["interval_error_p99_ms"] < GOAL_RC_P99_MS else "no"
        print(f"| {r['load']} | {r['achieved_rate_hz']} | {r['interval_error_p50_ms']} | "
              f"{r['interval_error_p99_ms']} | {r['interval_error_max_ms']} | "
              f"{r['sender_interval_error_p99_ms']} | {ok} |")  # fmt: skip
    if args.json is not None:
        report = {
            "benchmark": "tello_paths",
            "seconds_per_config": args.seconds,
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
            "video": video,
            "rc": rc,
        }
        args.json.write_text(json.dumps(report, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
