"""The `grounding:` section: instruction -> item -> goal image, and when to ask or refuse
(see `companion.grounding`). The encoder and retriever configs are `models/`'s own."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field, field_validator, model_validator

from companion.config_base import CONFIRM_MAX_S, StrictConfig, non_finite_fields
from models.instruction import EmbeddingEncoderConfig, EncoderConfig
from models.retrieval import OfflineRetrieverConfig, RetrieverConfig


class GroundingItem(StrictConfig):
    name: str = Field(min_length=1)
    description: str = ""


class GroundingConfig(StrictConfig):
    """Language grounding: instruction -> item (encoder) -> goal image (retriever over a pool).

    `encoder` and `retriever` are the typed backend configs of `models.instruction` and
    `models.retrieval` (chosen by their `type:` key). When the ranking is ambiguous (top-1
    probability below `min_top1_p`, top-1/top-2 margin below `min_margin`, or with
    `cycle_check` a best image that looks more like another item) the companion asks the
    operator (`on_ambiguous: ask`) or refuses to fly (`refuse`), never guesses.
    """

    instruction: str | None = None
    items: list[GroundingItem] | None = None  # None = the bundled items (models.instruction)
    encoder: EncoderConfig = Field(default_factory=EmbeddingEncoderConfig)
    retriever: RetrieverConfig = Field(default_factory=OfflineRetrieverConfig)
    pool: Path | None = None  # None = the bundled goal pool (models/data/goal_pool)
    pool_layout: Literal["auto", "images", "routes"] = "auto"
    cache_dir: Path | None = None
    # Chosen on the operating curve (sitl/eval/gate_curve.py, the bundled 80 instructions
    # over the bundled and the SITL pools): the fewest refusals with wrong goals <= 5 % on both;
    # the held-out 40 instructions: wrong goals 5.0 / 2.5 % (was 5.0 / 40 % with p 0.5 alone).
    min_top1_p: float = Field(default=0.9, ge=0, le=1)
    min_margin: float = Field(default=0.2, ge=0, le=1)
    cycle_check: bool = Field(
        default=True, description="refuse a best image whose nearest item is not the chosen one"
    )
    top_k: int = Field(default=5, ge=1)
    on_ambiguous: Literal["ask", "refuse"] = "refuse"
    confirm_always: bool = Field(
        default=False, description="ask the operator (terminal or MQTT) even when unambiguous"
    )
    confirm_timeout_s: float = Field(
        default=120.0,
        gt=0,
        le=CONFIRM_MAX_S,
        description="no answer over MQTT in this long: refuse to fly",
    )

    @field_validator("encoder", "retriever", mode="after")
    @classmethod
    def _finite(cls, value: BaseModel) -> BaseModel:
        """The backend configs come from `models/`, outside `StrictConfig`: the same no-inf rule."""
        bad = non_finite_fields(value)
        if bad:
            raise ValueError(f"must be finite numbers: {', '.join(bad)}")
        return value

    @model_validator(mode="after")
    def _confirm_needs_ask(self) -> GroundingConfig:
        if self.confirm_always and self.on_ambiguous != "ask":
            raise ValueError("confirm_always needs on_ambiguous: ask (someone must answer)")
        return self
