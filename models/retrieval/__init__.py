"""Goal retrievers (paper section III-C): rank a pool of goal images against a text prompt.

Backends are chosen by the `type:` key of `RetrieverConfig` and imported lazily, so importing
this package never loads torch, open_clip or transformers:
- `imagenet_conse`: offline default from shipped encoders (EfficientNet-Lite0 + MiniLM); not
  CLIP, see MODEL_CARD.md for what it cannot see.
- `open_clip`: any open_clip model + pretrained tag or local checkpoint file.
- `hf_clip`: a transformers CLIP/SigLIP folder (local files only).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from models.retrieval.base import (
    DEFAULT_MIN_MARGIN,
    DEFAULT_MIN_TOP1_P,
    GoalRetriever,
    PoolScores,
    score_pool,
)
from models.retrieval.cache import EmbeddingCache, default_cache_dir
from models.retrieval.pool import GoalPool, PoolEntry
from models.retrieval.ranker import GoalRanker, RankedImage, Ranking

DEFAULT_POOL_DIR = Path(__file__).resolve().parent.parent / "data" / "goal_pool"


class _Config(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", protected_namespaces=())


class OfflineRetrieverConfig(_Config):
    type: Literal["imagenet_conse"] = "imagenet_conse"
    top_k: int = Field(5, ge=1, le=1000, description="ImageNet classes mixed per image")
    logit_scale: float = Field(30.0, gt=0)
    minilm_path: str | None = None  # None = the packaged all-MiniLM-L6-v2
    device: str = "cpu"


class OpenClipRetrieverConfig(_Config):
    type: Literal["open_clip"] = "open_clip"
    model: str = "ViT-B-32"
    pretrained: str | None = None  # a tag (e.g. "openai", "laion2b_s34b_b79k") or a file path
    device: str = "cpu"
    model_config_path: str | None = None  # extra open_clip architecture JSON to register


class HfClipRetrieverConfig(_Config):
    type: Literal["hf_clip"] = "hf_clip"
    model_path: str
    device: str = "cpu"


RetrieverConfig = Annotated[
    OfflineRetrieverConfig | OpenClipRetrieverConfig | HfClipRetrieverConfig,
    Field(discriminator="type"),
]


def build_retriever(config: RetrieverConfig) -> GoalRetriever:
    """Construct the backend a config names (heavy imports happen here, not at import)."""
    if isinstance(config, OfflineRetrieverConfig):
        from models.retrieval.offline_backend import ImagenetConseRetriever

        return ImagenetConseRetriever(
            top_k=config.top_k,
            logit_scale=config.logit_scale,
            minilm_path=config.minilm_path,
            device=config.device,
        )
    if isinstance(config, OpenClipRetrieverConfig):
        from models.retrieval.open_clip_backend import OpenClipRetriever

        return OpenClipRetriever(
            model=config.model,
            pretrained=config.pretrained,
            device=config.device,
            model_config=config.model_config_path,
        )
    if isinstance(config, HfClipRetrieverConfig):
        from models.retrieval.hf_clip_backend import HfClipRetriever

        return HfClipRetriever(model_path=config.model_path, device=config.device)
    raise TypeError(f"not a retriever config: {config!r}")


__all__ = [
    "DEFAULT_MIN_MARGIN",
    "DEFAULT_MIN_TOP1_P",
    "DEFAULT_POOL_DIR",
    "EmbeddingCache",
    "GoalPool",
    "GoalRanker",
    "GoalRetriever",
    "HfClipRetrieverConfig",
    "OfflineRetrieverConfig",
    "OpenClipRetrieverConfig",
    "PoolEntry",
    "PoolScores",
    "RankedImage",
    "Ranking",
    "RetrieverConfig",
    "build_retriever",
    "default_cache_dir",
    "score_pool",
]
