"""The Tello's camera: raw H.264 (Annex B, no RTP) on local UDP 11111 after `streamon`.

The drone cuts each encoded frame into 1460-byte datagrams and sends them back to back, so a
datagram shorter than 1460 bytes ends a frame; DJI's own SDK sample and tellopy decode on that
rule. We do the same and decode each frame the moment its last datagram arrives. Why not PyAV's
H.264 parser (`CodecContext.parse`): it can only tell a frame is complete when the next one
starts, which holds every frame back one frame period (33-66 ms), the lag Tello users complain
of. A frame whose size is an exact multiple of 1460 waits for the next short datagram and is
decoded with it (the decoder takes both). Decoding starts at the first SPS; what comes before
it is counted as invalid. Capture time comes from the simulator's SEI when present (a real
Tello sends none: capture time = decode time).
"""

from __future__ import annotations

import threading

import av

from companion.camera.rtp import (
    DecoderThreading,
    TimedDecoder,
    UdpVideoSource,
    capture_time_in,
    has_parameter_sets,
)
from companion.vehicle.tello_protocol import VIDEO_PORT

TELLO_VIDEO_DATAGRAM = 1460
MAX_FRAME_BYTES = 4 * 1024 * 1024  # a 720p I-frame is ~100 KB: anything far beyond is garbage


class TelloVideoSource(UdpVideoSource):
    """Listen on `port` (11111; 0 = any free, read `.port` after `connect`) for the Tello's
    raw H.264 and keep the newest decoded frame."""

    transport = "Tello H.264"

    def __init__(
        self,
        port: int = VIDEO_PORT,
        *,
        bind_host: str = "0.0.0.0",
        decoder_threading: DecoderThreading = "slice",
        link_timeout_s: float = 2.0,
        recv_buffer_bytes: int = 4 * 1024 * 1024,
    ) -> None:
        super().__init__(
            port,
            bind_host=bind_host,
            decoder_threading=decoder_threading,
            link_timeout_s=link_timeout_s,
            recv_buffer_bytes=recv_buffer_bytes,
        )

    def _run_worker(self, stop: threading.Event) -> None:
        sock = self._sock
        assert sock is not None
        decoder = TimedDecoder(self.decoder_threading)
        pending = bytearray()
        started = False  # an SPS has been seen: the decoder can work
        try:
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
                pending += datagram
                if len(pending) > MAX_FRAME_BYTES:
                    self._count("packets_invalid")
                    pending.clear()
                    continue
                if len(datagram) == TELLO_VIDEO_DATAGRAM:
                    continue  # more of this frame to come
                frame, pending = bytes(pending), bytearray()
                started = started or has_parameter_sets(frame)
                if not started:
                    self._count("packets_invalid")
                    continue
                try:
                    for image, capture_time_s in decoder.decode(frame, capture_time_in(frame)):
                        self._publish(image, capture_time_s)
                except (av.FFmpegError, ValueError):
                    self._count("decode_errors")
        finally:
            decoder.close()
