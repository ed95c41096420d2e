"""The `transformers` backend on tiny causal LMs this test builds and saves itself.

No tokenizer or model ships for offline use, so the test trains nothing: it builds a word-level
tokenizer (tokenizers' WordLevel) over the prompt's words and a 2-layer LlamaConfig model, and
saves both with `save_pretrained`. A zeroed lm_head makes every logit equal, so greedy decoding
emits token 0 again and again: with "cat" as token 0 the reply names the cat, with "zebra" it
names nothing, which exercises the matcher, the retry and the fallback deterministically. A
randomly initialised model also runs the path with whatever it says.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from companion.errors import ModelUnavailable
from models.instruction import (
    DEFAULT_ITEMS,
    TransformersEncoderConfig,
    build_encoder,
)
from models.instruction.prompt import build_chat_prompt, build_completion_prompt, retry_message

os.environ.setdefault("HF_HUB_OFFLINE", "1")
torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

NAMES = {item.name for item in DEFAULT_ITEMS}
CHAT_TEMPLATE = (
    "{% for m in messages %}<{{ m['role'] }}> {{ m['content'] }} {% endfor %}"
    "{% if add_generation_prompt %}<assistant>{% endif %}"
)


def _vocabulary(first: str) -> dict[str, int]:
    text = " ".join(
        [
            build_chat_prompt("fly to the cat", DEFAULT_ITEMS),
            build_completion_prompt("fly to the cat", DEFAULT_ITEMS, retry=True),
            retry_message(DEFAULT_ITEMS),
        ]
    )
    words = sorted(set(re.findall(r"\w+|[^\w\s]", text.lower())) - {first})
    return {word: index for index, word in enumerate([first, "[UNK]", "[PAD]", "[EOS]", *words])}


def save_tiny_model(folder: Path, *, first_token: str, zero_head: bool, chat: bool) -> Path:
    from tokenizers import Tokenizer, decoders, normalizers, pre_tokenizers
    from tokenizers.models import WordLevel
    from transformers import LlamaConfig, LlamaForCausalLM, PreTrainedTokenizerFast

    vocab = _vocabulary(first_token)
    raw = Tokenizer(WordLevel(vocab, unk_token="[UNK]"))
    raw.normalizer = normalizers.Lowercase()
    raw.pre_tokenizer = pre_tokenizers.Whitespace()
    raw.decoder = decoders.WordPiece(prefix="##")  # joins words with spaces
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=raw, unk_token="[UNK]", pad_token="[PAD]", eos_token="[EOS]"
    )
    if chat:
        tokenizer.chat_template = CHAT_TEMPLATE
    torch.manual_seed(0)
    config = LlamaConfig(
        vocab_size=len(vocab),
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=2,
        num_key_value_heads=2,
        max_position_embeddings=1024,
        tie_word_embeddings=False,
        pad_token_id=vocab["[PAD]"],
        eos_token_id=vocab["[EOS]"],
        bos_token_id=vocab["[PAD]"],
    )
    model = LlamaForCausalLM(config)
    if zero_head:
        with torch.no_grad():
            model.lm_head.weight.zero_()
    folder.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("tiny_lm")
    return {
        "cat": save_tiny_model(base / "cat", first_token="cat", zero_head=True, chat=False),
        "cat_chat": save_tiny_model(base / "chat", first_token="cat", zero_head=True, chat=True),
        "zebra": save_tiny_model(base / "zebra", first_token="zebra", zero_head=True, chat=False),
        "random": save_tiny_model(base / "random", first_token="cat", zero_head=False, chat=True),
    }


def test_completion_model_reply_is_matched(folders) -> None:
    encoder = build_encoder(TransformersEncoderConfig(model_path=str(folders["cat"])))
    assert encoder.inner.mode == "completion"
    result = encoder.encode("go to the animal that purrs", DEFAULT_ITEMS)
    assert result.raw_reply.startswith("Goal Image: a photo of cat cat")
    assert (result.item, result.backend, result.fell_back) == ("cat", "transformers", False)
    assert result.prompt == "a photo of cat"


def test_chat_template_is_used_when_the_tokenizer_has_one(folders) -> None:
    encoder = build_encoder(TransformersEncoderConfig(model_path=str(folders["cat_chat"])))
    assert encoder.inner.mode == "chat"
    result = encoder.encode("fly to the moon", DEFAULT_ITEMS)
    assert result.raw_reply.startswith("cat cat")  # no prefix added in chat mode
    assert result.item == "cat" and not result.fell_back


def test_a_reply_off_the_list_is_retried_then_falls_back(folders) -> None:
    encoder = build_encoder(TransformersEncoderConfig(model_path=str(folders["zebra"])))
    result = encoder.encode("fly where I can get my morning caffeine", DEFAULT_ITEMS)
    assert result.raw_reply.startswith("Goal Image: a photo of zebra")
    assert result.fell_back and result.backend == "embedding" and result.item == "coffee cup"
    assert result.note.count("names no option") == 2
    bare = build_encoder(
        TransformersEncoderConfig(model_path=str(folders["zebra"])), fallback=False
    )
    assert bare.encode("fly to the cat", DEFAULT_ITEMS).item is None


def test_random_model_runs_and_stays_on_the_list(folders) -> None:
    encoder = build_encoder(TransformersEncoderConfig(model_path=str(folders["random"])))
    result = encoder.encode("find the thing that launches satellites", DEFAULT_ITEMS)
    assert result.item in NAMES
    again = encoder.encode("find the thing that launches satellites", DEFAULT_ITEMS)
    assert again.raw_reply == result.raw_reply  # greedy decoding is deterministic


def test_missing_folder_or_files_are_clear_errors(tmp_path) -> None:
    with pytest.raises(ModelUnavailable, match="not found"):
        build_encoder(TransformersEncoderConfig(model_path=str(tmp_path / "nope")))
    with pytest.raises(ModelUnavailable, match="cannot load"):
        build_encoder(TransformersEncoderConfig(model_path=str(tmp_path)))
