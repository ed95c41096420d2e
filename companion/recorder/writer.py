"""`FlightRecorder`: writes one flight to an MCAP file from a background thread.

What the file holds, topic by topic, and the JSON of each message: `companion.recorder.schemas`.

Why a thread: PNG / JPEG encoding and compression take milliseconds, and the companion's
control loop and setpoint stream must never wait on a disk. Producers only enqueue (a full queue
drops and counts). Why chunks flushed every `flush_every_s`: a SIGKILL or a crash loses at most
the chunk in progress; everything already written stays readable (`reader.read_flight`).
Disk use is bounded: past `max_bytes` images stop (counted), past 1.1 times it everything does.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.recorder.schemas import (
    IMAGE_TOPICS,
    LIBRARY,
    PROFILE,
    SCHEMAS,
    ImageJob,
    command_message,
    dumps,
    stamp,
    telemetry_message,
)

log = logging.getLogger(__name__)

_STOP = object()
_METADATA = "@metadata:"  # queue items for MCAP metadata records, not a topic


@dataclass
class RecorderStats:
    """What the recorder did; part of the flight's report."""

    path: str
    messages: int = 0
    bytes_written: int = 0
    dropped_queue_full: int = 0  # producers outran the writer thread
    dropped_size_cap: int = 0  # past max_bytes (images) or 1.1 x max_bytes (everything)
    write_errors: int = 0  # encoding or disk errors (the flight goes on)
    closed_cleanly: bool = False


def _never_raises(method: Callable[..., None]) -> Callable[..., None]:
    """A recording call made from the supervisor's tick or the navigator must not fail them:
    an exception is counted (`write_errors`) and logged, and the flight goes on."""

    @functools.wraps(method)
    def guarded(self: FlightRecorder, *args: Any, **kwargs: Any) -> None:
        try:
            method(self, *args, **kwargs)
        except Exception:
            self.stats.write_errors += 1
            log.exception("flight recorder: %s failed", method.__name__)

    return guarded


