"""RTP/H.264 camera link across processes: `python -m sitl.video` streams, RtpH264Source decodes."""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from companion.camera.base import Frame
from companion.camera.rtp import RtpH264Source, read_sdp
from companion.errors import LinkLostError
from sitl.video import pattern_frame, read_pattern_index

pytestmark = pytest.mark.network

REPO = Path(__file__).resolve().parents[2]
W, H = 160, 120


@contextlib.contextmanager
def streamer(
    port: int, *, sdp: Path | None = None, start_index: int = 0, fps: float = 30
) -> Iterator[subprocess.Popen[bytes]]:
    """The SITL camera streamer in its own process; always killed afterwards."""
    cmd = [sys.executable, "-m", "sitl.video", "--port", str(port), "--width", str(W)]
    cmd += ["--height", str(H), "--fps", str(fps), "--start-index", str(start_index)]
    if sdp is not None:
        cmd += ["--sdp", str(sdp)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stderr=subprocess.PIPE)
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait(timeout=10)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def check_frame(frame: Frame) -> int:
    """Assert the frame is a faithful copy of the pattern it claims to be; return its index."""
    assert frame.image_rgb.shape == (H, W, 3)
    assert frame.image_rgb.dtype == np.uint8
    index = read_pattern_index(frame.image_rgb)
    err = np.abs(frame.image_rgb.astype(np.int16) - pattern_frame(index, W, H)).mean()
    assert err < 10.0, f"frame {index} differs from the pattern by {err:.1f} on average"
    assert 0.0 < frame.age_s < 1.0, f"frame age {frame.age_s:.3f} s"
    return index


async def collect(source: RtpH264Source, n: int, timeout_s: float = 15.0) -> list[Frame]:
    frames: list[Frame] = []
    async for frame in source.frames(timeout_s=timeout_s):
        frames.append(frame)
        if len(frames) >= n:
            break
    return frames


def test_frames_arrive_in_order_with_content_and_capture_time() -> None:
    async def main() -> None:
        async with RtpH264Source(port=0, bind_host="127.0.0.1") as source:
            with streamer(source.port) as proc:
                first = await source.wait_first_frame(timeout_s=20)
                frames = [first, *await collect(source, 40)]
                assert proc.poll() is None
            indices = [check_frame(f) for f in frames]
            assert indices == sorted(set(indices)), "frames out of order or repeated"
            # Receiver first: decoding starts at the very first keyframe. A busy consumer can
            # wake after a later frame replaced frame 0 (latest-frame semantics; counted as
            # skipped), so compare with the sequence, which counts every frame decoded.
            assert indices[0] == frames[0].sequence - 1
            assert [f.sequence for f in frames] == sorted({f.sequence for f in frames})
            assert source.latest() is frames[-1] or source.latest().sequence > frames[-1].sequence
            stats = source.stats
            assert stats.frames_decoded >= len(frames)
            assert stats.packets_invalid == 0
            assert stats.decode_errors == 0

    asyncio.run(main())


def test_receiver_joins_running_stream_from_its_sdp(tmp_path: Path) -> None:
    port = free_udp_port()
    sdp = tmp_path / "camera.sdp"

    async def main() -> None:
        with streamer(port, sdp=sdp):
            deadline = time.monotonic() + 20
            while not sdp.exists():
                assert time.monotonic() < deadline, "streamer wrote no SDP"
                await asyncio.sleep(0.05)
            assert read_sdp(sdp) == (port, 96)
            await asyncio.sleep(1.3)  # join mid-GOP: decoding starts at the next keyframe
            async with RtpH264Source(sdp_path=sdp, bind_host="127.0.0.1") as source:
                frames = await collect(source, 20)
        indices = [check_frame(f) for f in frames]
        assert indices == sorted(set(indices))
        assert indices[0] % 30 == 0, "a late joiner starts at a keyframe (GOP 30 frames)"

    asyncio.run(main())


