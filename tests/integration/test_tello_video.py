"""The Tello video path: raw H.264 in Tello-sized UDP datagrams, decoded with PyAV at low
latency by `TelloVideoSource`, and a standard stream that OpenCV and FFmpeg read too."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from companion.camera.tello_video import TELLO_VIDEO_DATAGRAM, TelloVideoSource
from sitl.video import RawH264UdpStreamer, pattern_frame, read_pattern_index

pytestmark = [pytest.mark.network, pytest.mark.loose_timing]

W, H, FPS = 320, 240, 30


def _stream(port: int, frames: range, gop_s: float = 1.0) -> RawH264UdpStreamer:
    streamer = RawH264UdpStreamer("127.0.0.1", port, W, H, FPS, gop_s=gop_s)
    for i in frames:
        streamer.send(pattern_frame(i, W, H), time.time())
        time.sleep(1 / FPS)
    return streamer


def test_frames_arrive_decoded_in_order_with_their_capture_time():
    async def go() -> tuple[list[int], list[float], object]:
        source = TelloVideoSource(0, bind_host="127.0.0.1")
        seen: list[int] = []
        ages: list[float] = []

        async def consume() -> None:
            async for frame in source.frames():
                seen.append(read_pattern_index(frame.image_rgb))
                ages.append(frame.age_s)

        async with source:
            consumer = asyncio.create_task(consume())
            streamer = await asyncio.to_thread(_stream, source.port, range(45))
            await asyncio.sleep(0.3)
            streamer.close()
            consumer.cancel()
            stats = source.stats
        return seen, ages, stats

    seen, ages, stats = asyncio.run(asyncio.wait_for(go(), 30))
    assert stats.frames_decoded == 45 and stats.decode_errors == 0
    assert stats.packets_invalid == 0
    assert seen == sorted(seen) and seen[-1] == 44 and len(seen) >= 40
    assert max(ages) < 0.5  # the SEI capture time reached the frame (tens of ms; loose for CI)


def test_joining_mid_stream_waits_for_the_next_keyframe():
    """A receiver that starts late sees P-frames first: counted, not decoded, no error."""
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    port = receiver.getsockname()[1]
    receiver.close()

    async def go() -> object:
        source = TelloVideoSource(port, bind_host="127.0.0.1")
        streamer = RawH264UdpStreamer("127.0.0.1", port, W, H, FPS, gop_s=0.5)
        for i in range(5):  # the keyframe and a few more, nobody listening
            streamer.send(pattern_frame(i, W, H), time.time())
            await asyncio.sleep(1 / FPS)
        async with source:
            for i in range(5, 40):
                streamer.send(pattern_frame(i, W, H), time.time())
                await asyncio.sleep(1 / FPS)
            await asyncio.sleep(0.3)
            streamer.close()
            return source.stats, read_pattern_index(source.latest().image_rgb)

    stats, last = asyncio.run(asyncio.wait_for(go(), 30))
    assert stats.packets_invalid >= 1  # the P-frames before the next SPS
    assert stats.decode_errors == 0 and stats.frames_decoded >= 20
    assert last == 39


def _capture(port_holder: list[int], out: list[bytes], stop: threading.Event) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.2)
        port_holder.append(sock.getsockname()[1])
        while not stop.is_set():
            try:
                out.append(sock.recv(65536))
            except TimeoutError:
                continue


def test_the_datagrams_are_tello_sized_and_the_stream_is_standard_h264(tmp_path: Path):
    port: list[int] = []
    datagrams: list[bytes] = []
    stop = threading.Event()
    thread = threading.Thread(target=_capture, args=(port, datagrams, stop))
    thread.start()
    while not port:
        time.sleep(0.01)
    # A busy picture, so that frames need several datagrams.
    rng = np.random.default_rng(0)
    streamer = RawH264UdpStreamer("127.0.0.1", port[0], W, H, FPS)
    for i in range(30):
        frame = pattern_frame(i, W, H)
        frame[H // 2 :] = rng.integers(0, 255, (H - H // 2, W, 3), dtype=np.uint8)
        streamer.send(frame, time.time())
        time.sleep(1 / FPS)
    time.sleep(0.3)
    streamer.close()
    stop.set()
    thread.join()
    sizes = [len(d) for d in datagrams]
    assert max(sizes) == TELLO_VIDEO_DATAGRAM and sizes.count(TELLO_VIDEO_DATAGRAM) > 30
    path = tmp_path / "tello.h264"
    path.write_bytes(b"".join(datagrams))
    capture = cv2.VideoCapture(str(path))
    opencv_frames = 0
    while True:
        ok, image = capture.read()
        if not ok:
            break
        assert image.shape == (H, W, 3)
        opencv_frames += 1
    capture.release()
    with av.open(str(path), format="h264") as container:
        pyav = [read_pattern_index(f.to_ndarray(format="rgb24")) for f in container.decode(video=0)]
    assert opencv_frames == 30
    assert pyav == list(range(30))