class FlightRecorder:
    """Records one flight into ``path`` (an ``.mcap``); use as a context manager or `close()`.

    Every recording method is safe to call from any thread, returns at once and never raises.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        camera_hz: float = 2.0,
        max_bytes: int = 500 * 2**20,
        flush_every_s: float = 1.0,
        chunk_bytes: int = 2**20,
        queue_size: int = 1024,
        wall_clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.camera_period_s = 1.0 / camera_hz if camera_hz > 0 else math.inf
        self.max_bytes = max_bytes
        self.flush_every_s = flush_every_s
        self.stats = RecorderStats(str(self.path))
        self._clock_ns = wall_clock_ns
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._channels: dict[str, int] = {}
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._last_camera_s = -math.inf
        self._last_camera_sequence: int | None = None
        self._planner_calls = 0
        self._closed = False
        self._lock = threading.Lock()  # the planner-call counter (navigator worker thread)
        self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)
        self._thread.start()

    # --- what the companion records ------------------------------------------------------------

    @_never_raises
    def profile(self, yaml_text: str) -> None:
        self._put("/mission/profile", {"yaml": yaml_text})

    @_never_raises
    def metadata(self, name: str, data: dict[str, Any]) -> None:
        """An MCAP metadata record (what `vlfly replay` needs to rebuild the planner)."""
        self._put(_METADATA + name, {key: str(value) for key, value in data.items()})

    @_never_raises
    def result(self, report: dict[str, Any]) -> None:
        # default=float and a round trip: NaN stays out of the file (strict JSON readers)
        self._put("/mission/result", {"report": json.loads(dumps(report))})

    @_never_raises
    def image(self, topic: str, image_rgb: np.ndarray, frame_id: str, fmt: str = "png") -> None:
        """An image to keep (goal, route nodes): encoded on the writer thread."""
        self._put(topic, ImageJob(np.array(image_rgb, copy=True), frame_id, fmt))

    @_never_raises
    def camera_frame(self, frame: Any, now_s: float) -> None:
        """A camera frame, kept at most every 1 / camera_hz s and once per sequence number."""
        image = getattr(frame, "image_rgb", None)
        if image is None or now_s - self._last_camera_s < self.camera_period_s:
            return
        sequence = getattr(frame, "sequence", None)
        if sequence is not None and sequence == self._last_camera_sequence:
            return
        self._last_camera_s, self._last_camera_sequence = now_s, sequence
        self._put("/camera", ImageJob(image, f"camera {sequence}", "jpeg"))

    @_never_raises
    def planner_reset(self, now_s: float | None = None) -> None:
        self._put("/planner/call", self._call("reset", now_s))

    @_never_raises
    def planner_call(
        self,
        image_rgb: np.ndarray,
        nodes: list[int],
        distances: list[float],
        waypoints: list[Any],
        latency_s: float,
        now_s: float | None = None,
    ) -> None:
        """One planner call: its input frame (PNG, lossless) and what it returned."""
        message = self._call("predict", now_s)
        message.update(
            nodes=[int(n) for n in nodes],
            distances=[float(d) for d in distances],
            waypoints=[np.asarray(w, dtype=np.float64).tolist() for w in waypoints],
            latency_ms=1000.0 * latency_s,
        )
        self._put("/planner/frame", ImageJob(np.array(image_rgb, copy=True), str(message["call"])))
        self._put("/planner/call", message)

    @_never_raises
    def command(self, stage: str, command: Any) -> None:
        """A velocity command: ``stage`` "navigator" (asked) or "sent" (after the supervisor)."""
        self._put(f"/command/{stage}", command_message(command))

    @_never_raises
    def telemetry(self, telemetry: Any) -> None:
        self._put("/vehicle/telemetry", telemetry_message(telemetry))

    @_never_raises
    def transition(self, transition: Any) -> None:
        self._put(
            "/supervisor/transition",
            {
                "t_s": transition.time_s,
                "state": str(transition.state),
                "action": transition.action.name,
                "trigger": "" if transition.trigger is None else str(transition.trigger),
                "reason": transition.reason,
            },
        )

    @_never_raises
    def operator(self, command: str, source: str, outcome: str, reason: str) -> None:
        self._put(
            "/operator/command",
            {"command": command, "source": source, "outcome": outcome, "reason": reason},
        )

    @_never_raises
    def log(self, text: str, level: int = 2) -> None:
        """A progress line (Foxglove levels: 1 debug, 2 info, 3 warning, 4 error)."""
        self._put("/log", {"level": level, "message": text, "name": "vlfly", "file": "", "line": 0})

    # --- lifecycle -----------------------------------------------------------------------------

    def close(self) -> RecorderStats:
        """Write what is queued, the summary and the footer; idempotent."""
        if not self._closed:
            self._closed = True
            self._queue.put(_STOP)
            self._thread.join(timeout=30)
        return self.stats

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the writer thread ---------------------------------------------------------------------

    def _call(self, kind: str, now_s: float | None) -> dict[str, Any]:
        with self._lock:
            self._planner_calls += 1
            call = self._planner_calls
        return {"call": call, "kind": kind, "t_s": now_s}

    def _put(self, topic: str, payload: Any) -> None:
        if self._closed:
            return
        try:
            self._queue.put_nowait((topic, self._clock_ns(), payload))
        except queue.Full:
            self.stats.dropped_queue_full += 1

    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_every_s
        while True:
            try:
                item = self._queue.get(timeout=max(0.01, next_flush - time.monotonic()))
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None:
                self._write(*item)
            if time.monotonic() >= next_flush:
                next_flush = time.monotonic() + self.flush_every_s
                self._flush()
        self._finish()

    def _write(self, topic: str, time_ns: int, payload: Any) -> None:
        written = self._file.tell()
        cap = self.max_bytes if topic in IMAGE_TOPICS else 1.1 * self.max_bytes
        if written >= cap:
            self.stats.dropped_size_cap += 1
            return
        try:
            if topic.startswith(_METADATA):
                self._writer.add_metadata(topic.removeprefix(_METADATA), payload)
                return
            if isinstance(payload, ImageJob):
                payload = payload.message(time_ns)
            else:
                payload = {**payload}
                if "level" in payload and topic == "/log":
                    payload["timestamp"] = stamp(time_ns)
            data = dumps(payload).encode()
            self._writer.add_message(
                self._channel(topic), log_time=time_ns, data=data, publish_time=time_ns
            )
        except Exception:  # a recorder problem never reaches the flight
            self.stats.write_errors += 1
            log.exception("flight recorder: could not write a %s message", topic)
            return
        self.stats.messages += 1

    def _channel(self, topic: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            name, schema = SCHEMAS[topic]
            schema_id = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            channel = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
            self._channels[topic] = channel
        return channel

    def _flush(self) -> None:
        try:
            self._writer.flush()  # ends the chunk in progress: it is on disk from now on
        except Exception:
            self.stats.write_errors += 1
            log.exception("flight recorder: flush failed")
        self.stats.bytes_written = self._file.tell()

    def _finish(self) -> None:
        try:
            self._writer.finish()
            self.stats.closed_cleanly = True
        except Exception:
            self.stats.write_errors += 1
            log.exception("flight recorder: could not finish %s", self.path)
        finally:
            self.stats.bytes_written = self._file.tell()
            self._file.close()
        log.info("flight recorded: %s (%s)", self.path, asdict(self.stats))
