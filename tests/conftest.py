"""Shared test set-up: pick the offscreen GL backend before anything imports mujoco."""

from sitl.world import configure_offscreen_gl

configure_offscreen_gl()
