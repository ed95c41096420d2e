"""The `recorder:` section: where and how much the flight recorder writes."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from companion.config_base import StrictConfig


class RecorderConfig(StrictConfig):
    """The flight recorder: one MCAP file per flight (`vlfly replay`, `vlfly report`, Foxglove)."""

    enabled: bool = True
    dir: Path = Field(default=Path("out/flights"), description="where `vlfly fly` writes flights")
    camera_hz: float = Field(default=2.0, ge=0, le=60, description="camera frames kept per second")
    max_mb: float = Field(default=500.0, gt=0, description="images stop here, everything at 1.1x")
