"""Navigators for the fault-injection suite, loaded by `vlfly fly` in its own process through
the profile's
`planner: {type: python, target: "tests.support.fault_navigators:NAME", options: {...}}`.

They are the `planner: python` seam a researcher's own navigator plugs into; here each one
flies towards the profile's goal (the telemetry goal seeker) and misbehaves on cue: raises,
never returns, returns NaN or inf, or steers at the geofence. `after_s` counts from the first
navigation call; the time of the first faulty call is written to `mark_file` (monotonic clock)
so the test knows exactly when the fault began.
"""

from __future__ import annotations

import math
import random
import threading
import time
from pathlib import Path
from typing import Any

from companion.builders import build_goal_seeker
from companion.control import NavigatorInfo
from companion.types import PositionNed, Telemetry, VelocityCommand


class FaultyNavigator:
    """The goal seeker, until `after_s`; then `fault` on every call."""

    def __init__(self, profile: Any, options: dict[str, Any]) -> None:
        self.inner = build_goal_seeker(profile)
        self.goal = self.inner.goal
        self.fault = options.get("fault")
        self.after_s = float(options.get("after_s", 1.0))
        self.mark_file = options.get("mark_file")
        self.uses_camera = bool(options.get("uses_camera", False))
        self.started: float | None = None
        self.frames = 0
        self._marked = False

    def _mark(self, now_s: float) -> None:
        if self.mark_file and not self._marked:
            self._marked = True
            Path(self.mark_file).write_text(f"{now_s:.6f}\n")

    def command(self, telemetry: Telemetry, now_s: float, frame: Any = None) -> VelocityCommand:
        if frame is not None:
            self.frames += 1
        self.started = now_s if self.started is None else self.started
        if self.fault is not None and now_s - self.started >= self.after_s:
            self._mark(time.monotonic())
            if self.fault == "raise":
                raise RuntimeError("injected navigator fault")
            if self.fault == "hang":
                threading.Event().wait()  # forever: only the process's exit ends it
            if self.fault == "nan":
                return VelocityCommand(math.nan, 0.0, math.nan, 0.0, now_s)
            if self.fault == "inf":
                return VelocityCommand(math.inf, 0.0, 0.0, 0.0, now_s)
        return self.inner.command(telemetry, now_s, frame)

    def reached(self, position: PositionNed) -> bool:
        return self.inner.reached(position)

    def distance_to_goal_m(self, position: PositionNed) -> float:
        return self.inner.distance_to_goal_m(position)

    def info(self) -> NavigatorInfo:
        return NavigatorInfo(goal=self.goal)


class FencePusher:
    """Flies at full speed on a random heading and turns towards a new random heading every
    `turn_every_s`: a navigator that keeps steering out of the fence, never arriving. The first
    leg lasts `first_leg_s` (default `turn_every_s`): long enough, and the fence is reached
    whatever the timing of the turns."""

    def __init__(self, profile: Any, options: dict[str, Any]) -> None:
        self.rng = random.Random(int(options.get("seed", 0)))
        self.speed = float(profile.limits.max_forward_m_s)
        self.turn_every_s = float(options.get("turn_every_s", 3.0))
        self.first_leg_s = float(options.get("first_leg_s", self.turn_every_s))
        self.heading = self.rng.uniform(-math.pi, math.pi)
        self.next_turn_s: float | None = None
        self.goal = (math.nan, math.nan)

    def command(self, telemetry: Telemetry, now_s: float, frame: Any = None) -> VelocityCommand:
        if self.next_turn_s is None or now_s >= self.next_turn_s:
            first = self.next_turn_s is None
            self.next_turn_s = now_s + (self.first_leg_s if first else self.turn_every_s)
            self.heading = self.rng.uniform(-math.pi, math.pi)
        yaw = telemetry.attitude.yaw_rad if telemetry.attitude else 0.0
        error = math.remainder(self.heading - yaw, 2 * math.pi)
        return VelocityCommand(self.speed, 0.0, 0.0, max(-1.0, min(1.0, 2.0 * error)), now_s)

    def reached(self, position: PositionNed) -> bool:
        return False

    def distance_to_goal_m(self, position: PositionNed) -> float:
        return math.nan

    def info(self) -> NavigatorInfo:
        return NavigatorInfo(goal=self.goal)


def faulty(profile: Any, options: dict[str, Any]) -> FaultyNavigator:
    return FaultyNavigator(profile, options)


def fence_pusher(profile: Any, options: dict[str, Any]) -> FencePusher:
    return FencePusher(profile, options)
