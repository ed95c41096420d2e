"""Simulated camera link: RGB frames -> H.264 (PyAV, libx264) -> RTP over UDP, PX4's port 5600.

The encoder runs in-process in its own thread so the simulator loop never waits on it; a frame
that arrives while the encoder is still busy replaces the one waiting (counted as dropped), the
same "latest wins" policy a real camera pipeline under load has.

Capture time travels inside the bitstream as an H.264 SEI "user data unregistered" NAL unit
(payload type 5, our UUID, then the wall-clock capture time and frame index). Why SEI and not the
RTP timestamp or RTCP: FFmpeg's RTP muxer adds a random base to the RTP timestamp and its
demuxer rebases timestamps to zero, so an absolute time there does not survive either end; RTCP
sender reports arrive only every few seconds. A SEI NAL is part of the access unit itself, so it
reaches any receiver that sees the H.264 stream (our depacketizer reads it before decoding; a
decoder that does not know it simply ignores it). The RTP timestamp still runs at 90 kHz from the
same capture clock, so frame pacing is right for any standard player.

Run ``python -m sitl.video --port 5600 --sdp /tmp/cam.sdp`` to stream a synthetic test pattern.
"""

from __future__ import annotations

import argparse
import fractions
import socket
import struct
import sys
import threading
import time
import uuid
from pathlib import Path
from types import TracebackType
from typing import Self

import av
import numpy as np

# Identifies our capture-time SEI among other user data (x264 writes its own version SEI).
CAPTURE_TIME_SEI_UUID = uuid.UUID("5a0b3c1e-7f2d-4c6a-9e51-0d1f7a2b4c3d").bytes
_SEI_BODY = struct.Struct(">dQ")  # capture_time_s (time.time() epoch), frame index
RTP_PAYLOAD_TYPE = 96  # FFmpeg's RTP muxer uses the first dynamic payload type for H.264
RTP_CLOCK_HZ = 90_000
_START_CODE = b"\x00\x00\x00\x01"


def _add_emulation_prevention(rbsp: bytes) -> bytes:
    """Insert 0x03 after any two zero bytes followed by 0..3 (H.264 7.4.1)."""
    out = bytearray()
    zeros = 0
    for b in rbsp:
        if zeros >= 2 and b <= 3:
            out.append(3)
            zeros = 0
        out.append(b)
        zeros = zeros + 1 if b == 0 else 0
    return bytes(out)


def build_capture_time_sei(capture_time_s: float, frame_index: int) -> bytes:
    """Return one Annex-B SEI NAL (with start code) carrying the capture time and frame index."""
    payload = CAPTURE_TIME_SEI_UUID + _SEI_BODY.pack(capture_time_s, frame_index)
    rbsp = bytes([5, len(payload)]) + payload + b"\x80"  # type 5, size, payload, trailing bits
    return _START_CODE + bytes([0x06]) + _add_emulation_prevention(rbsp)


def _split_annexb(data: bytes) -> list[tuple[int, int]]:
    """Return (start, end) offsets of the NAL units (without start codes) in an Annex-B buffer."""
    starts: list[tuple[int, int]] = []  # (start code offset, nal offset)
    i = data.find(b"\x00\x00\x01")
    while i >= 0:
        code_at = i - 1 if i > 0 and data[i - 1] == 0 else i
        starts.append((code_at, i + 3))
        i = data.find(b"\x00\x00\x01", i + 3)
    return [
        (nal, starts[k + 1][0] if k + 1 < len(starts) else len(data))
        for k, (_, nal) in enumerate(starts)
    ]


def insert_before_first_slice(access_unit: bytes, nal_with_start_code: bytes) -> bytes:
    """Insert a NAL before the first VCL NAL (SEI must precede the slices of its access unit)."""
    for start, _end in _split_annexb(access_unit):
        if access_unit[start] & 0x1F in (1, 5):
            cut = start - 4 if start >= 4 and access_unit[start - 4] == 0 else start - 3
            return access_unit[:cut] + nal_with_start_code + access_unit[cut:]
    return access_unit + nal_with_start_code


