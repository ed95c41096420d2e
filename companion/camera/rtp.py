"""H.264 over RTP/UDP camera (PX4 convention: port 5600), decoded by PyAV with low latency.

We depacketize RTP (RFC 6184: single NAL, STAP-A, FU-A) ourselves and feed whole access units
to a PyAV ``CodecContext`` instead of opening the SDP with ``av.open(..., format="sdp")``.
Why, measured here: the SDP demuxer needs 1-2 s of probing before the first frame, a read
timeout ends the container so every dead-link/restart means a re-open (re-probe, re-bind),
after a sender restart it decoded only 17 of 60 frames, and it reports garbage datagrams only
as log lines. Our socket stays bound for the life of the source, so a sender may start late,
stop and restart (new SSRC: the decoder is reset) and we decode from its next keyframe; every
dropped datagram is counted. Parsing runs in the decoder thread and is a few microseconds per
packet; capture-to-decoded frame age is 2-4 ms at 160x120..640x480 (bench/bench_frame_age.py).
The stream stays standard: FFmpeg's SDP demuxer and OpenCV decode it too (tested).

Capture time comes from the sender's SEI user-data NAL (see ``sitl/video.py`` for the format);
a stream without it (e.g. a real camera) gets capture time = decode time.
"""

from __future__ import annotations

import contextlib
import errno
import re
import socket
import struct
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import av
import av.codec.context
import numpy as np

from companion.camera.base import FrameSource
from companion.errors import CameraUnavailable

# Must match sitl/video.py (kept here because companion never imports sitl).
CAPTURE_TIME_SEI_UUID = uuid.UUID("5a0b3c1e-7f2d-4c6a-9e51-0d1f7a2b4c3d").bytes
_SEI_BODY = struct.Struct(">dQ")
_RTP_HEADER = struct.Struct(">BBHII")
_START_CODE = b"\x00\x00\x00\x01"

NAL_SLICE, NAL_IDR, NAL_SEI, NAL_SPS, NAL_PPS = 1, 5, 6, 7, 8
NAL_STAP_A, NAL_FU_A = 24, 28

DecoderThreading = Literal["slice", "single", "frame"]


# ---- pure helpers (tested directly) ---------------------------------------------------------


@dataclass(frozen=True)
class RtpPacket:
    payload_type: int
    marker: bool
    sequence: int
    timestamp: int
    ssrc: int
    payload: bytes


def parse_rtp(datagram: bytes) -> RtpPacket | None:
    """Parse an RTP packet (RFC 3550); None when it is not a well-formed RTP v2 packet."""
    if len(datagram) < 12:
        return None
    b0, b1, seq, ts, ssrc = _RTP_HEADER.unpack_from(datagram)
    if b0 >> 6 != 2:
        return None
    offset = 12 + 4 * (b0 & 0x0F)  # CSRC list
    if b0 & 0x10:  # header extension
        if len(datagram) < offset + 4:
            return None
        offset += 4 + 4 * struct.unpack_from(">H", datagram, offset + 2)[0]
    end = len(datagram)
    if b0 & 0x20:  # padding
        end -= datagram[-1]
    if offset >= end:
        return None
    return RtpPacket(b1 & 0x7F, bool(b1 & 0x80), seq, ts, ssrc, bytes(datagram[offset:end]))


def remove_emulation_prevention(ebsp: bytes) -> bytes:
    """Drop the 0x03 byte after each 00 00 (H.264 7.4.1)."""
    return re.sub(b"\x00\x00\x03", b"\x00\x00", ebsp)


def parse_capture_time_sei(nal: bytes) -> tuple[float, int] | None:
    """(capture_time_s, sender frame index) from our SEI NAL (header byte included), else None."""
    if not nal or nal[0] & 0x1F != NAL_SEI:
        return None
    rbsp = remove_emulation_prevention(nal[1:])
    i = 0
    while i + 2 <= len(rbsp) and rbsp[i] != 0x80:
        ptype = size = 0
        while i < len(rbsp) and rbsp[i] == 0xFF:
            ptype += 255
            i += 1
        if i >= len(rbsp):
            return None
        ptype += rbsp[i]
        i += 1
        while i < len(rbsp) and rbsp[i] == 0xFF:
            size += 255
            i += 1
        if i >= len(rbsp):
            return None
        size += rbsp[i]
        i += 1
        body = rbsp[i : i + size]
        if ptype == 5 and len(body) >= 16 + _SEI_BODY.size and body[:16] == CAPTURE_TIME_SEI_UUID:
            capture_time_s, index = _SEI_BODY.unpack_from(body, 16)
            return capture_time_s, index
        i += size
    return None


