"""What the stream benchmarks share: the interval statistics of a periodic stream, and the
numpy stand-in for a planner step (run as `python bench/<name>.py`, so this sits beside them)."""

from __future__ import annotations

import numpy as np

_A = np.random.default_rng(0).standard_normal((200, 200))


def numpy_work(n: int) -> float:
    """`n` steps of matmul + tanh: releases the GIL the way torch kernels do."""
    x = _A
    for _ in range(n):
        x = np.tanh(x @ _A)
    return float(x[0, 0])


def interval_stats(
    times: list[float], period_s: float, digits: int | None = None
) -> dict[str, float]:
    """Rate and |interval - period| percentiles of a stream's send or arrival times."""
    if len(times) < 3:
        return {"count": len(times)}
    t = np.asarray(times)
    errors = np.abs(np.diff(t) - period_s)
    stats = {
        "achieved_rate_hz": (len(t) - 1) / (t[-1] - t[0]),
        "interval_error_p50_ms": float(np.percentile(errors, 50) * 1e3),
        "interval_error_p99_ms": float(np.percentile(errors, 99) * 1e3),
        "interval_error_max_ms": float(errors.max() * 1e3),
    }
    if digits is not None:
        stats = {k: round(v, digits) for k, v in stats.items()}
    return {"count": len(times), **stats}
