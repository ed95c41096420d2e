"""The goal-retriever interface and the pure scoring rule shared by every backend.

A retriever maps images and texts into one embedding space (rows L2-normalised). Scoring is
CLIP's: cosine similarity times the model's logit scale, softmax over the pool. The softmax is
over the *pool*, so probabilities say "which of these images", not "is this a match"; the
ambiguity flag (low top-1 probability or a small top-1/top-2 margin) lets the mission runner
ask the operator instead of guessing, which is where the paper's indirect-instruction failures
come from.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

DEFAULT_MIN_TOP1_P = 0.5
DEFAULT_MIN_MARGIN = 0.2


class GoalRetriever(ABC):
    """Embeds goal images and text prompts into a shared, L2-normalised space.

    `model_id` names the weights *and* preprocessing: the embedding cache is keyed by it, so two
    retrievers with the same id must produce the same embeddings for the same file.
    """

    model_id: str
    logit_scale: float

    @abstractmethod
    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """RGB uint8 arrays (H, W, 3) -> float32 (N, D), rows L2-normalised."""

    @abstractmethod
    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """Prompts -> float32 (N, D), rows L2-normalised."""


def l2_normalise(vectors: np.ndarray) -> np.ndarray:
    vectors = np.asarray(vectors, dtype=np.float32)
    norms = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors / np.maximum(norms, 1e-12)


@dataclass(frozen=True)
class PoolScores:
    """A pool ranked for one query; arrays are in rank order (best first)."""

    order: np.ndarray  # pool indices, best first
    cosine: np.ndarray  # cosine similarity of each ranked image
    p: np.ndarray  # softmax probability over the whole pool
    ambiguous: bool
    reason: str | None  # why it is ambiguous, for the operator


def ambiguity(p_sorted: np.ndarray, min_top1_p: float, min_margin: float) -> str | None:
    """Why a ranking (probabilities best first) is too unsure to fly on, or None."""
    if p_sorted.size == 0:
        return "empty pool"
    top1 = float(p_sorted[0])
    top2 = float(p_sorted[1]) if p_sorted.size > 1 else 0.0
    if top1 < min_top1_p:
        return f"top-1 probability {top1:.2f} < {min_top1_p:.2f}"
    if top1 - top2 < min_margin:
        return f"top-1/top-2 margin {top1 - top2:.2f} < {min_margin:.2f}"
    return None


def score_pool(
    text_embedding: np.ndarray,
    pool_embeddings: np.ndarray,
    logit_scale: float,
    min_top1_p: float = DEFAULT_MIN_TOP1_P,
    min_margin: float = DEFAULT_MIN_MARGIN,
) -> PoolScores:
    """Cosine x logit scale, softmax over the pool, full ranking and the ambiguity flag.

    Inputs must already be L2-normalised (every backend guarantees it), so the cosine is one
    matrix-vector product: ~0.1 ms for 1000 x 512 on one core.
    """
    query = np.asarray(text_embedding, dtype=np.float32).reshape(-1)
    pool = np.asarray(pool_embeddings, dtype=np.float32)
    if pool.ndim != 2 or pool.shape[0] == 0:
        raise ValueError("pool_embeddings must be a non-empty (N, D) matrix")
    if pool.shape[1] != query.shape[0]:
        raise ValueError(f"dimension mismatch: pool {pool.shape[1]} vs text {query.shape[0]}")
    cosine = pool @ query
    logits = logit_scale * cosine.astype(np.float64)
    weights = np.exp(logits - logits.max())
    p = weights / weights.sum()
    order = np.argsort(-p, kind="stable")
    p_sorted = p[order]
    reason = ambiguity(p_sorted, min_top1_p, min_margin)
    return PoolScores(
        order=order,
        cosine=cosine[order],
        p=p_sorted,
        ambiguous=reason is not None,
        reason=reason,
    )