@dataclass
class H264Depacketizer:
    """Reassemble RTP payloads into Annex-B access units (one per RTP timestamp).

    ``push`` returns a finished access unit (bytes) when the marker bit closes one or a new
    timestamp starts; NALs broken by packet loss are discarded (the decoder conceals).
    """

    nals: list[bytes] = field(default_factory=list)
    timestamp: int | None = None
    _fu: bytearray | None = None
    _fu_ok: bool = False

    def reset(self) -> None:
        self.nals.clear()
        self.timestamp = None
        self._fu = None

    def push(self, pkt: RtpPacket, lost_before: bool = False) -> tuple[bytes | None, bool]:
        """Add one packet; returns (access unit or None, payload was malformed)."""
        done: bytes | None = None
        if self.timestamp is not None and pkt.timestamp != self.timestamp and self.nals:
            done = self._finish()
        if lost_before and self._fu is not None:
            self._fu_ok = False
        self.timestamp = pkt.timestamp
        malformed = not self._add_payload(pkt.payload)
        if pkt.marker:
            finished = self._finish()
            done = finished if done is None else done + finished  # rare: two AUs at once
        return done, malformed

    def _finish(self) -> bytes:
        au = b"".join(_START_CODE + nal for nal in self.nals)
        self.nals.clear()
        self._fu = None
        return au

    def _add_payload(self, payload: bytes) -> bool:
        nal_type = payload[0] & 0x1F
        if payload[0] & 0x80:  # forbidden_zero_bit
            return False
        if 1 <= nal_type <= 23:
            self.nals.append(payload)
            return True
        if nal_type == NAL_STAP_A:
            i = 1
            while i + 2 <= len(payload):
                (size,) = struct.unpack_from(">H", payload, i)
                i += 2
                if size == 0 or i + size > len(payload):
                    return False
                self.nals.append(payload[i : i + size])
                i += size
            return i == len(payload)
        if nal_type == NAL_FU_A:
            if len(payload) < 3:
                return False
            start, end = payload[1] & 0x80, payload[1] & 0x40
            if start:
                self._fu = bytearray([(payload[0] & 0xE0) | (payload[1] & 0x1F)])
                self._fu_ok = True
            elif self._fu is None:
                return True  # middle of a NAL whose start we missed: nothing to do
            self._fu += payload[2:]
            if end:
                if self._fu_ok:
                    self.nals.append(bytes(self._fu))
                self._fu = None
            return True
        return False  # STAP-B, MTAP, FU-B, reserved: not in packetization-mode 1


def read_sdp(sdp_path: str | Path) -> tuple[int, int]:
    """(port, payload type) of the first H.264 video stream in an SDP file."""
    text = Path(sdp_path).read_text()
    m = re.search(r"^m=video\s+(\d+)\s+RTP/AVP\s+(\d+)", text, re.MULTILINE)
    if m is None:
        raise ValueError(f"{sdp_path}: no 'm=video PORT RTP/AVP PT' line")
    port, pt = int(m.group(1)), int(m.group(2))
    for rtpmap in re.finditer(r"^a=rtpmap:(\d+)\s+([\w-]+)/", text, re.MULTILINE):
        if rtpmap.group(2).upper() == "H264":
            pt = int(rtpmap.group(1))
            break
    return port, pt


