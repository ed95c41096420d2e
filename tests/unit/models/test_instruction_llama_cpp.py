"""The `llama_cpp` backend on the real packaged Gemma 3 270M (base model, few-shot completion).

Gemma 270M is weak at this task, so these tests check the whole path (load, prompt, greedy
reply, matcher, retry, fallback), not its accuracy; bench/bench_instruction.py measures that.
"""

from __future__ import annotations

import pytest

from companion.errors import ModelUnavailable
from models.instruction import DEFAULT_ITEMS, LlamaCppEncoderConfig, build_encoder
from models.instruction.prompt import REPLY_PREFIX, match_reply
from models.instruction.resilient import ResilientEncoder

pytest.importorskip("llama_cpp", reason="llama-cpp-python is not installed")

NAMES = {item.name for item in DEFAULT_ITEMS}


@pytest.fixture(scope="module")
def encoder():
    wrapped = build_encoder(LlamaCppEncoderConfig())
    yield wrapped
    wrapped.close()


def test_packaged_gemma_loads_as_a_base_model(encoder) -> None:
    assert isinstance(encoder, ResilientEncoder)
    inner = encoder.inner
    assert inner.model_path.name == "gemma-3-270m-q4_k_m.gguf"
    assert inner.mode == "completion" and inner.few_shot


def test_bare_reply_is_greedy_and_matched_by_the_matcher(encoder) -> None:
    inner = encoder.inner
    first = inner.encode("fly to the coffee cup", DEFAULT_ITEMS)
    again = inner.encode("fly to the coffee cup", DEFAULT_ITEMS)
    assert first.raw_reply == again.raw_reply  # temperature 0
    assert first.raw_reply.startswith(REPLY_PREFIX) and "\n" not in first.raw_reply
    assert first.item == match_reply(first.raw_reply, DEFAULT_ITEMS).item
    assert first.item is None or first.item in NAMES
    assert first.note  # the matcher's verdict


def test_whole_path_always_lands_on_the_list(encoder) -> None:
    for instruction in ["go to the animal that purrs", "fly to the red motorbike"]:
        result = encoder.encode(instruction, DEFAULT_ITEMS)
        assert result.item in NAMES
        if result.fell_back:
            assert result.backend == "embedding" and "attempt 2" in result.note
        else:
            assert result.backend == "llama_cpp"
            assert match_reply(result.raw_reply, DEFAULT_ITEMS).item == result.item
        assert result.latency_ms > 0


def test_retry_prompt_runs(encoder) -> None:
    result = encoder.inner.encode("fly to the moon", DEFAULT_ITEMS, previous_reply="a dog")
    assert result.raw_reply.startswith(REPLY_PREFIX)


def test_a_missing_gguf_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(ModelUnavailable, match="not found"):
        build_encoder(LlamaCppEncoderConfig(model_path=str(tmp_path / "nope.gguf")))


def test_constrained_decoding_always_names_a_listed_item() -> None:
    encoder = build_encoder(LlamaCppEncoderConfig(constrain=True), fallback=False)
    try:
        for instruction in ["go to the animal that purrs", "find what a numismatist collects"]:
            result = encoder.encode(instruction, DEFAULT_ITEMS)
            assert result.item in NAMES and result.backend == "llama_cpp"
            assert match_reply(result.raw_reply, DEFAULT_ITEMS).item == result.item
        few = ["zebra", "giraffe"]  # the grammar follows whatever list the mission has
        assert encoder.encode("fly to the tallest animal", few).item in few
    finally:
        encoder.close()
