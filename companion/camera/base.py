"""The camera interface: a `FrameSource` keeps the newest decoded frame and its capture time.

Latency matters more than completeness for a planner, so a source holds exactly one frame (the
latest); a frame nobody read before the next arrived is counted as skipped, never queued.
Capture and decode run in one dedicated worker thread per source, off the event loop.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from types import TracebackType

import numpy as np

from companion.errors import LinkLostError


@dataclass(frozen=True)
class Frame:
    """One decoded camera frame.

    ``capture_time_s`` is wall clock (time.time() epoch): from the sender when the stream
    carries it, otherwise equal to ``receive_time_s``. ``receive_time_s`` is when the decoded
    RGB image became available to the companion. ``sequence`` counts frames from this source
    (1, 2, ...), so gaps show skipped frames.
    """

    image_rgb: np.ndarray
    capture_time_s: float
    receive_time_s: float
    sequence: int

    @property
    def age_s(self) -> float:
        """Capture-to-decoded latency of this frame."""
        return self.receive_time_s - self.capture_time_s


@dataclass(frozen=True)
class FrameSourceStats:
    """Counters of a source since it was created (a snapshot)."""

    frames_decoded: int = 0
    frames_skipped: int = 0  # replaced by a newer frame before any consumer read them
    decode_errors: int = 0
    packets_received: int = 0
    packets_invalid: int = 0  # garbage / foreign datagrams dropped
    packets_lost: int = 0  # sequence-number gaps (RTP sources)
    stream_restarts: int = 0  # the sender (re)started: new SSRC or reopened device


class FrameSource(abc.ABC):
    """A camera. Use as ``async with source:``; read ``latest()`` or iterate ``frames()``.

    Subclasses implement ``_run_worker`` (blocking capture/decode loop, runs in a thread) and
    call ``_publish`` for each decoded image; they bump counters through ``_count``.
    """

    def __init__(self, link_timeout_s: float = 2.0) -> None:
        self.link_timeout_s = link_timeout_s
        self._lock = threading.Lock()
        self._latest: Frame | None = None
        self._latest_taken = True
        self._counters: dict[str, int] = dict.fromkeys(FrameSourceStats.__dataclass_fields__, 0)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._new_frame: asyncio.Event | None = None
        self._worker_error: BaseException | None = None

    # ---- lifecycle ------------------------------------------------------------------------

    async def connect(self) -> None:
        """Start the worker thread. Returns at once; frames follow when the sender does."""
        if self._thread is not None:
            raise RuntimeError(f"{type(self).__name__} is already connected")
        self._loop = asyncio.get_running_loop()
        self._new_frame = asyncio.Event()
        self._stop.clear()
        await asyncio.to_thread(self._open)
        self._thread = threading.Thread(
            target=self._worker_main, name=f"camera-{type(self).__name__}", daemon=True
        )
        self._thread.start()

    async def close(self) -> None:
        """Stop the worker thread and release the device/socket. Idempotent."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            await asyncio.to_thread(thread.join)
        await asyncio.to_thread(self._release)

    async def __aenter__(self) -> FrameSource:
        await self.connect()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    # ---- reading --------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        """True while frames keep arriving: the newest is younger than ``link_timeout_s``."""
        frame = self._latest
        return (
            self._thread is not None
            and frame is not None
            and time.time() - frame.receive_time_s < self.link_timeout_s
        )

    @property
    def stats(self) -> FrameSourceStats:
        with self._lock:
            return FrameSourceStats(**self._counters)

    def latest(self) -> Frame | None:
        """The newest decoded frame, or None before the first. Non-blocking, thread-safe."""
        with self._lock:
            self._latest_taken = True
            return self._latest

    def peek(self) -> Frame | None:
        """The newest frame without counting it as read (for monitors, not the planner)."""
        return self._latest

    async def wait_first_frame(self, timeout_s: float = 5.0) -> Frame:
        """Wait for a frame; raise LinkLostError when none arrives within ``timeout_s``."""
        frame = self.latest()
        if frame is not None:
            return frame
        async for frame in self.frames(timeout_s=timeout_s):
            return frame
        raise LinkLostError(f"{self.describe()}: stream ended before any frame")

    async def frames(self, timeout_s: float | None = None) -> AsyncIterator[Frame]:
        """Yield each frame decoded after this call (while the consumer is busy, only the newest
        is kept: the ones in between are skipped). ``latest()`` gives the current one at once.

        With ``timeout_s``, raise LinkLostError when no new frame arrives for that long.
        """
        if self._new_frame is None:
            raise RuntimeError(f"{type(self).__name__} is not connected")
        current = self._latest
        last_seq = -1 if current is None else current.sequence
        while self._thread is not None:
            event = self._new_frame
            frame = self._latest
            if frame is not None and frame.sequence != last_seq:
                last_seq = frame.sequence
                with self._lock:
                    self._latest_taken = True
                yield frame
                continue
            try:
                async with asyncio.timeout(timeout_s):
                    await event.wait()
            except TimeoutError:
                raise LinkLostError(
                    f"{self.describe()}: no frame for {timeout_s:.1f} s ({self._error_hint()})"
                ) from None

    def describe(self) -> str:
        """Human-readable name of the camera, for errors and logs."""
        return type(self).__name__

    # ---- for subclasses -------------------------------------------------------------------

    def _open(self) -> None:
        """Acquire the socket/device (called in a thread before the worker starts)."""
        return None  # default: the worker opens what it needs itself

    def _release(self) -> None:
        """Release what ``_open`` acquired (called in a thread after the worker stopped)."""
        return None

    @abc.abstractmethod
    def _run_worker(self, stop: threading.Event) -> None:
        """Blocking capture/decode loop; return soon after ``stop`` is set."""

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counters[name] += n

    def _publish(self, image_rgb: np.ndarray, capture_time_s: float | None) -> Frame:
        """Make ``image_rgb`` the latest frame (called from the worker thread)."""
        now = time.time()
        with self._lock:
            if not self._latest_taken:
                self._counters["frames_skipped"] += 1
            self._counters["frames_decoded"] += 1
            frame = Frame(
                image_rgb=image_rgb,
                capture_time_s=now if capture_time_s is None else capture_time_s,
                receive_time_s=now,
                sequence=self._counters["frames_decoded"],
            )
            self._latest = frame
            self._latest_taken = False
        loop = self._loop
        if loop is not None:
            with contextlib.suppress(RuntimeError):  # loop already closed during shutdown
                loop.call_soon_threadsafe(self._signal_new_frame)
        return frame

    def _signal_new_frame(self) -> None:
        # Swap in a fresh Event so each waiter wakes once per new frame.
        event, self._new_frame = self._new_frame, asyncio.Event()
        if event is not None:
            event.set()

    def _worker_main(self) -> None:
        try:
            self._run_worker(self._stop)
        except Exception as exc:  # keep the reason for LinkLostError messages
            self._worker_error = exc
            raise

    def _error_hint(self) -> str:
        if self._worker_error is not None:
            return f"worker failed: {self._worker_error!r}"
        return "sender silent or unreachable"
