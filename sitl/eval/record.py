"""An evaluation record: several `vlfly eval --json` files merged, per-layout rows kept.

Why: the JSON of a run keeps every failed episode's trajectory (megabytes on `barrier`), too
much to commit; the per-layout outcomes are what `vlfly eval compare` needs to pair a new run
with the committed one without flying the baselines again
(`models/planner/checkpoints/vint_lite_sitl_eval_seed0.json` is written by this).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sitl.eval.paired import load_summaries

# Dropped from each summary: trajectories (the bulk) and the machine-dependent run time.
_DROPPED_ROW_FIELDS = ("trajectory_ne",)
_DROPPED_SUMMARY_FIELDS = ("wall_s",)
DECIMALS = 3  # per-row floats (metres, SPL): millimetres are below what a flight can tell


def compact_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary with its rows' trajectories left out and their floats rounded."""
    out = {k: v for k, v in summary.items() if k not in _DROPPED_SUMMARY_FIELDS}
    out["per_episode"] = [
        {
            k: round(v, DECIMALS) if isinstance(v, float) else v
            for k, v in row.items()
            if k not in _DROPPED_ROW_FIELDS
        }
        for row in summary["per_episode"]
    ]
    return out


def write_record(out: str | Path, paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """Merge the summaries of ``paths`` (each file checked by `load_summaries`) into ``out``."""
    summaries = [compact_summary(s) for path in paths for s, _ in load_summaries(path)]
    Path(out).write_text(json.dumps(summaries, separators=(",", ":")))
    return summaries
