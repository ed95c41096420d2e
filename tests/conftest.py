"""Shared test set-up, run before any test module is imported.

1. Hide triton. The render tests bring up Mesa's EGL, which loads Mesa's own LLVM; if triton
   (pulled in by torch via transformers / torchvision) later loads its LLVM into the same
   process, the process segfaults. CPU inference never needs triton, and torch treats a
   missing triton as "no triton". (Processes that only fly or only render are unaffected.)
2. Pick the offscreen GL backend (EGL, else OSMesa) before anything imports mujoco.
"""

import sys

sys.modules.setdefault("triton", None)  # type: ignore[assignment]

from sitl.world import configure_offscreen_gl  # noqa: E402

configure_offscreen_gl()

import pytest  # noqa: E402

# Tests that fly in real time (separate processes, wall-clock deadlines) run one after another
# on one xdist worker, so two of them never compete for the 2 cores; the others spread freely.
_REALTIME_MARKS = ("sitl", "real_sitl", "network")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("loose_timing"):
            continue  # deadlines of seconds: it may share the cores with anything
        if any(item.get_closest_marker(mark) for mark in _REALTIME_MARKS):
            item.add_marker(pytest.mark.xdist_group("realtime"))
