"""The grounding gate's operating curve: wrong goals against refusals, and the defaults from it.

A refusal is safe; a wrong goal is not. For each instruction of a grounding set and each goal
pool this grounds the instruction as `vlfly fly --instruction` does (encoder -> `a photo of
<item>` -> retriever over the pool) and keeps the signals a gate can use:

- `p1`, `margin`: the retriever's top-1 softmax probability and top-1 minus top-2 (today's gate);
- `cos1`: the top-1 image's raw cosine to the prompt. The softmax is relative to the pool, so
  a pool that lacks the item still gives some image p ~ 1; the cosine says whether the item's
  evidence is there at all;
- `enc_margin`: the MiniLM cosine of the instruction to its chosen item minus the runner-up's
  (the encoder itself unsure between two items);
- `agree`: the same top-1 image under prompt variants ("a photo of X", "a picture of X", "X");
- `cycle`: the top-1 image, matched back against every item's prompt, is nearest the chosen
  item (the image shows what was asked for, not merely the least unlike thing in the pool).

An outcome is `correct` (flies to the pool's image of the instructed item), `wrong` (flies
anywhere else, including any image when the pool lacks the item) or `refused`. A gate refuses
when any signal is under its threshold. The sweep reports every gate's rates, the gates on the
wrong-vs-refused Pareto front, and the gate that refuses least while keeping wrong goals at or
under `--max-wrong` on every pool of the tuning set; then that gate's rates on the held-out set.

    python -m sitl.eval.gate_curve [--tune models/data/grounding_set.yaml]
        [--heldout models/data/grounding_heldout.yaml] [--pool DIR ...] [--json out.json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
DEFAULT_POOLS = (
    REPO / "models" / "data" / "goal_pool",
    REPO / "models" / "data" / "goal_pool_sitl",
)
VARIANTS = ("a photo of {}", "a picture of {}", "{}")

P1 = (0.0, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
MARGIN = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
COS1 = (0.0, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6)
ENC_MARGIN = (0.0, 0.02, 0.04, 0.06, 0.08, 0.1)
AGREE = (False, True)
CYCLE = (False, True)


@dataclass(frozen=True)
class Gate:
    min_top1_p: float = 0.0
    min_margin: float = 0.0
    min_cosine: float = 0.0
    min_encoder_margin: float = 0.0
    prompt_agreement: bool = False
    cycle_consistent: bool = False

    def refuses(self, rows: dict[str, np.ndarray]) -> np.ndarray:
        return (
            (rows["p1"] < self.min_top1_p)
            | (rows["margin"] < self.min_margin)
            | (rows["cos1"] < self.min_cosine)
            | (rows["enc_margin"] < self.min_encoder_margin)
            | (self.prompt_agreement & ~rows["agree"])
            | (self.cycle_consistent & ~rows["cycle"])
        )


@dataclass
class Rates:
    instructions: int
    correct: float
    wrong: float
    refused: float
    refused_when_flyable: float  # the pool had the item, and the gate refused

    def line(self) -> str:
        return (
            f"correct {100 * self.correct:5.1f}%  wrong {100 * self.wrong:5.1f}%  refused "
            f"{100 * self.refused:5.1f}% (of flyable {100 * self.refused_when_flyable:5.1f}%)"
        )


def ground_rows(examples, pool_dir: Path, items) -> dict[str, np.ndarray]:
    """The gate's signals for every example over one pool (see the module docstring)."""
    from companion.grounding import Grounder
    from companion.grounding_config import GroundingConfig
    from models.instruction.base import photo_prompt
    from models.instruction.embedding import EmbeddingEncoder

    grounder = Grounder(
        GroundingConfig(pool=pool_dir, min_top1_p=0.0, min_margin=0.0, cycle_check=False)
    )
    scorer = EmbeddingEncoder()
    labels = [e.label for e in grounder.pool.entries]
    prompts = [photo_prompt(item.name) for item in items]
    item_text = grounder.retriever.embed_text(prompts)  # [items, D]
    pool_images = grounder.ranker.pool_embeddings  # [pool, D]
    image_item = np.argmax(pool_images @ item_text.T, axis=1)  # each image's nearest item
    index_of = {str(e.path): k for k, e in enumerate(grounder.pool.entries)}
    names = [item.name for item in items]
    rows: dict[str, list] = {
        k: [] for k in ("p1", "margin", "cos1", "enc_margin", "agree", "cycle")
    }
    rows.update(correct=[], flyable=[], kind=[])
    for example in examples:
        outcome = grounder.ground(example.instruction)
        entries = outcome.ranking.entries
        p = [e.p for e in entries]
        rows["p1"].append(p[0])
        rows["margin"].append(p[0] - (p[1] if len(p) > 1 else 0.0))
        rows["cos1"].append(entries[0].score)
        scores = np.sort(scorer.scores(example.instruction, items))[::-1]
        rows["enc_margin"].append(float(scores[0] - scores[1]))
        tops = {
            grounder.ranker.rank(v.format(outcome.item or example.instruction)).best.path
            for v in VARIANTS
        }
        rows["agree"].append(len(tops) == 1 and entries[0].path in tops)
        nearest = names[int(image_item[index_of[str(entries[0].path)]])]
        rows["cycle"].append(outcome.item is None or nearest == outcome.item)
        rows["correct"].append(entries[0].label == example.item)
        rows["flyable"].append(example.item in labels)
        rows["kind"].append(example.kind)
    return {k: np.array(v) for k, v in rows.items()}


