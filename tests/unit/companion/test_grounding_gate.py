"""The grounding gate: wrong goals at or under 5 % with the defaults, on instructions never used
to choose them (models/data/grounding_heldout.yaml), over both bundled pools; and the operating
curve's choice rule (sitl/eval/gate_curve.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.grounding import Grounder
from companion.grounding_config import GroundingConfig
from models.instruction import load_grounding_set
from sitl.eval.gate_curve import Gate, choose, pareto, rates

DATA = Path(__file__).resolve().parents[3] / "models" / "data"
HELDOUT = load_grounding_set(DATA / "grounding_heldout.yaml")


@pytest.mark.parametrize(("pool", "at_least_correct"), [("goal_pool", 11), ("goal_pool_sitl", 11)])
def test_the_default_gate_flies_at_most_5_percent_of_heldout_instructions_to_a_wrong_goal(
    pool, at_least_correct
):
    grounder = Grounder(GroundingConfig(pool=DATA / pool))
    flown = [(e, grounder.ground(e.instruction)) for e in HELDOUT]
    wrong = [(e.instruction, o.ranking.best.label) for e, o in flown
             if not o.ambiguous and o.ranking.best.label != e.item]  # fmt: skip
    correct = sum(not o.ambiguous and o.ranking.best.label == e.item for e, o in flown)
    assert len(wrong) <= 0.05 * len(HELDOUT), wrong
    # Measured 11 of 40 on each pool (the SITL pool has 5 of the 10 items): the gate refuses,
    # it does not refuse everything.
    assert correct >= at_least_correct


def test_a_pool_without_the_item_is_refused_because_its_best_image_is_something_else():
    grounder = Grounder(GroundingConfig(pool=DATA / "goal_pool_sitl", min_top1_p=0.0,
                                        min_margin=0.0))  # fmt: skip
    outcome = grounder.ground("fly to the old coins")  # no coins among the SITL goal views
    assert outcome.item == "coins" and outcome.ambiguous
    assert "looks more like" in outcome.ranking.reason
    assert not grounder.ground("fly to the cat").ambiguous  # the cat is there, and looks it


def _rows(p1, correct, cycle, flyable=None):
    n = len(p1)
    return {
        "p1": np.array(p1, dtype=float),
        "margin": np.array(p1, dtype=float),
        "cos1": np.ones(n),
        "enc_margin": np.ones(n),
        "agree": np.ones(n, dtype=bool),
        "cycle": np.array(cycle, dtype=bool),
        "correct": np.array(correct, dtype=bool),
        "flyable": np.ones(n, dtype=bool) if flyable is None else np.array(flyable, dtype=bool),
        "kind": np.array(["direct"] * n),
    }


def test_the_choice_refuses_least_within_the_wrong_goal_budget():
    # Two wrong rankings: one at p 0.95 that only the cycle check catches, one at p 0.55.
    rows = _rows(
        p1=[0.99, 0.97, 0.92, 0.6, 0.95, 0.55],
        correct=[True, True, True, True, False, False],
        cycle=[True, True, True, True, False, True],
    )
    chosen = choose({"pool": rows}, max_wrong=0.0)
    assert chosen is not None and chosen.cycle_consistent  # p or margin takes the 0.55 one
    result = rates(chosen, rows)
    assert result.wrong == 0.0 and result.correct == pytest.approx(4 / 6)  # the 0.6 one too
    front = pareto([(g, rates(g, rows)) for g in (Gate(), chosen, Gate(min_top1_p=0.99))])
    assert [r.wrong for _, r in front] == sorted(r.wrong for _, r in front)
    assert choose({"pool": rows}, max_wrong=-1.0) is None  # no gate can do better than none
