"""Language grounding for a mission: instruction -> item -> goal image, with ambiguity gating.

Runs the two VLFly modules from `models/` in sequence: the instruction encoder turns the
operator's sentence into `a photo of <item>` (an item from the mission's list, never anything
else), and the goal retriever ranks the goal pool against that prompt. When the ranking is
ambiguous the caller must ask the operator or refuse: the paper's failures on indirect
instructions come from exactly this case, so we never guess.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import AmbiguousGoal as AmbiguousGoal  # re-exported: its old home
from companion.errors import VlflyError
from companion.grounding_config import GroundingConfig
from models.instruction import DEFAULT_ITEMS, EncodeResult, Item, build_encoder
from models.instruction.base import photo_prompt
from models.retrieval import (
    DEFAULT_POOL_DIR,
    EmbeddingCache,
    GoalPool,
    GoalRanker,
    Ranking,
    build_retriever,
)


@dataclass(frozen=True)
class GroundingOutcome:
    instruction: str
    encoder: EncodeResult
    ranking: Ranking
    latency_ms: dict[str, float] = field(default_factory=dict)

    @property
    def item(self) -> str | None:
        return self.encoder.item

    @property
    def prompt(self) -> str:
        return self.encoder.prompt

    @property
    def ambiguous(self) -> bool:
        return self.ranking.ambiguous

    def goal_summary(self) -> dict[str, Any]:
        """What an operator is shown of the chosen goal (MQTT P/goal)."""
        best = self.ranking.best
        return {
            "instruction": self.instruction,
            "item": self.item,
            "probability": best.p,
            "image": str(best.path),
            "ambiguous": self.ambiguous,
        }

    def to_dict(self, top_k: int | None = None) -> dict[str, Any]:
        entries = self.ranking.entries[:top_k] if top_k else self.ranking.entries
        return {
            "instruction": self.instruction,
            "item": self.item,
            "prompt": self.prompt,
            "encoder": {
                "backend": self.encoder.backend,
                "raw_reply": self.encoder.raw_reply,
                "fell_back": self.encoder.fell_back,
                "note": self.encoder.note,
            },
            "ranking": [e.as_dict() for e in entries],
            "goal_image": str(self.ranking.best.path),
            "ambiguous": self.ambiguous,
            "ambiguous_reason": self.ranking.reason,
            "latency_ms": self.latency_ms,
        }


class Grounder:
    """Holds the loaded encoder, retriever and (cached) pool embeddings for a mission."""

    def __init__(self, config: GroundingConfig) -> None:
        self.config = config
        started = time.perf_counter()
        self.items = (
            [Item(i.name, i.description) for i in config.items] if config.items else DEFAULT_ITEMS
        )
        self.encoder = build_encoder(config.encoder)
        self.retriever = build_retriever(config.retriever)
        self.pool = GoalPool.from_folder(config.pool or DEFAULT_POOL_DIR, config.pool_layout)
        self.ranker = GoalRanker(self.retriever, self.pool, EmbeddingCache(config.cache_dir))
        loaded = time.perf_counter()
        self.ranker.prepare()  # embeds new pool images once; cached on disk after that
        self._nearest_item = self._image_items() if config.cycle_check else None
        self.setup_ms = {
            "load_models": 1000 * (loaded - started),
            "prepare_pool": 1000 * (time.perf_counter() - loaded),
        }

    @property
    def pool_dir(self) -> Path:
        return self.pool.root

    def with_pool(self, folder: Path, layout: str = "routes") -> Grounder:
        """The same loaded models over another pool (evaluation grounds over one per layout)."""
        other = copy.copy(self)
        other.pool = GoalPool.from_folder(folder, layout)
        other.ranker = GoalRanker(self.retriever, other.pool, EmbeddingCache(self.config.cache_dir))
        other.ranker.prepare()
        other._nearest_item = other._image_items() if self.config.cycle_check else None
        return other

    def _image_items(self) -> dict[str, str]:
        """Each pool image's nearest item (its embedding against every item's prompt)."""
        prompts = self.retriever.embed_text([photo_prompt(item.name) for item in self.items])
        nearest = np.argmax(self.ranker.pool_embeddings @ prompts.T, axis=1)
        return {
            str(entry.path): self.items[int(k)].name
            for entry, k in zip(self.pool.entries, nearest, strict=True)
        }

    def _cycle_check(self, item: str | None, ranking: Ranking) -> Ranking:
        """Refuse a best image that, matched back against the items, is not the chosen item:
        the softmax is relative to the pool, so a pool without the item still has a "best"
        image (the gate's operating curve: `sitl/eval/gate_curve.py`)."""
        if self._nearest_item is None or item is None or ranking.ambiguous:
            return ranking
        looks_like = self._nearest_item.get(str(ranking.best.path), item)
        if looks_like == item:
            return ranking
        reason = f"the best image looks more like {looks_like!r} than {item!r}"
        return replace(ranking, ambiguous=True, reason=reason)

    def ground(self, instruction: str) -> GroundingOutcome:
        if not instruction.strip():
            raise VlflyError("the instruction is empty")
        started = time.perf_counter()
        encoded = self.encoder.encode(instruction, self.items)
        encoded_at = time.perf_counter()
        ranking = self.ranker.rank(
            encoded.prompt,
            min_top1_p=self.config.min_top1_p,
            min_margin=self.config.min_margin,
        )
        ranking = self._cycle_check(encoded.item, ranking)
        done = time.perf_counter()
        latency = {
            "encode": 1000 * (encoded_at - started),
            "retrieve": 1000 * (done - encoded_at),
            "total": 1000 * (done - started),
        }
        return GroundingOutcome(instruction, encoded, ranking, latency)


def format_outcome(outcome: GroundingOutcome, top_k: int = 5) -> str:
    lines = [
        f"instruction : {outcome.instruction}",
        f"item        : {outcome.item}   ({outcome.encoder.backend}"
        + (f", fell back: {outcome.encoder.note}" if outcome.encoder.fell_back else "")
        + ")",
        f"prompt      : {outcome.prompt}",
        f"ambiguous   : {outcome.ambiguous}"
        + (f" ({outcome.ranking.reason})" if outcome.ranking.reason else ""),
        "ranking     :",
    ]
    for rank, entry in enumerate(outcome.ranking.entries[:top_k], start=1):
        name = entry.route or entry.path.name
        lines.append(f"  {rank}. p={entry.p:.3f}  {name}")
    lat = outcome.latency_ms
    lines.append(
        f"latency     : encode {lat['encode']:.1f} ms, retrieve {lat['retrieve']:.1f} ms, "
        f"total {lat['total']:.1f} ms"
    )
    return "\n".join(lines)
