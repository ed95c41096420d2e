"""What an emulated autopilot observed, as JSON lines: the ground truth of the fault tests.

Every setpoint and command it received (from whom, on which link, with what result), every
mode and arming change (and why), a pose sample at 10 Hz, the STATUSTEXT its peers sent, and
what it refused. Time stamps are `time.monotonic()`: on Linux CLOCK_MONOTONIC is one clock for
every process of the machine, so a test can set them beside the companion's own report (its
failsafe timeline uses the same clock) and measure how long each reaction took.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, TextIO


class FlightRecorder:
    """Appends one JSON object per line, flushed per line (a killed process loses nothing)."""

    def __init__(self, path: Path, pose_period_s: float = 0.1) -> None:
        self.path = path
        self.pose_period_s = pose_period_s
        self._file: TextIO | None = path.open("a", buffering=1, encoding="utf-8")
        self._next_pose_s = -math.inf

    def write(self, kind: str, time_s: float, **fields: Any) -> None:
        if self._file is None:
            return
        record = {"t": round(time_s, 4), "kind": kind, **fields}
        self._file.write(json.dumps(record, default=_plain) + "\n")

    def pose_due(self, time_s: float) -> bool:
        if time_s < self._next_pose_s:
            return False
        self._next_pose_s = time_s + self.pose_period_s
        return True

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return str(value)


def read_records(path: Path) -> list[dict[str, Any]]:
    """The records of a recorder file (for tests and reports); a torn last line is skipped."""
    records = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records
