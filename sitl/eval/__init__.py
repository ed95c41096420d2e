"""Evaluation harness: the paper's metrics, classical baselines, seeds and the episode runner.

``python -m sitl.eval --scenario barrier --episodes 50 --method apf --method expert`` prints a
paper-style table; see ``sitl.eval.__main__`` for the options.
"""

from sitl.eval.metrics import SUCCESS_RADIUS_M, EpisodeMetrics, aggregate, episode_metrics
from sitl.eval.seeds import EVAL_SEED_START, HELD_OUT_SCENARIOS, eval_seeds, train_seeds

__all__ = [
    "EVAL_SEED_START",
    "HELD_OUT_SCENARIOS",
    "SUCCESS_RADIUS_M",
    "EpisodeMetrics",
    "aggregate",
    "episode_metrics",
    "eval_seeds",
    "train_seeds",
]