def open_video_socket(bind_host: str, port: int, recv_buffer_bytes: int) -> socket.socket:
    """A bound UDP socket for a video stream, with a buffer for keyframe bursts and a short
    timeout so that a worker blocked on it notices a stop promptly."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
    try:
        sock.bind((bind_host, port))
    except OSError as exc:
        sock.close()
        busy = exc.errno == errno.EADDRINUSE
        hint = " (is another vlfly or simulator still running?)" if busy else ""
        raise CameraUnavailable(
            f"cannot receive video on udp://{bind_host}:{port}: {exc.strerror}{hint}"
        ) from exc
    sock.settimeout(0.2)
    return sock


def make_decoder(threading_mode: DecoderThreading = "slice") -> av.codec.context.CodecContext:
    """An H.264 decoder set up for latency: output every frame as soon as it is decoded.

    Frame threading (FFmpeg's default for most tools) holds one frame per extra thread; slice
    threading and single-threaded decoding do not (REFERENCE.md: ~35 ms vs 70-100 ms).
    """
    ctx = av.CodecContext.create("h264", "r")
    if threading_mode == "frame":
        # FFmpeg's own default (what ffplay/OpenCV get), kept for comparison. Note that
        # low_delay would silently turn frame threading off, so it is not set here.
        ctx.thread_type = "AUTO"  # FRAME | SLICE
        ctx.thread_count = 0
        return ctx
    if threading_mode == "slice":
        ctx.thread_type = "SLICE"
        ctx.thread_count = 0
    elif threading_mode == "single":
        ctx.thread_count = 1
    else:
        raise ValueError(f"decoder threading must be slice, single or frame, not {threading_mode}")
    ctx.flags |= int(av.codec.context.Flags.low_delay)
    return ctx


# ---- the source -----------------------------------------------------------------------------


class UdpVideoSource(FrameSource):
    """An H.264 stream that arrives on one UDP port, decoded by a worker thread: the socket's
    life (`port` 0 binds any free one; read `.port` after `connect`) for each transport."""

    transport = "H.264"  # how `describe` names it

    def __init__(
        self,
        port: int,
        *,
        bind_host: str,
        decoder_threading: DecoderThreading,
        link_timeout_s: float,
        recv_buffer_bytes: int,
    ) -> None:
        super().__init__(link_timeout_s=link_timeout_s)
        self.port = port
        self.bind_host = bind_host
        self.decoder_threading: DecoderThreading = decoder_threading
        self._recv_buffer_bytes = recv_buffer_bytes
        self._sock: socket.socket | None = None
        TimedDecoder(decoder_threading).close()  # validates the setting now

    def describe(self) -> str:
        return f"{self.transport} camera on udp://{self.bind_host}:{self.port}"

    def _open(self) -> None:
        self._sock = open_video_socket(self.bind_host, self.port, self._recv_buffer_bytes)
        self.port = self._sock.getsockname()[1]

    def _release(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class RtpH264Source(UdpVideoSource):
    """Receive H.264/RTP on a UDP port and keep the newest decoded RGB frame.

    Give ``port`` (0 = any free port; read ``.port`` after ``connect``) or ``sdp_path`` (port
    and payload type read from it). ``bind_host`` is the local address to listen on.
    One sender at a time: another SSRC is followed after the current one has been silent for
    ``ssrc_switch_silence_s``. ``decoder_threading``: "slice" (default) or "single" for low
    latency; "frame" (FFmpeg's usual default) only for comparison, it adds frames of delay.
    """

    transport = "RTP/H.264"

    def __init__(
        self,
        port: int | None = None,
        *,
        sdp_path: str | Path | None = None,
        bind_host: str = "0.0.0.0",
        payload_type: int = 96,
        decoder_threading: DecoderThreading = "slice",
        link_timeout_s: float = 2.0,
        recv_buffer_bytes: int = 4 * 1024 * 1024,
        ssrc_switch_silence_s: float = 0.5,
    ) -> None:
        if sdp_path is not None:
            port, payload_type = read_sdp(sdp_path)
        if port is None:
            raise ValueError("RtpH264Source needs a port or an sdp_path")
        super().__init__(
            port,
            bind_host=bind_host,
            decoder_threading=decoder_threading,
            link_timeout_s=link_timeout_s,
            recv_buffer_bytes=recv_buffer_bytes,
        )
        self.payload_type = payload_type
        self.ssrc_switch_silence_s = ssrc_switch_silence_s
        self._decoder = TimedDecoder(decoder_threading)

    def _run_worker(self, stop: threading.Event) -> None:
        sock = self._sock
        assert sock is not None
        self._decoder = TimedDecoder(self.decoder_threading)
        try:
            self._receive(sock, stop)
        finally:
            self._decoder.close()

    def _receive(self, sock: socket.socket, stop: threading.Event) -> None:
        depack = H264Depacketizer()
        ssrc: int | None = None
        expected_seq: int | None = None
        last_packet_at = 0.0
        have_parameter_sets = False
        while not stop.is_set():
            try:
                datagram = sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                if stop.is_set():
                    break
                raise
            self._count("packets_received")
            pkt = parse_rtp(datagram)
            if pkt is None or pkt.payload_type != self.payload_type:
                self._count("packets_invalid")
                continue
            now = time.monotonic()
            if pkt.ssrc != ssrc:
                # Follow a new SSRC (a restarted sender) only once the current one has gone
                # quiet, so a stray packet with our payload type cannot reset the decoder.
                if ssrc is not None and now - last_packet_at < self.ssrc_switch_silence_s:
                    self._count("packets_invalid")
                    continue
                if ssrc is not None:
                    self._count("stream_restarts")
                ssrc, expected_seq = pkt.ssrc, None
                depack.reset()
                self._decoder.close()
                self._decoder = TimedDecoder(self.decoder_threading)
                have_parameter_sets = False
            last_packet_at = now
            lost = expected_seq is not None and pkt.sequence != expected_seq
            if lost:
                gap = (pkt.sequence - expected_seq) & 0xFFFF
                if gap > 0x8000:  # late / duplicate packet: too old to use
                    self._count("packets_invalid")
                    continue
                self._count("packets_lost", gap)
            expected_seq = (pkt.sequence + 1) & 0xFFFF
            au, malformed = depack.push(pkt, lost_before=lost)
            if malformed:
                self._count("packets_invalid")
            if au is None:
                continue
            have_parameter_sets = have_parameter_sets or _has_sps(au)
            if have_parameter_sets:  # before the first SPS/PPS the decoder can only fail
                self._decode(self._decoder, au)

    def _decode(self, decoder: TimedDecoder, au: bytes) -> None:
        try:
            for image, frame_capture_time_s in decoder.decode(au, capture_time_in(au)):
                self._publish(image, frame_capture_time_s)
        except (av.FFmpegError, ValueError):
            self._count("decode_errors")


class TimedDecoder:
    """A PyAV decoder that keeps each access unit's capture time with the frame it becomes.

    A frame-threaded decoder returns frames some packets late, so the time is carried in the
    packet's pts (a local counter) and looked up from the decoded frame's pts.
    """

    def __init__(self, threading_mode: DecoderThreading) -> None:
        self.ctx = make_decoder(threading_mode)
        self._next_pts = 0
        self._capture_times: dict[int, float | None] = {}

    def decode(
        self, au: bytes, capture_time_s: float | None
    ) -> list[tuple[np.ndarray, float | None]]:
        packet = av.Packet(au)
        packet.pts = packet.dts = self._next_pts
        self._capture_times[self._next_pts] = capture_time_s
        self._capture_times.pop(self._next_pts - 64, None)  # bounded: decoders lag few frames
        self._next_pts += 1
        out = []
        for frame in self.ctx.decode(packet):
            when = self._capture_times.pop(frame.pts, None) if frame.pts is not None else None
            out.append((np.ascontiguousarray(frame.to_ndarray(format="rgb24")), when))
        return out

    def close(self) -> None:
        """Drain the decoder: a frame-threaded FFmpeg decoder dropped with frames in flight
        can hang the interpreter at exit (seen with PyAV 18.1)."""
        with contextlib.suppress(av.FFmpegError, ValueError):
            self.ctx.decode(None)


def _nal_spans(au: bytes) -> list[tuple[int, int]]:
    """(start, end) of each NAL in an Annex-B buffer that we built (4-byte start codes)."""
    spans = []
    start = au.find(_START_CODE)
    while start >= 0:
        nxt = au.find(_START_CODE, start + 4)
        spans.append((start + 4, nxt if nxt >= 0 else len(au)))
        start = nxt
    return spans


def _has_sps(au: bytes) -> bool:
    return any(au[s] & 0x1F == NAL_SPS for s, e in _nal_spans(au) if e > s)


def has_parameter_sets(au: bytes) -> bool:
    """Whether an Annex-B buffer holds an SPS (decoding can only start from one)."""
    return _has_sps(au)


def capture_time_in(au: bytes) -> float | None:
    """The capture time our SEI carries in an Annex-B access unit (None: no such SEI)."""
    capture_time_s = None
    for start, end in _nal_spans(au):
        if end > start and au[start] & 0x1F == NAL_SEI:
            parsed = parse_capture_time_sei(au[start:end])
            if parsed is not None:
                capture_time_s = parsed[0]
    return capture_time_s


__all__ = [
    "DecoderThreading",
    "H264Depacketizer",
    "RtpH264Source",
    "RtpPacket",
    "TimedDecoder",
    "capture_time_in",
    "has_parameter_sets",
    "make_decoder",
    "open_video_socket",
    "parse_capture_time_sei",
    "parse_rtp",
    "read_sdp",
]
