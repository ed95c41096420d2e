"""Camera frame age over RTP: capture in the SITL streamer -> decoded RGB frame in the companion.

The streamer (`python -m sitl.video`, a separate process) synthesises the test pattern, stamps
each frame with its capture wall-clock time (SEI), encodes it with libx264 (ultrafast,
zerolatency) and sends RTP over UDP; `RtpH264Source` depacketizes and decodes it. Frame age =
receive_time_s - capture_time_s, so it covers encode, send, receive, decode and RGB conversion.
Each resolution runs with each decoder threading mode to show what frame threading costs.
A last row streams from the real simulator (`python -m sitl.realtime`: MuJoCo render at
160x120, 15 fps, stamped at render start) to measure render -> decoded frame in the companion.

    python bench/bench_frame_age.py [--seconds 10] [--fps 30] [--json out.json]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from companion.camera.rtp import DecoderThreading, RtpH264Source

REPO = Path(__file__).resolve().parents[1]
RESOLUTIONS = [(160, 120), (640, 480)]
MODES: list[DecoderThreading] = ["slice", "single", "frame"]
GOAL_P50_MS = 60.0


def pattern_sender(port: int, width: int, height: int, fps: float, seconds: float) -> list[str]:
    cmd = [sys.executable, "-m", "sitl.video", "--port", str(port)]
    cmd += ["--width", str(width), "--height", str(height), "--fps", str(fps)]
    return [*cmd, "--seconds", str(seconds + 3)]


def simulator_sender(port: int, width: int, height: int, fps: float, seconds: float) -> list[str]:
    # MAVLink on an ephemeral port to nowhere: only the camera matters here.
    cmd = [sys.executable, "-m", "sitl.realtime", "--vehicle", "px4", "--video-port", str(port)]
    cmd += ["--link", "udp:0:127.0.0.1:9@onboard", "--camera-width", str(width)]
    cmd += ["--camera-height", str(height), "--camera-fps", str(fps)]
    return [*cmd, "--duration", str(seconds + 8)]


async def measure(
    width: int,
    height: int,
    fps: float,
    mode: DecoderThreading,
    seconds: float,
    sender=pattern_sender,
):
    ages_ms: list[float] = []
    async with RtpH264Source(port=0, bind_host="127.0.0.1", decoder_threading=mode) as source:
        cmd = sender(source.port, width, height, fps, seconds)
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = await asyncio.create_subprocess_exec(
            *cmd, cwd=REPO, env=env, stderr=asyncio.subprocess.PIPE
        )
        try:
            await source.wait_first_frame(timeout_s=20)
            await asyncio.sleep(0.5)  # skip start-up (process and decoder warm-up)
            start = time.monotonic()
            async for frame in source.frames(timeout_s=5):
                ages_ms.append(frame.age_s * 1e3)
                if time.monotonic() - start >= seconds:
                    break
            elapsed = time.monotonic() - start
        finally:
            proc.kill()
            _, err_bytes = await proc.communicate()
            err = err_bytes.decode(errors="replace")
        stats = source.stats
    ages = np.array(ages_ms)
    return {
        "source": "simulator" if sender is simulator_sender else "pattern",
        "resolution": f"{width}x{height}",
        "decoder_threading": mode,
        "fps_target": fps,
        "fps_received": round(len(ages) / elapsed, 2),
        "frames": len(ages),
        "age_p50_ms": round(float(np.percentile(ages, 50)), 2),
        "age_p99_ms": round(float(np.percentile(ages, 99)), 2),
        "age_max_ms": round(float(ages.max()), 2),
        "frames_skipped": stats.frames_skipped,
        "packets_lost": stats.packets_lost,
        "decode_errors": stats.decode_errors,
        "sender": err.strip().splitlines()[-1] if err.strip() else "",
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per configuration")
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()

    rows = []
    for width, height in RESOLUTIONS:
        for mode in MODES:
            row = asyncio.run(measure(width, height, args.fps, mode, args.seconds))
            rows.append(row)
            print(
                f"{row['resolution']:>8} {mode:>7}: p50 {row['age_p50_ms']:6.1f} ms  "
                f"p99 {row['age_p99_ms']:6.1f} ms  {row['fps_received']:5.1f} fps",
                flush=True,
            )

    row = asyncio.run(measure(160, 120, 15.0, "slice", args.seconds, simulator_sender))
    rows.append(row)
    print(
        f"simulator 160x120 slice: p50 {row['age_p50_ms']:6.1f} ms  p99 {row['age_p99_ms']:6.1f} ms"
    )

    print()
    goal = f"p50 < {GOAL_P50_MS:g} ms"
    print(f"| source | resolution | decoder | fps | frame age p50 (ms) | p99 (ms) | {goal} |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        ok = "yes" if r["age_p50_ms"] < GOAL_P50_MS else "no"
        print(
            f"| {r['source']} | {r['resolution']} | {r['decoder_threading']} | "
            f"{r['fps_received']} | {r['age_p50_ms']} | {r['age_p99_ms']} | {ok} |"
        )
    if args.json is not None:
        report = {
            "benchmark": "frame_age_rtp_h264",
            "seconds_per_config": args.seconds,
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
            "goal_p50_ms": GOAL_P50_MS,
            "results": rows,
        }
        args.json.write_text(json.dumps(report, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
