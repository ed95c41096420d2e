"""Instruction encoders: an operator's sentence + the mission's items -> one item and its prompt.

Backends (each its own module, imported only when built): `embedding` (MiniLM similarity; the
default and the fallback), `llama_cpp` (any GGUF in-process; the packaged Gemma 3 270M by
default), `openai` (any OpenAI-compatible chat endpoint), `transformers` (a local Hugging Face
causal-LM folder) and `none` (the raw instruction is the prompt: the paper's "w/o prompting").
LLM backends are wrapped by `ResilientEncoder`: a reply that names no option is retried once,
then the embedding backend decides, so the drone never flies to something off the list.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from models.instruction.base import DEFAULT_ITEMS, EncodeResult, InstructionEncoder, Item

__all__ = [
    "DEFAULT_ENCODER_CONFIG",
    "DEFAULT_ITEMS",
    "EmbeddingEncoderConfig",
    "EncodeResult",
    "EncoderConfig",
    "GroundingExample",
    "InstructionEncoder",
    "Item",
    "LlamaCppEncoderConfig",
    "OpenAiEncoderConfig",
    "PassthroughEncoderConfig",
    "TransformersEncoderConfig",
    "build_encoder",
    "load_grounding_items",
    "load_grounding_set",
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class EmbeddingEncoderConfig(_Strict):
    """MiniLM (or any sentence-transformers folder) similarity to "name: description"."""

    type: Literal["embedding"] = "embedding"
    model_path: str | None = Field(default=None, description="None = the packaged MiniLM")


class LlamaCppEncoderConfig(_Strict):
    type: Literal["llama_cpp"] = "llama_cpp"
    model_path: str | None = Field(default=None, description="GGUF file; None = packaged Gemma")
    n_ctx: int = Field(default=2048, ge=256)
    n_threads: int = Field(default=2, ge=1)
    few_shot: bool = Field(default=True, description="worked examples in the completion prompt")
    mode: Literal["auto", "chat", "completion"] = "auto"
    max_tokens: int = Field(default=16, ge=1, le=256)
    constrain: bool = Field(
        default=False, description="GBNF grammar: the reply can only name a listed item"
    )


class OpenAiEncoderConfig(_Strict):
    type: Literal["openai"] = "openai"
    base_url: str = Field(description="e.g. http://127.0.0.1:11434/v1 (Ollama)")
    model: str
    api_key: str | None = Field(default=None, description="else env api_key_env, OPENAI_API_KEY")
    api_key_env: str = "VLFLY_LLM_API_KEY"
    timeout_s: float = Field(default=10.0, gt=0, le=300)
    retries: int = Field(default=1, ge=0, le=5)
    max_tokens: int = Field(default=24, ge=1, le=256)


class TransformersEncoderConfig(_Strict):
    type: Literal["transformers"] = "transformers"
    model_path: str = Field(description="a local Hugging Face causal-LM folder")
    few_shot: bool = True
    max_new_tokens: int = Field(default=16, ge=1, le=256)


class PassthroughEncoderConfig(_Strict):
    type: Literal["none"] = "none"


EncoderConfig = Annotated[
    EmbeddingEncoderConfig
    | LlamaCppEncoderConfig
    | OpenAiEncoderConfig
    | TransformersEncoderConfig
    | PassthroughEncoderConfig,
    Field(discriminator="type"),
]

# Chosen by measurement (bench/bench_instruction.py): MiniLM beats the packaged Gemma 3 270M.
DEFAULT_ENCODER_CONFIG = EmbeddingEncoderConfig()


def build_encoder(config: EncoderConfig, *, fallback: bool = True) -> InstructionEncoder:
    """The encoder a config names; LLM backends come wrapped in `ResilientEncoder`."""
    encoder: InstructionEncoder
    if isinstance(config, EmbeddingEncoderConfig):
        from models.instruction.embedding import EmbeddingEncoder

        return EmbeddingEncoder(config.model_path)
    if isinstance(config, PassthroughEncoderConfig):
        from models.instruction.passthrough import PassthroughEncoder

        return PassthroughEncoder()
    if isinstance(config, LlamaCppEncoderConfig):
        from models.instruction.llama_cpp_backend import LlamaCppEncoder

        encoder = LlamaCppEncoder(
            Path(config.model_path) if config.model_path else None,
            n_ctx=config.n_ctx,
            n_threads=config.n_threads,
            few_shot=config.few_shot,
            mode=config.mode,
            max_tokens=config.max_tokens,
            constrain=config.constrain,
        )
    elif isinstance(config, OpenAiEncoderConfig):
        from models.instruction.openai_backend import OpenAiEncoder

        encoder = OpenAiEncoder(
            config.base_url,
            config.model,
            api_key=config.api_key,
            api_key_env=config.api_key_env,
            timeout_s=config.timeout_s,
            retries=config.retries,
            max_tokens=config.max_tokens,
        )
    elif isinstance(config, TransformersEncoderConfig):
        from models.instruction.transformers_backend import TransformersEncoder

        encoder = TransformersEncoder(
            config.model_path, few_shot=config.few_shot, max_new_tokens=config.max_new_tokens
        )
    else:
        raise TypeError(f"not an encoder config: {config!r}")
    if not fallback:
        return encoder
    from models.instruction.resilient import ResilientEncoder

    return ResilientEncoder(encoder)


GROUNDING_SET_PATH = Path(__file__).resolve().parents[1] / "data" / "grounding_set.yaml"


@dataclass(frozen=True)
class GroundingExample:
    """One labelled instruction of the bundled grounding set."""

    instruction: str
    item: str
    kind: Literal["direct", "indirect"]


def load_grounding_set(path: str | Path | None = None) -> list[GroundingExample]:
    """The bundled (or a user's) grounding set; every label must be one of its `items`."""
    import yaml

    source = Path(path) if path else GROUNDING_SET_PATH
    data = yaml.safe_load(source.read_text(encoding="utf-8"))
    names = {entry["name"] for entry in data.get("items", [])} or {i.name for i in DEFAULT_ITEMS}
    examples = []
    for index, entry in enumerate(data["examples"]):
        example = GroundingExample(str(entry["instruction"]), str(entry["item"]), entry["kind"])
        if example.item not in names or example.kind not in ("direct", "indirect"):
            raise ValueError(f"{source}: example {index} has a bad item or kind: {entry}")
        examples.append(example)
    return examples


def load_grounding_items(path: str | Path | None = None) -> list[Item]:
    """The item list a grounding set file declares (the bundled one equals DEFAULT_ITEMS)."""
    import yaml

    source = Path(path) if path else GROUNDING_SET_PATH
    data = yaml.safe_load(source.read_text(encoding="utf-8"))
    return [Item(str(e["name"]), str(e.get("description", ""))) for e in data["items"]]