def rates(gate: Gate, rows: dict[str, np.ndarray]) -> Rates:
    refused = gate.refuses(rows)
    flown = ~refused
    flyable = rows["flyable"]
    n = len(refused)
    return Rates(
        instructions=n,
        correct=float((flown & rows["correct"]).sum() / n),
        wrong=float((flown & ~rows["correct"]).sum() / n),
        refused=float(refused.sum() / n),
        refused_when_flyable=float((refused & flyable).sum() / max(1, flyable.sum())),
    )


def all_gates() -> list[Gate]:
    return [Gate(*combo) for combo in itertools.product(P1, MARGIN, COS1, ENC_MARGIN, AGREE, CYCLE)]


def pareto(points: list[tuple[Gate, Rates]]) -> list[tuple[Gate, Rates]]:
    """The gates no other gate beats on both wrong and refused (fewest refusals per wrong)."""
    front, best_refused = [], np.inf
    for gate, r in sorted(points, key=lambda gr: (gr[1].wrong, gr[1].refused)):
        if r.refused < best_refused - 1e-12:
            front.append((gate, r))
            best_refused = r.refused
    return front


def choose(tuning: dict[str, dict[str, np.ndarray]], max_wrong: float) -> Gate | None:
    """Fewest refusals (summed over pools) with wrong <= max_wrong on every pool; ties: the
    simplest gate (fewest signals on, then the lowest thresholds)."""
    best, best_key = None, None
    for gate in all_gates():
        per_pool = [rates(gate, rows) for rows in tuning.values()]
        if any(r.wrong > max_wrong + 1e-12 for r in per_pool):
            continue
        signals = sum(
            (gate.min_top1_p > 0, gate.min_margin > 0, gate.min_cosine > 0,
             gate.min_encoder_margin > 0, gate.prompt_agreement, gate.cycle_consistent)
        )  # fmt: skip
        key = (sum(r.refused for r in per_pool), signals, asdict(gate).__repr__())
        if best_key is None or key < best_key:
            best, best_key = gate, key
    return best


def main(argv: Sequence[str] | None = None) -> int:
    from models.instruction import GROUNDING_SET_PATH, load_grounding_items, load_grounding_set

    parser = argparse.ArgumentParser(prog="gate_curve", description=__doc__.split("\n")[0])
    parser.add_argument("--tune", type=Path, default=GROUNDING_SET_PATH)
    parser.add_argument("--heldout", type=Path,
                        default=REPO / "models" / "data" / "grounding_heldout.yaml")  # fmt: skip
    parser.add_argument("--pool", type=Path, action="append", default=None)
    parser.add_argument("--max-wrong", type=float, default=0.05)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    pools = args.pool or list(DEFAULT_POOLS)
    items = load_grounding_items(args.tune)
    sets = {"tuning": load_grounding_set(args.tune), "heldout": load_grounding_set(args.heldout)}
    rows = {
        name: {pool.name: ground_rows(examples, pool, items) for pool in pools}
        for name, examples in sets.items()
    }
    today = Gate(min_top1_p=0.5, min_margin=0.2)
    chosen = choose(rows["tuning"], args.max_wrong)
    report: dict = {"max_wrong": args.max_wrong, "today": asdict(today),
                    "chosen": None if chosen is None else asdict(chosen), "sets": {}}  # fmt: skip
    for set_name, per_pool in rows.items():
        report["sets"][set_name] = {}
        for pool_name, pool_rows in per_pool.items():
            entry = {"today": asdict(rates(today, pool_rows))}
            print(f"{set_name:8s} {pool_name:15s} today  {rates(today, pool_rows).line()}")
            if chosen is not None:
                entry["chosen"] = asdict(rates(chosen, pool_rows))
                for kind in ("direct", "indirect"):
                    part = {k: v[pool_rows["kind"] == kind] for k, v in pool_rows.items()}
                    entry[f"chosen_{kind}"] = asdict(rates(chosen, part))
                print(f"{'':8s} {'':15s} chosen {rates(chosen, pool_rows).line()}")
            if set_name == "tuning":
                front = pareto([(g, rates(g, pool_rows)) for g in all_gates()])
                entry["pareto"] = [{"gate": asdict(g), **asdict(r)} for g, r in front]
            report["sets"][set_name][pool_name] = entry
    print(f"chosen gate (wrong <= {args.max_wrong:.0%} on every tuning pool): {chosen}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
