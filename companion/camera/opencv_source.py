"""Camera through OpenCV: a USB/V4L2 device index, or a URL / video file ``cv2.VideoCapture`` opens.

OpenCV gives no sender timestamp, so ``capture_time_s`` is the moment ``read()`` returned a
frame (= ``receive_time_s``); frame age therefore reads ~0 and hides the driver's and the
network's latency. Prefer ``RtpH264Source`` for RTP streams (the pip wheel has no GStreamer and
its FFmpeg ``udp://`` path needs ~3 s of probing, see REFERENCE.md); an ``.sdp`` file does
open here (~1 s of probing, then it waits for the next keyframe).
"""

from __future__ import annotations

import os
import threading
import time

import cv2
import numpy as np

from companion.camera.base import FrameSource

_CV_FFMPEG_OPTIONS = "OPENCV_FFMPEG_CAPTURE_OPTIONS"


class OpenCvSource(FrameSource):
    """Frames from ``cv2.VideoCapture(device_or_url)``.

    A file is played at its own frame rate when ``realtime`` (like a camera) and ends at its
    last frame (or starts over with ``loop``). A device or URL that fails to open or stops
    delivering is reopened every ``reopen_interval_s`` until the source is closed.
    """

    def __init__(
        self,
        device_or_url: int | str,
        *,
        realtime: bool = True,
        loop: bool = False,
        link_timeout_s: float = 2.0,
        reopen_interval_s: float = 1.0,
    ) -> None:
        super().__init__(link_timeout_s=link_timeout_s)
        self.device_or_url = device_or_url
        self.realtime = realtime
        self.loop = loop
        self.reopen_interval_s = reopen_interval_s
        self.finished = threading.Event()  # set when a file (not looping) has been played out

    def describe(self) -> str:
        return f"OpenCV camera {self.device_or_url!r}"

    def _is_file(self, cap: cv2.VideoCapture) -> bool:
        return isinstance(self.device_or_url, str) and cap.get(cv2.CAP_PROP_FRAME_COUNT) > 0

    def _run_worker(self, stop: threading.Event) -> None:
        if isinstance(self.device_or_url, str) and self.device_or_url.endswith(".sdp"):
            # OpenCV's FFmpeg backend refuses the SDP's udp/rtp URLs without a whitelist; the
            # option travels only through this (process-wide) variable. A user's value wins.
            os.environ.setdefault(_CV_FFMPEG_OPTIONS, "protocol_whitelist;file,rtp,udp")
        opened_before = False
        while not stop.is_set():
            cap = cv2.VideoCapture(self.device_or_url)
            try:
                if not cap.isOpened():
                    stop.wait(self.reopen_interval_s)
                    continue
                if opened_before:
                    self._count("stream_restarts")
                opened_before = True
                if self._play(cap, stop):
                    self.finished.set()
                    return
            finally:
                cap.release()
            stop.wait(self.reopen_interval_s)

    def _play(self, cap: cv2.VideoCapture, stop: threading.Event) -> bool:
        """Read until the capture fails; True when a non-looping file has ended."""
        is_file = self._is_file(cap)
        fps = cap.get(cv2.CAP_PROP_FPS) if is_file else 0.0
        period_s = 1.0 / fps if self.realtime and fps > 0 else 0.0
        next_at = time.monotonic()
        read_since_rewind = True
        while not stop.is_set():
            ok, bgr = cap.read()
            if not ok or bgr is None:
                if is_file and self.loop and read_since_rewind:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    read_since_rewind = False  # an unreadable file must not spin forever
                    continue
                return is_file
            read_since_rewind = True
            if bgr.ndim != 3 or bgr.shape[2] != 3:
                self._count("decode_errors")
                continue
            self._publish(np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)), None)
            if period_s:
                next_at += period_s
                stop.wait(max(0.0, next_at - time.monotonic()))
        return False
