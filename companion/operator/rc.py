"""The pilot's sticks as an operator input: a deflection means the pilot wants the aircraft.

Measured against where the sticks were when navigation began, not against 1500 us: with the
companion in control an idle throttle stick may sit anywhere (ArduPilot's SITL radio rests at
1000 us), and only a change says a hand is on the sticks.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

log = logging.getLogger(__name__)


@dataclass
class StickWatcher:
    """Pure: feed it RC samples, it says when the sticks leave their rest position."""

    channels: Sequence[int]  # 1-based channel numbers
    threshold_us: int
    reference: tuple[int, ...] | None = None
    deflected: bool = False  # inside a deflection episode (reported once per episode)

    def update(self, channels_us: Sequence[int]) -> str | None:
        """A description of a new deflection, or None (also while it lasts)."""
        values = [channels_us[c - 1] if c <= len(channels_us) else 0 for c in self.channels]
        if self.reference is None:
            if all(v for v in values):
                self.reference = tuple(values)
            return None
        moved = [
            (c, v, r)
            for c, v, r in zip(self.channels, values, self.reference, strict=True)
            if v and abs(v - r) > self.threshold_us
        ]
        if not moved:
            self.deflected = False
            return None
        if self.deflected:
            return None
        self.deflected = True
        return ", ".join(f"ch{c} {v} us (rest {r})" for c, v, r in moved)
