"""The `embedding` backend on the real packaged MiniLM."""

from __future__ import annotations

import pytest

from models.instruction import DEFAULT_ITEMS, EmbeddingEncoderConfig, Item, build_encoder


@pytest.fixture(scope="module")
def encoder():
    return build_encoder(EmbeddingEncoderConfig())


@pytest.mark.parametrize(
    ("instruction", "item"),
    [
        ("fly to the coffee cup", "coffee cup"),
        ("go to the blue gift box", "blue gift box"),
        ("fly where I can get my morning caffeine", "coffee cup"),
        ("go to the animal that purrs", "cat"),
        ("find the thing that launches satellites", "rocket"),
        ("fly to what a jockey rides", "horse"),
        ("go to the person in the spacesuit", "astronaut"),
    ],
)
def test_picks_the_right_item(encoder, instruction: str, item: str) -> None:
    result = encoder.encode(instruction, DEFAULT_ITEMS)
    assert result.item == item
    assert result.prompt == f"a photo of {item}"
    assert result.backend == "embedding" and not result.fell_back
    assert result.raw_reply.startswith(f"cosine top-3: {item}=")
    assert result.latency_ms > 0


def test_works_on_any_item_list_and_names_only_listed_items(encoder) -> None:
    items = [Item("backpack", "a school bag"), Item("bicycle"), Item("fire hydrant")]
    assert encoder.encode("fly where a student can keep textbooks", items).item == "backpack"
    assert encoder.encode("go to where firefighters get water", items).item == "fire hydrant"
    assert encoder.encode("something completely unrelated", ["a", "b"]).item in {"a", "b"}


def test_scores_follow_list_order(encoder) -> None:
    scores = encoder.scores("fly to the moon", DEFAULT_ITEMS)
    assert scores.shape == (len(DEFAULT_ITEMS),)
    assert int(scores.argmax()) == [i.name for i in DEFAULT_ITEMS].index("moon")
