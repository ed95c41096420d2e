"""`embedding` backend: MiniLM cosine similarity between the instruction and each item.

No LLM: each item is embedded as "name: description" and the closest one wins. It is fast
(~10 ms), always available offline and never names something off the list, which is why it is
the fallback of every LLM backend.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from models.instruction.base import EncodeResult, InstructionEncoder, Item, photo_prompt


class EmbeddingEncoder(InstructionEncoder):
    """Nearest item by sentence-embedding cosine; the raw reply lists the top scores."""

    backend = "embedding"

    def __init__(self, model_path: str | None = None) -> None:
        from models.text_embedding import shared_embedder

        self._embedder = shared_embedder(model_path)
        self._item_cache: dict[tuple[str, ...], np.ndarray] = {}

    def _item_vectors(self, items: Sequence[Item]) -> np.ndarray:
        labels = tuple(item.label for item in items)
        vectors = self._item_cache.get(labels)
        if vectors is None:
            vectors = self._embedder.encode(list(labels))
            if len(self._item_cache) > 16:  # mission lists are few; keep memory bounded
                self._item_cache.clear()
            self._item_cache[labels] = vectors
        return vectors

    def scores(self, instruction: str, items: Sequence[Item]) -> np.ndarray:
        """Cosine similarity of the instruction to each item, in list order."""
        query = self._embedder.encode([instruction])[0]
        return self._item_vectors(items) @ query

    def _encode(
        self, instruction: str, items: list[Item], previous_reply: str | None
    ) -> EncodeResult:
        scores = self.scores(instruction, items)
        order = np.argsort(-scores)
        best = items[int(order[0])].name
        ranking = ", ".join(f"{items[int(i)].name}={scores[int(i)]:.3f}" for i in order[:3])
        return EncodeResult(
            item=best,
            prompt=photo_prompt(best),
            raw_reply=f"cosine top-3: {ranking}",
            backend=self.backend,
        )
