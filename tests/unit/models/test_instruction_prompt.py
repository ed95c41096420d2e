"""The paper's prompt, the reply matcher, the configs, the grounding set and the `none` backend."""

from __future__ import annotations

import pytest
from pydantic import TypeAdapter, ValidationError

from models.instruction import (
    DEFAULT_ITEMS,
    EmbeddingEncoderConfig,
    EncoderConfig,
    Item,
    LlamaCppEncoderConfig,
    OpenAiEncoderConfig,
    PassthroughEncoderConfig,
    build_encoder,
    load_grounding_items,
    load_grounding_set,
)
from models.instruction.prompt import (
    REPLY_PREFIX,
    build_chat_prompt,
    build_completion_prompt,
    build_messages,
    match_reply,
    normalise,
)

ITEMS = DEFAULT_ITEMS


@pytest.mark.parametrize(
    ("reply", "expected"),
    [
        ("Goal Image: a photo of cat", "cat"),
        ("Goal Image: a photo of coffee cup", "coffee cup"),
        ("goal image: A PHOTO OF THE COFFEE CUP.", "coffee cup"),
        ("Goal Image: a photo of [rocket]", "rocket"),
        ('"Goal Image: a photo of an astronaut"', "astronaut"),
        ("Goal Image: a photo of horses", "horse"),
        ("Goal Image: a photo of a coin", "coins"),
        ("Goal image - a photo of the Blue Gift Boxes!", "blue gift box"),
        ("a photo of moon", "moon"),
        ("motorcycle", "motorcycle"),
        ("Sure! Goal Image: a photo of camera. The camera is on a tripod.", "camera"),
        ("I think the best option is the cat, since it purrs.", "cat"),
        ("Goal Image: a photo of cat\nInstruction: fly to the horse", "cat"),
        ("\n\n  Goal Image: a photo of moon", "moon"),
        ("Goal Image: a photo of dog", None),
        ("Goal Image: a photo of", None),
        ("", None),
        ("   \n ", None),
        ("Goal Image: a photo of cat or horse", None),
        ("the cat and the moon", None),
        ("Goal Image: a photo of a gift box", None),  # "blue" is part of the name
        ("I cannot help with that.", None),
    ],
)
def test_matcher_reply_shapes(reply: str, expected: str | None) -> None:
    assert match_reply(reply, ITEMS).item == expected


def test_matcher_reports_why_it_refused() -> None:
    assert "2 options" in match_reply("cat or horse", ITEMS).reason
    assert "no option" in match_reply("a dog", ITEMS).reason
    assert match_reply("cat or horse", ITEMS).mentioned == ("cat", "horse")


def test_a_mention_inside_a_longer_option_is_not_a_second_option() -> None:
    items = [Item("box"), Item("blue gift box"), Item("gift")]
    assert match_reply("Goal Image: a photo of a blue gift box", items).item == "blue gift box"
    assert match_reply("the boxes", items).item == "box"
    assert match_reply("a box next to a blue gift box", items).item is None


def test_normalise_drops_wrappers_articles_and_punctuation() -> None:
    assert normalise("Goal Image: a photo of THE Cups!") == ("cups",)
    assert normalise("[an] Image of: blue-gift box") == ("blue", "gift", "box")


@pytest.mark.parametrize(
    ("reply", "name"),
    [
        ("boxes", "box"),
        ("glasses", "glass"),
        ("berries", "berry"),
        ("horses", "horse"),
        ("buses", "bus"),
        ("coin", "coins"),
        ("cup", "cup"),
    ],
)
def test_plurals_match_their_singular(reply: str, name: str) -> None:
    assert match_reply(reply, [Item(name), Item("zebra")]).item == name


def test_chat_prompt_follows_the_paper() -> None:
    text = build_chat_prompt("go to the animal that purrs", ITEMS)
    assert "UAV navigation task" in text
    assert "exactly one item" in text
    assert '"Goal Image: a photo of [option]"' in text
    for item in ITEMS:
        assert f"- {item.name} ({item.description})" in text
    assert text.rstrip().endswith("Instruction: go to the animal that purrs")
    assert text.index("Options:") < text.index("Instruction:")