def sdp_text(host: str, port: int, payload_type: int = RTP_PAYLOAD_TYPE) -> str:
    """SDP describing the stream.

    Hand-built because PyAV does not expose FFmpeg's av_sdp_create. No sprop-parameter-sets:
    the encoder repeats SPS/PPS in-band before every IDR, so a late joiner decodes from the next
    keyframe (at most one GOP, 1 s, away) whatever the SDP says.
    """
    return (
        "v=0\r\n"
        f"o=- 0 0 IN IP4 {host}\r\n"
        "s=VLFly SITL camera\r\n"
        f"c=IN IP4 {host}\r\n"
        "t=0 0\r\n"
        f"m=video {port} RTP/AVP {payload_type}\r\n"
        f"a=rtpmap:{payload_type} H264/{RTP_CLOCK_HZ}\r\n"
        f"a=fmtp:{payload_type} packetization-mode=1\r\n"
    )


class _LatestFrameEncoder:
    """The encoder thread both streamers share: `send()` hands a frame over and returns; a
    frame still waiting when the next arrives is replaced and counted in `frames_dropped`.
    Subclasses open their output and implement `_encode` / `_finish`."""

    def __init__(self, width: int, height: int, fps: float, thread_name: str) -> None:
        self.width, self.height, self.fps = width, height, fps
        self.frames_sent = 0
        self.frames_dropped = 0
        self.encode_errors = 0
        self._epoch_s: float | None = None
        self._last_pts = -1
        self._pending: tuple[np.ndarray, float] | None = None
        self._cond = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name=thread_name, daemon=True)

    def send(self, frame_rgb: np.ndarray, capture_time_s: float) -> None:
        """Queue one HxWx3 uint8 RGB frame captured at ``capture_time_s`` (time.time() epoch)."""
        if frame_rgb.shape != (self.height, self.width, 3) or frame_rgb.dtype != np.uint8:
            raise ValueError(
                f"expected {self.height}x{self.width}x3 uint8, got {frame_rgb.shape} "
                f"{frame_rgb.dtype}"
            )
        with self._cond:
            if self._closing:
                raise RuntimeError("streamer is closed")
            if self._pending is not None:
                self.frames_dropped += 1
            self._pending = (frame_rgb, capture_time_s)
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closing:
                    self._cond.wait()
                if self._pending is None:  # closing and nothing left
                    break
                frame_rgb, capture_time_s = self._pending
                self._pending = None
            try:
                self._encode(frame_rgb, capture_time_s)
            except (av.FFmpegError, OSError):
                self.encode_errors += 1
        try:
            self._finish()
        except (av.FFmpegError, OSError):
            self.encode_errors += 1

    def _video_frame(
        self, frame_rgb: np.ndarray, capture_time_s: float, time_base
    ) -> av.VideoFrame:
        """The frame stamped on the 90 kHz capture clock, strictly increasing for the encoder."""
        if self._epoch_s is None:
            self._epoch_s = capture_time_s
        pts = max(self._last_pts + 1, round((capture_time_s - self._epoch_s) * RTP_CLOCK_HZ))
        self._last_pts = pts
        frame = av.VideoFrame.from_ndarray(frame_rgb, format="rgb24")
        frame.pts = pts
        frame.time_base = time_base
        return frame

    def _encode(self, frame_rgb: np.ndarray, capture_time_s: float) -> None:
        raise NotImplementedError

    def _finish(self) -> None:
        """Flush the encoder (nothing is buffered with zerolatency) and close the output."""

    def close(self) -> None:
        """Encode what is waiting, flush and close the socket. Idempotent."""
        with self._cond:
            if self._closing:
                return
            self._closing = True
            self._cond.notify()
        self._thread.join()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _low_latency_x264(ctx, fps: float, gop_s: float, bitrate_bps: int | None) -> None:
    gop = max(1, round(gop_s * fps))
    ctx.options = {
        "preset": "ultrafast",
        "tune": "zerolatency",  # no lookahead, no frame reordering, sliced threads
        "bf": "0",
        "g": str(gop),
        "keyint_min": str(gop),
        # repeat-headers: SPS/PPS before every IDR so a late joiner can start decoding.
        "x264-params": "repeat-headers=1:scenecut=0",
    }
    if bitrate_bps is not None:
        ctx.bit_rate = bitrate_bps


