"""Real autopilots as test peers (`sitl/real_sitl.py`): a test needing one skips, naming
VLFLY_REAL_SITL_DIR, where the binaries are absent (a user's machine will not have them)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import pytest

from sitl import real_sitl
from sitl.real_sitl import ENV_VAR, RealAutopilot, sitl_dir

__all__ = ["ENV_VAR", "RealAutopilot", "arducopter", "px4_sih", "require", "sitl_dir"]


def require(kind: str) -> Path:
    """The SITL folder holding `kind` ("px4" / "arducopter"), or skip naming the variable."""
    try:
        return real_sitl.require(kind)
    except real_sitl.RealSitlUnavailable as missing:
        pytest.skip(str(missing))


@contextlib.contextmanager
def px4_sih(instance: int = 7, settle_s: float = 5.0, **params: float) -> Iterator[RealAutopilot]:
    require("px4")
    with real_sitl.px4_sih(instance, settle_s, **params) as autopilot:
        yield autopilot


@contextlib.contextmanager
def arducopter(instance: int = 7, speedup: int = 4) -> Iterator[RealAutopilot]:
    require("arducopter")
    with real_sitl.arducopter(instance, speedup) as autopilot:
        yield autopilot