def test_retry_messages_carry_the_previous_reply_and_the_allowed_names() -> None:
    messages = build_messages("fly to the cat", ITEMS, previous_reply="a dog")
    assert [m["role"] for m in messages] == ["user", "assistant", "user"]
    assert messages[1]["content"] == "a dog"
    assert "cat, coffee cup, rocket" in messages[2]["content"]


def test_few_shot_completion_prompt_ends_in_the_reply_prefix() -> None:
    text = build_completion_prompt("fly to the moon", ITEMS, few_shot=True)
    assert text.endswith(f"Instruction: fly to the moon\n{REPLY_PREFIX}")
    assert text.count(REPLY_PREFIX) == 4  # the format line, two examples, the open answer
    assert f"{REPLY_PREFIX} cat\n" in text  # examples point only at options on the list
    zero = build_completion_prompt("fly to the moon", ITEMS, few_shot=False)
    assert zero.count("Instruction:") == 1
    assert "Answer with exactly one of" in build_completion_prompt("x", ITEMS, retry=True)


def test_grounding_set_is_balanced_and_labelled_with_listed_items() -> None:
    examples = load_grounding_set()
    assert len(examples) >= 60
    direct = [e for e in examples if e.kind == "direct"]
    indirect = [e for e in examples if e.kind == "indirect"]
    assert len(direct) == len(indirect)
    assert load_grounding_items() == DEFAULT_ITEMS
    names = {item.name for item in DEFAULT_ITEMS}
    assert {e.item for e in direct} == names == {e.item for e in indirect}
    assert len({e.instruction for e in examples}) == len(examples)
    for example in indirect:  # an indirect instruction never names its item
        assert match_reply(example.instruction, DEFAULT_ITEMS).item != example.item


def test_grounding_set_rejects_a_label_off_its_list(tmp_path) -> None:
    path = tmp_path / "set.yaml"
    path.write_text(
        "items: [{name: cat}]\nexamples:\n  - {instruction: go, item: dog, kind: direct}\n"
    )
    with pytest.raises(ValueError, match="bad item"):
        load_grounding_set(path)


def test_config_union_is_chosen_by_type_and_strict() -> None:
    adapter = TypeAdapter(EncoderConfig)
    cfg = adapter.validate_python(
        {"type": "openai", "base_url": "http://127.0.0.1:1/v1", "model": "m"}
    )
    assert isinstance(cfg, OpenAiEncoderConfig)
    assert cfg.timeout_s == 10 and cfg.retries == 1 and cfg.api_key_env == "VLFLY_LLM_API_KEY"
    assert isinstance(adapter.validate_python({"type": "llama_cpp"}), LlamaCppEncoderConfig)
    assert isinstance(adapter.validate_python({"type": "none"}), PassthroughEncoderConfig)
    with pytest.raises(ValidationError):
        adapter.validate_python({"type": "embedding", "model_pth": "typo"})
    with pytest.raises(ValidationError):
        adapter.validate_python({"type": "gpt"})


def test_none_backend_passes_the_raw_instruction_through() -> None:
    encoder = build_encoder(PassthroughEncoderConfig())
    result = encoder.encode("fly where I can get my morning caffeine", ITEMS)
    assert result.prompt == "fly where I can get my morning caffeine"
    assert result.item is None and result.backend == "none" and not result.fell_back
    literal = encoder.encode("  fly to the coffee cup ", ITEMS)
    assert literal.item == "coffee cup" and literal.prompt == "fly to the coffee cup"
    with pytest.raises(ValueError, match="empty"):
        encoder.encode("   ", ITEMS)
    with pytest.raises(ValueError, match="empty"):
        encoder.encode("fly", [])


def test_build_encoder_leaves_embedding_unwrapped() -> None:
    from models.instruction.embedding import EmbeddingEncoder

    assert isinstance(build_encoder(EmbeddingEncoderConfig()), EmbeddingEncoder)
