"""Rank a goal pool against a text prompt: pool embeddings once, then one text embedding and
one matrix-vector product per query."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.retrieval.base import (
    DEFAULT_MIN_MARGIN,
    DEFAULT_MIN_TOP1_P,
    GoalRetriever,
    score_pool,
)
from models.retrieval.cache import CacheStats, EmbeddingCache
from models.retrieval.pool import GoalPool, load_rgb


@dataclass(frozen=True)
class RankedImage:
    path: Path
    route: str | None
    label: str
    p: float  # softmax probability over the pool
    score: float  # cosine similarity (the logit is score * logit_scale)

    def as_dict(self) -> dict:
        """One ranking row as `vlfly ground --json` writes it."""
        return {
            "image": str(self.path),
            "route": self.route,
            "label": self.label,
            "p": self.p,
            "score": self.score,
        }


@dataclass(frozen=True)
class Ranking:
    prompt: str
    entries: list[RankedImage]  # best first; all of them unless top_k was given
    ambiguous: bool
    latency_ms: float  # text embedding + scoring (pool embeddings were ready)
    reason: str | None = None  # why it is ambiguous

    @property
    def best(self) -> RankedImage:
        return self.entries[0]

    def as_dict(self) -> dict:
        """JSON-ready form (the `vlfly ground --json` shape: ranking of {image, p, ...})."""
        return {
            "prompt": self.prompt,
            "ranking": [e.as_dict() for e in self.entries],
            "ambiguous": self.ambiguous,
            "reason": self.reason,
            "latency_ms": self.latency_ms,
        }


class GoalRanker:
    """Owns a retriever, a pool and their cached embeddings; `rank` is thread-safe."""

    def __init__(
        self,
        retriever: GoalRetriever,
        pool: GoalPool,
        cache: EmbeddingCache | None = None,
        batch_size: int = 16,
    ) -> None:
        self.retriever = retriever
        self.pool = pool
        self.cache = cache
        self.batch_size = batch_size
        self._embeddings: np.ndarray | None = None
        self._lock = threading.Lock()
        self.last_prepare_stats: CacheStats | None = None
        self.last_prepare_s: float | None = None

    def _compute(self, paths: list[Path]) -> np.ndarray:
        return self.retriever.embed_images([load_rgb(path) for path in paths])

    def prepare(self) -> np.ndarray:
        """Load (or compute and cache) the pool embeddings; later calls are free."""
        with self._lock:
            if self._embeddings is None:
                start = time.perf_counter()
                paths = self.pool.paths()
                if self.cache is not None:
                    matrix, stats = self.cache.embed_files(
                        self.retriever.model_id, paths, self._compute, self.batch_size
                    )
                else:
                    chunks = [
                        self._compute(paths[i : i + self.batch_size])
                        for i in range(0, len(paths), self.batch_size)
                    ]
                    matrix = np.concatenate(chunks).astype(np.float32)
                    stats = CacheStats(hits=0, misses=len(paths))
                self._embeddings = matrix
                self.last_prepare_stats = stats
                self.last_prepare_s = time.perf_counter() - start
            return self._embeddings

    @property
    def pool_embeddings(self) -> np.ndarray:
        return self.prepare()

    def rank(
        self,
        prompt: str,
        top_k: int | None = None,
        min_top1_p: float = DEFAULT_MIN_TOP1_P,
        min_margin: float = DEFAULT_MIN_MARGIN,
    ) -> Ranking:
        pool_embeddings = self.prepare()
        start = time.perf_counter()
        text = self.retriever.embed_text([prompt])[0]
        scores = score_pool(
            text, pool_embeddings, self.retriever.logit_scale, min_top1_p, min_margin
        )
        latency_ms = (time.perf_counter() - start) * 1000.0
        count = len(scores.order) if top_k is None else max(1, min(top_k, len(scores.order)))
        entries = []
        for rank in range(count):
            entry = self.pool.entries[int(scores.order[rank])]
            entries.append(
                RankedImage(
                    path=entry.path,
                    route=entry.route,
                    label=entry.label,
                    p=float(scores.p[rank]),
                    score=float(scores.cosine[rank]),
                )
            )
        return Ranking(
            prompt=prompt,
            entries=entries,
            ambiguous=scores.ambiguous,
            latency_ms=latency_ms,
            reason=scores.reason,
        )
