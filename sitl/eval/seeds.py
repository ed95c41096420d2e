"""Disjoint layout-seed ranges, so no evaluation layout is ever seen in training.

- Training seeds: [0, 10000). Evaluation seeds: [100000, ...).
- Validation seeds: [9000, 10000), inside the training range but never flown for data:
  ``train_seeds`` (and so every ``vlfly train data`` run) refuses them.
- The ``barrier`` family is held out of training entirely (the paper evaluates it as the
  unseen, hard environment): ``train_seeds("barrier", ...)`` refuses, and training code must
  draw only from ``TRAINING_SCENARIOS``.
"""

from __future__ import annotations

from sitl.world import SCENARIOS

TRAIN_SEED_START = 0
TRAIN_SEED_END = 10_000  # exclusive
EVAL_SEED_START = 100_000
VALIDATION_SEED_START = 9_000  # training range, kept out of every data run
HELD_OUT_SCENARIOS: tuple[str, ...] = ("barrier",)
TRAINING_SCENARIOS: tuple[str, ...] = tuple(s for s in SCENARIOS if s not in HELD_OUT_SCENARIOS)


def _check_scenario(scenario: str) -> None:
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")


def eval_seeds(scenario: str, n: int, base_seed: int = 0) -> list[int]:
    """``n`` evaluation layout seeds: EVAL_SEED_START + base_seed + i. The same list for every
    method, so all methods fly the same layouts from the same start."""
    _check_scenario(scenario)
    if n < 0 or base_seed < 0:
        raise ValueError("n and base_seed must be non-negative")
    return [EVAL_SEED_START + base_seed + i for i in range(n)]


def train_seeds(scenario: str, n: int, base_seed: int = 0) -> list[int]:
    """``n`` layout seeds to record data on: inside [TRAIN_SEED_START, VALIDATION_SEED_START),
    so a data run can never reach the validation layouts that choose checkpoints."""
    _check_scenario(scenario)
    if scenario in HELD_OUT_SCENARIOS:
        raise ValueError(f"{scenario!r} is held out of training (evaluation only)")
    return data_seed_range(base_seed, n)


def data_seed_range(base_seed: int, n: int) -> list[int]:
    """Seeds ``base_seed .. base_seed+n-1``, refused unless all lie below the validation
    layouts (also for a held-out family recorded with ``--allow-held-out``)."""
    if n < 0 or base_seed < 0 or base_seed + n > VALIDATION_SEED_START:
        raise ValueError(
            f"training seeds must lie in [{TRAIN_SEED_START}, {VALIDATION_SEED_START}): "
            f"{VALIDATION_SEED_START}-{TRAIN_SEED_END - 1} are the validation layouts"
        )
    return [TRAIN_SEED_START + base_seed + i for i in range(n)]


def validation_seeds(scenario: str, n: int, base_seed: int = 0) -> list[int]:
    """``n`` validation layout seeds: VALIDATION_SEED_START + base_seed + i, inside the
    training range but never flown for data (every data run so far used seeds under 9000).
    For choosing (a checkpoint, a default); headline figures use `eval_seeds`. ``barrier`` is
    allowed: flying it to compare chooses nothing it is trained on."""
    _check_scenario(scenario)
    if n < 0 or base_seed < 0 or VALIDATION_SEED_START + base_seed + n > TRAIN_SEED_END:
        raise ValueError(
            f"validation seeds must lie in [{VALIDATION_SEED_START}, {TRAIN_SEED_END})"
        )
    return [VALIDATION_SEED_START + base_seed + i for i in range(n)]


def is_eval_seed(seed: int) -> bool:
    return seed >= EVAL_SEED_START


def is_train_seed(seed: int) -> bool:
    return TRAIN_SEED_START <= seed < TRAIN_SEED_END