def test_sender_starting_late_and_dead_link() -> None:
    async def main() -> None:
        async with RtpH264Source(port=0, bind_host="127.0.0.1", link_timeout_s=1.0) as source:
            with pytest.raises(LinkLostError, match=r"no frame for 0\.5 s"):
                await source.wait_first_frame(timeout_s=0.5)
            assert not source.is_connected
            with streamer(source.port):
                await asyncio.sleep(0.5)
                check_frame(await source.wait_first_frame(timeout_s=20))
                await collect(source, 5)
                assert source.is_connected
            # The sender is gone: the link must be reported lost.
            with pytest.raises(LinkLostError):
                await collect(source, 1000, timeout_s=1.5)
            assert not source.is_connected

    asyncio.run(main())


def test_sender_restart_is_followed() -> None:
    async def main() -> None:
        async with RtpH264Source(port=0, bind_host="127.0.0.1") as source:
            with streamer(source.port):
                before = await collect(source, 10, timeout_s=20)
            await asyncio.sleep(0.8)
            with streamer(source.port, start_index=5000):
                after: list[Frame] = []
                async for frame in source.frames(timeout_s=20):
                    if read_pattern_index(frame.image_rgb) >= 5000:
                        after.append(frame)
                    if len(after) >= 10:
                        break
            assert max(check_frame(f) for f in before) < 5000
            indices = [check_frame(f) for f in after]
            assert indices == sorted(set(indices))
            assert indices[0] == 5000  # the restarted sender's first keyframe
            assert source.stats.stream_restarts == 1

    asyncio.run(main())


def garbage_datagrams(rng: random.Random) -> list[bytes]:
    """Datagrams a camera port may see: noise, wrong payload type, foreign SSRC, truncated."""
    out = [b"", b"\x80", b"hello camera", b"\x80\x60" + b"\x00" * 9]  # < 12 bytes RTP header
    for i in range(60):
        out.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 1400))))
        header = struct.pack(">BBHII", 0x80, 0x80 | 33, i, 90 * i, 0xDEADBEEF)  # MPEG-TS PT
        out.append(header + bytes(rng.getrandbits(8) for _ in range(100)))
        foreign = struct.pack(">BBHII", 0x80, 0x80 | 96, i, 90 * i, 0x0BADF00D)  # our PT
        out.append(foreign + b"\x65" + bytes(rng.getrandbits(8) for _ in range(300)))
    return out


def test_garbage_packets_are_dropped_and_counted() -> None:
    rng = random.Random(3)
    junk = [d for d in garbage_datagrams(rng) if d]  # an empty datagram is still one

    async def main() -> None:
        async with RtpH264Source(port=0, bind_host="127.0.0.1") as source:
            with (
                streamer(source.port),
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker,
            ):
                await source.wait_first_frame(timeout_s=20)
                for d in junk:
                    attacker.sendto(d, ("127.0.0.1", source.port))
                    await asyncio.sleep(0.001)
                frames = await collect(source, 40)
            indices = [check_frame(f) for f in frames]
            assert indices == sorted(set(indices))
            stats = source.stats
            # Every junk datagram is counted (loopback may lose a few under load); none reset
            # the decoder or broke a frame.
            assert stats.packets_invalid >= 0.95 * len(junk), stats
            assert stats.stream_restarts == 0
            assert source.is_connected

    asyncio.run(main())


def test_standard_ffmpeg_sdp_receiver_decodes_the_stream(tmp_path: Path) -> None:
    """Interop: what QGroundControl/ffplay do (FFmpeg's SDP demuxer) works on our stream."""
    import av

    port = free_udp_port()
    sdp = tmp_path / "camera.sdp"
    with streamer(port, sdp=sdp):
        deadline = time.monotonic() + 20
        while not sdp.exists():
            assert time.monotonic() < deadline, "streamer wrote no SDP"
            time.sleep(0.05)
        options = {"protocol_whitelist": "file,udp,rtp", "fflags": "nobuffer"}
        with av.open(str(sdp), format="sdp", options=options, timeout=(20, 10)) as container:
            stream = container.streams.video[0]
            indices: list[int] = []
            for packet in container.demux(stream):
                for frame in packet.decode():
                    image = frame.to_ndarray(format="rgb24")
                    assert image.shape == (H, W, 3)
                    indices.append(read_pattern_index(image))
                if len(indices) >= 10:
                    break
    assert indices == sorted(set(indices))
