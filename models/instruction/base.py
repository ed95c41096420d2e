"""The instruction-encoder contract shared by every backend.

An encoder turns an operator's sentence plus the mission's item list into one item from that
list and the structured CLIP prompt ("a photo of <item>"), keeping the raw model reply so a
log shows why. Value types are frozen dataclasses; backends are chosen by typed configs.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Item:
    """One thing the drone may fly to; the description helps similarity backends and LLMs."""

    name: str
    description: str = ""

    def __post_init__(self) -> None:
        if not self.name.strip():
            raise ValueError("an item needs a non-empty name")

    @property
    def label(self) -> str:
        """`name: description` (or just the name), the text an embedding backend compares."""
        return f"{self.name}: {self.description}" if self.description else self.name


@dataclass(frozen=True)
class EncodeResult:
    """What an encoder decided.

    `item` is always a name from the item list given to `encode`, or None when the backend
    chooses nothing (the `none` ablation, or a bare LLM backend whose reply named no item).
    `fell_back` is True when the resilient wrapper had to use its fallback; `note` says why.
    """

    item: str | None
    prompt: str
    raw_reply: str
    backend: str
    fell_back: bool = False
    note: str = ""
    latency_ms: float = 0.0


DEFAULT_ITEMS: list[Item] = [
    Item("cat", "a tabby cat"),
    Item("coffee cup", "a cup of espresso on a saucer"),
    Item("rocket", "a rocket on its launch pad"),
    Item("astronaut", "an astronaut in a spacesuit"),
    Item("motorcycle", "a red motorcycle"),
    Item("camera", "a photographer with a camera on a tripod"),
    Item("coins", "a collection of old coins"),
    Item("blue gift box", "a blue present wrapped with a silver ribbon"),
    Item("horse", "a horse (silhouette)"),
    Item("moon", "the surface of the moon"),
]
"""The mission's ten items (GROUNDING.md); the SITL world's goal panels use the first five."""


def photo_prompt(item: str) -> str:
    """The paper's CLIP text for an option."""
    return f"a photo of {item}"


def as_items(items: Sequence[Item | str]) -> list[Item]:
    """Accept plain names too; refuse an empty list or duplicate names (grounding is by name)."""
    out = [item if isinstance(item, Item) else Item(str(item)) for item in items]
    if not out:
        raise ValueError("the item list is empty: there is nothing to fly to")
    names = [item.name.strip().lower() for item in out]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate item names in {names}")
    return out


class InstructionEncoder(ABC):
    """Instruction + item list -> EncodeResult.

    `encode` never raises for a bad model reply (it returns item=None); it raises for a broken
    backend (server down, model missing, timeout). `previous_reply` asks an LLM backend for a
    corrected reply after that one named no item (the resilient wrapper's retry); backends
    without a model ignore it.
    """

    backend: str = "abstract"

    @abstractmethod
    def _encode(
        self, instruction: str, items: list[Item], previous_reply: str | None
    ) -> EncodeResult:
        """Backend work; `encode` validates inputs and stamps the latency."""

    def encode(
        self,
        instruction: str,
        items: Sequence[Item | str],
        *,
        previous_reply: str | None = None,
    ) -> EncodeResult:
        if not instruction or not instruction.strip():
            raise ValueError("the instruction is empty")
        item_list = as_items(items)
        start = time.perf_counter()
        result = self._encode(instruction.strip(), item_list, previous_reply)
        elapsed_ms = (time.perf_counter() - start) * 1000.0
        return EncodeResult(
            item=result.item,
            prompt=result.prompt,
            raw_reply=result.raw_reply,
            backend=result.backend,
            fell_back=result.fell_back,
            note=result.note,
            latency_ms=elapsed_ms,
        )

    def close(self) -> None:  # noqa: B027 - optional hook, most backends hold nothing
        """Release models, sessions or servers."""

    def __enter__(self) -> InstructionEncoder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LlmEncoder(InstructionEncoder):
    """An LLM backend: ask for a reply, then let the matcher map it onto the list.

    Subclasses implement `_reply`; the result's note carries the matcher's verdict, and
    `item` stays None when the reply names no option or several.
    """

    @abstractmethod
    def _reply(self, instruction: str, items: list[Item], previous_reply: str | None) -> str:
        """The model's raw text for this instruction (a retry turn when previous_reply is set)."""

    def _encode(
        self, instruction: str, items: list[Item], previous_reply: str | None
    ) -> EncodeResult:
        from models.instruction.prompt import match_reply

        reply = self._reply(instruction, items, previous_reply)
        match = match_reply(reply, items)
        return EncodeResult(
            item=match.item,
            prompt=photo_prompt(match.item) if match.item else "",
            raw_reply=reply,
            backend=self.backend,
            note=match.reason,
        )
