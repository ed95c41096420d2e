"""`RecordingPredictor`: the planner as the navigator calls it, every call recorded.

It sits where `VlflyNavigator.predict` is (the `PredictNodes` interface), so what is recorded
is exactly what the model saw and said: the frame (PNG, lossless), the route nodes asked
about, the temporal distances and waypoints returned, and each context reset. `vlfly replay`
feeds the same calls to a planner rebuilt from the checkpoint and compares.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from companion.recorder.writer import FlightRecorder


class RecordingPredictor:
    """Wraps a `PredictNodes`; behaves exactly as it does (its exceptions included)."""

    def __init__(self, predict: Any, recorder: FlightRecorder, clock=time.monotonic) -> None:
        self.inner = predict
        self.recorder = recorder
        self.clock = clock

    def reset(self) -> None:
        reset = getattr(self.inner, "reset", None)
        if callable(reset):
            reset()
        self.recorder.planner_reset(self.clock())

    def __call__(self, frame: np.ndarray, nodes: Sequence[int]) -> list[Any]:
        started = time.perf_counter()
        outputs = self.inner(frame, nodes)
        latency = time.perf_counter() - started
        self.recorder.planner_call(
            frame,
            list(nodes),
            [o.distance for o in outputs],
            [o.waypoints for o in outputs],
            latency,
            self.clock(),
        )
        return outputs


def tap_navigator(navigator: Any, recorder: FlightRecorder, planner: dict[str, Any]) -> bool:
    """Record a VLFly navigator's planner calls, its route images and its planner settings
    (`planner`: the checkpoint and threads, to rebuild it). False (nothing tapped) for a
    navigator without a planner or a route in its `info()` (the goal seeker); one with both
    calls its planner as `navigator.predict`, which the tap replaces."""
    info = navigator.info()
    predict, route = info.predict, info.route
    if predict is None or route is None:
        return False
    navigator.predict = RecordingPredictor(predict, recorder)
    for index, image in enumerate(route.images):
        recorder.image("/route/image", image, f"node {index}")
    recorder.metadata(
        "planner",
        {
            **planner,
            "nodes": len(route.images),
            "mirror_average": getattr(predict, "mirror_average", False),
            "context_size": getattr(predict, "context_size", ""),
        },
    )
    return True
