"""OpenCvSource on a video file written by the test (the path a USB camera or URL takes too)."""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.camera.base import Frame
from companion.camera.opencv_source import OpenCvSource
from companion.errors import LinkLostError
from sitl.video import pattern_frame, read_pattern_index

REPO = Path(__file__).resolve().parents[3]
W, H, N, FPS = 160, 120, 30, 30.0


def write_video(path: Path) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H))
    assert writer.isOpened()
    for i in range(N):
        writer.write(cv2.cvtColor(pattern_frame(i, W, H), cv2.COLOR_RGB2BGR))
    writer.release()


def test_file_frames_decode_in_order_as_rgb(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    write_video(path)

    async def main() -> list[Frame]:
        frames: list[Frame] = []
        async with OpenCvSource(str(path), realtime=True) as source:
            first = await source.wait_first_frame(timeout_s=10)
            frames.append(first)
            async for frame in source.frames(timeout_s=5):
                frames.append(frame)
                if len(frames) >= 10:
                    break
            assert source.is_connected
        return frames

    frames = asyncio.run(main())
    indices = [read_pattern_index(f.image_rgb) for f in frames]
    assert indices == sorted(set(indices))
    for frame, index in zip(frames, indices, strict=True):
        assert frame.image_rgb.shape == (H, W, 3)
        # RGB, not BGR: the square is yellow (R, G high; B low) and matches the pattern.
        err = np.abs(frame.image_rgb.astype(np.int16) - pattern_frame(index, W, H)).mean()
        assert err < 10.0
        assert frame.capture_time_s == frame.receive_time_s  # OpenCV gives no sender time


def test_file_end_reports_link_lost(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    write_video(path)

    async def main() -> None:
        async with OpenCvSource(str(path), realtime=False, link_timeout_s=0.5) as source:
            with pytest.raises(LinkLostError):
                async for _ in source.frames(timeout_s=1.0):
                    pass
            assert source.finished.is_set()
            assert source.stats.frames_decoded == N
            assert not source.is_connected

    asyncio.run(main())


def test_missing_device_never_delivers(tmp_path: Path) -> None:
    async def main() -> None:
        async with OpenCvSource(str(tmp_path / "nope.avi"), reopen_interval_s=0.1) as source:
            with pytest.raises(LinkLostError, match="OpenCV camera"):
                await source.wait_first_frame(timeout_s=0.5)

    asyncio.run(main())


@pytest.mark.network
def test_opencv_source_reads_the_sitl_rtp_stream_through_its_sdp(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sdp = tmp_path / "camera.sdp"
    cmd = [sys.executable, "-m", "sitl.video", "--port", str(port), "--sdp", str(sdp)]
    cmd += ["--width", str(W), "--height", str(H)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while not sdp.exists():
            assert time.monotonic() < deadline, "streamer wrote no SDP"
            time.sleep(0.05)

        async def main() -> list[Frame]:
            frames: list[Frame] = []
            async with OpenCvSource(str(sdp)) as source:
                frames.append(await source.wait_first_frame(timeout_s=20))
                async for frame in source.frames(timeout_s=10):
                    frames.append(frame)
                    if len(frames) >= 10:
                        break
            return frames

        frames = asyncio.run(main())
    finally:
        proc.kill()
        proc.wait(timeout=10)
    indices = [read_pattern_index(f.image_rgb) for f in frames]
    assert indices == sorted(set(indices))
    for frame, index in zip(frames, indices, strict=True):
        err = np.abs(frame.image_rgb.astype(np.int16) - pattern_frame(index, W, H)).mean()
        assert err < 10.0