class RtpH264Streamer(_LatestFrameEncoder):
    """Encode RGB frames to H.264 in-process and send them as RTP (RFC 6184) over UDP.

    ``send()`` never blocks on the encoder: it hands the frame to the encoder thread and returns.
    If the encoder is still busy with an earlier frame, the waiting frame is replaced and counted
    in ``frames_dropped``.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 5600,
        width: int = 640,
        height: int = 480,
        fps: float = 30.0,
        sdp_path: str | Path | None = None,
        gop_s: float = 1.0,
        bitrate_bps: int | None = None,
    ) -> None:
        super().__init__(width, height, fps, "rtp-h264-encoder")
        self.host, self.port = host, port
        self._container = av.open(f"rtp://{host}:{port}?pkt_size=1200", "w", format="rtp")
        stream = self._container.add_stream("libx264", rate=round(fps))
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.codec_context.time_base = fractions.Fraction(1, RTP_CLOCK_HZ)
        _low_latency_x264(stream.codec_context, fps, gop_s, bitrate_bps)
        self._stream = stream
        self._thread.start()
        if sdp_path is not None:
            self.write_sdp(sdp_path)

    def write_sdp(self, sdp_path: str | Path) -> Path:
        """Write the SDP a receiver opens (atomically, so a reader never sees half a file)."""
        path = Path(sdp_path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(sdp_text(self.host, self.port))
        tmp.replace(path)
        return path

    def _encode(self, frame_rgb: np.ndarray, capture_time_s: float) -> None:
        frame = self._video_frame(frame_rgb, capture_time_s, self._stream.codec_context.time_base)
        sei = build_capture_time_sei(capture_time_s, self.frames_sent)
        for packet in self._stream.encode(frame):
            tagged = av.Packet(insert_before_first_slice(bytes(packet), sei))
            tagged.pts, tagged.dts = packet.pts, packet.dts
            tagged.time_base = packet.time_base
            tagged.is_keyframe = packet.is_keyframe
            tagged.stream = self._stream
            self._container.mux(tagged)
        self.frames_sent += 1

    def _finish(self) -> None:
        for packet in self._stream.encode(None):
            self._container.mux(packet)

    def close(self) -> None:
        if self._closing:
            return
        super().close()
        self._container.close()


#: The Tello's video datagrams: raw Annex-B H.264 cut into pieces of at most 1460 bytes, one
#: access unit after another, with no framing of its own (the receiver's parser finds the NALs).
TELLO_VIDEO_DATAGRAM = 1460


class RawH264UdpStreamer(_LatestFrameEncoder):
    """The Tello's video link: raw H.264 (Annex B) over UDP in Tello-sized datagrams.

    The same encoder settings as the RTP streamer; each access unit carries the capture-time
    SEI, so the companion can measure frame age (a real Tello sends none, and the receiver
    falls back to the arrival time).
    """

    def __init__(
        self,
        host: str,
        port: int,
        width: int,
        height: int,
        fps: float = 30.0,
        gop_s: float = 1.0,
        bitrate_bps: int | None = None,
    ) -> None:
        super().__init__(width, height, fps, "raw-h264-encoder")
        self.address = (host, port)
        self.datagrams_sent = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ctx = av.CodecContext.create("libx264", "w")
        ctx.width, ctx.height, ctx.pix_fmt = width, height, "yuv420p"
        ctx.time_base = fractions.Fraction(1, RTP_CLOCK_HZ)
        ctx.framerate = fractions.Fraction(round(fps), 1)
        _low_latency_x264(ctx, fps, gop_s, bitrate_bps)
        self._codec = ctx
        self._thread.start()

    def _encode(self, frame_rgb: np.ndarray, capture_time_s: float) -> None:
        frame = self._video_frame(frame_rgb, capture_time_s, self._codec.time_base)
        sei = build_capture_time_sei(capture_time_s, self.frames_sent)
        for packet in self._codec.encode(frame):
            self._send_access_unit(insert_before_first_slice(bytes(packet), sei))
        self.frames_sent += 1

    def _send_access_unit(self, data: bytes) -> None:
        for offset in range(0, len(data), TELLO_VIDEO_DATAGRAM):
            self._sock.sendto(data[offset : offset + TELLO_VIDEO_DATAGRAM], self.address)
            self.datagrams_sent += 1

    def _finish(self) -> None:
        for packet in self._codec.encode(None):
            self._send_access_unit(bytes(packet))

    def close(self) -> None:
        if self._closing:
            return
        super().close()
        self._sock.close()


# ---- synthetic test pattern (for tests and benchmarks) -------------------------------------

COUNTER_BITS = 16


def pattern_frame(index: int, width: int, height: int) -> np.ndarray:
    """A frame that changes every index: gradient, a moving square, and the index in pixels.

    The top band holds ``COUNTER_BITS`` black/white cells (MSB first) so a receiver can read the
    frame index back after lossy coding (see ``read_pattern_index``).
    """
    x = np.linspace(0, 255, width, dtype=np.float32)
    y = np.linspace(0, 255, height, dtype=np.float32)
    img = np.empty((height, width, 3), np.uint8)
    img[..., 0] = x[None, :].astype(np.uint8)
    img[..., 1] = y[:, None].astype(np.uint8)
    img[..., 2] = 128
    side = max(4, height // 6)
    band = max(4, height // 10)
    span_x = max(1, width - side)
    left = (index * 4) % span_x
    top = band + (index * 2) % max(1, height - band - side)
    img[top : top + side, left : left + side] = (255, 255, 0)
    cell = width // COUNTER_BITS
    for bit in range(COUNTER_BITS):
        on = (index >> (COUNTER_BITS - 1 - bit)) & 1
        img[:band, bit * cell : (bit + 1) * cell] = 255 if on else 0
    return img


def read_pattern_index(image: np.ndarray) -> int:
    """Read back the frame index written by ``pattern_frame`` (centre of each cell)."""
    height, width = image.shape[:2]
    band = max(4, height // 10)
    cell = width // COUNTER_BITS
    value = 0
    for bit in range(COUNTER_BITS):
        patch = image[
            band // 4 : band - band // 4, bit * cell + cell // 4 : (bit + 1) * cell - cell // 4
        ]
        value = (value << 1) | int(patch.mean() > 127)
    return value


def main(argv: list[str] | None = None) -> int:
    """Stream the test pattern in real time until --seconds elapse (or forever) or Ctrl-C."""
    parser = argparse.ArgumentParser(description="Stream a synthetic H.264/RTP test pattern.")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=5600)
    parser.add_argument("--sdp", type=Path, default=None, help="write the SDP here")
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=120)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seconds", type=float, default=0.0, help="0 = until killed")
    parser.add_argument("--pattern", choices=["moving"], default="moving")
    parser.add_argument("--start-index", type=int, default=0)
    parser.add_argument(
        "--raw", action="store_true", help="raw H.264 in Tello-sized datagrams instead of RTP"
    )
    args = parser.parse_args(argv)

    period_s = 1.0 / args.fps
    if args.raw:
        streamer = RawH264UdpStreamer(args.host, args.port, args.width, args.height, args.fps)
    else:
        streamer = RtpH264Streamer(
            args.host, args.port, args.width, args.height, args.fps, args.sdp
        )
    with streamer as s:
        start = time.monotonic()
        index = args.start_index
        try:
            while args.seconds <= 0 or time.monotonic() - start < args.seconds:
                img = pattern_frame(index, args.width, args.height)
                s.send(img, time.time())  # capture time: the moment the frame exists
                index += 1
                next_at = start + (index - args.start_index) * period_s
                time.sleep(max(0.0, next_at - time.monotonic()))
        except KeyboardInterrupt:
            pass
        print(
            f"sent={s.frames_sent} dropped={s.frames_dropped} errors={s.encode_errors}",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
