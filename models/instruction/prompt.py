"""The paper's LLM prompt and the reply matcher (REFERENCE.md, "The paper's system").

VLFly asks the LLM to act as the assistant for a UAV navigation task, choose exactly one item
from the listed options and reply strictly "Goal Image: a photo of [option]"; the reply is
normalised and matched to an option, else rejected. The few-shot completion variant is for
base (not instruction-tuned) models such as the packaged Gemma 3 270M, which only continue text.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from models.instruction.base import Item

REPLY_PREFIX = "Goal Image: a photo of"

_TASK = (
    "You are an assistant for a UAV navigation task. Given a navigation instruction, choose "
    "exactly one item from the options below as the goal. Reply strictly in the format "
    '"Goal Image: a photo of [option]", where [option] is one option name copied exactly, '
    "and nothing else."
)


def _option_lines(items: Sequence[Item]) -> str:
    return "\n".join(
        f"- {item.name} ({item.description})" if item.description else f"- {item.name}"
        for item in items
    )


def option_names(items: Sequence[Item]) -> str:
    return ", ".join(item.name for item in items)


def build_chat_prompt(instruction: str, items: Sequence[Item]) -> str:
    """The single user message for chat models (one message: some templates lack a system role)."""
    return f"{_TASK}\n\nOptions:\n{_option_lines(items)}\n\nInstruction: {instruction}"


def retry_message(items: Sequence[Item]) -> str:
    """The correction sent after a reply that named no option (or several)."""
    return (
        "Your reply did not name exactly one of the options. Reply strictly "
        f'"{REPLY_PREFIX} [option]" with [option] exactly one of: {option_names(items)}.'
    )


def build_messages(
    instruction: str, items: Sequence[Item], previous_reply: str | None = None
) -> list[dict[str, str]]:
    """OpenAI-style messages; with `previous_reply`, the retry turn is appended."""
    messages = [{"role": "user", "content": build_chat_prompt(instruction, items)}]
    if previous_reply is not None:
        messages.append({"role": "assistant", "content": previous_reply})
        messages.append({"role": "user", "content": retry_message(items)})
    return messages


def _examples(items: Sequence[Item]) -> list[tuple[str, str]]:
    """Two worked examples built from the mission's own list: one direct, one indirect.

    They use the first and last options so the examples never point outside the list; an
    indirect example needs a description, else a second direct phrasing is used.
    """
    first, last = items[0], items[-1]
    examples = [(f"fly to the {first.name}", first.name)]
    if last.description:
        examples.append((f"go to where I can see {last.description}", last.name))
    else:
        examples.append((f"head over to the {last.name} please", last.name))
    return examples


def build_completion_prompt(
    instruction: str, items: Sequence[Item], *, few_shot: bool = True, retry: bool = False
) -> str:
    """Plain-text prompt ending in the reply prefix, for models without a chat template.

    The model continues after "Goal Image: a photo of", so decoding stops at the newline.
    `retry` adds an explicit reminder of the allowed names (greedy decoding would otherwise
    repeat the same reply).
    """
    parts = [_TASK, "", "Options:", _option_lines(items), ""]
    if few_shot:
        for example, answer in _examples(items):
            parts += [f"Instruction: {example}", f"{REPLY_PREFIX} {answer}", ""]
    if retry:
        parts += [f"Answer with exactly one of: {option_names(items)}.", ""]
    parts += [f"Instruction: {instruction}", REPLY_PREFIX]
    return "\n".join(parts)


# ---- reply normalisation and matching ----

_ARTICLES = frozenset({"a", "an", "the"})
_WRAPPERS = (
    ("goal", "image"),
    ("photo", "of"),
    ("picture", "of"),
    ("image", "of"),
)


def _forms(word: str) -> frozenset[str]:
    """The word and its possible singulars ("horses" -> horse, "boxes" -> box, "berries" ->
    berry); two words match when their forms meet, so a plural never has to be undone exactly."""
    forms = {word}
    if len(word) > 2 and word.endswith("s") and not word.endswith("ss"):
        forms.add(word[:-1])
    if len(word) > 3 and word.endswith("es"):
        forms.add(word[:-2])
    if len(word) > 4 and word.endswith("ies"):
        forms.add(word[:-3] + "y")
    return frozenset(forms)


def _same(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    return len(a) == len(b) and all(_forms(x) & _forms(y) for x, y in zip(a, b, strict=True))


def normalise(text: str) -> tuple[str, ...]:
    """Lower case, punctuation to spaces, wrappers ("Goal Image:", "a photo of") and articles
    dropped: the token sequence that matching compares (plurals are handled by `_same`)."""
    words = re.sub(r"[^a-z0-9]+", " ", text.lower()).split()
    out: list[str] = []
    i = 0
    while i < len(words):
        pair = tuple(words[i : i + 2])
        if pair in _WRAPPERS:
            i += 2
            continue
        if words[i] not in _ARTICLES:
            out.append(words[i])
        i += 1
    return tuple(out)


@dataclass(frozen=True)
class Match:
    """The matcher's verdict: `item` is set only when exactly one option is named."""

    item: str | None
    mentioned: tuple[str, ...]

    @property
    def reason(self) -> str:
        if self.item is not None:
            return f"matched {self.item!r}"
        if not self.mentioned:
            return "the reply names no option on the list"
        return f"the reply names {len(self.mentioned)} options: {', '.join(self.mentioned)}"


def _occurrences(tokens: tuple[str, ...], needle: tuple[str, ...]) -> list[tuple[int, int]]:
    n = len(needle)
    return [(i, i + n) for i in range(len(tokens) - n + 1) if _same(tokens[i : i + n], needle)]


def _inside(span: tuple[int, int], others: list[tuple[int, int]]) -> bool:
    """True when `span` lies within a strictly longer mention of another option."""
    return any(
        o[0] <= span[0] and span[1] <= o[1] and o[1] - o[0] > span[1] - span[0] for o in others
    )


def match_reply(reply: str, items: Sequence[Item]) -> Match:
    """Map a model reply onto exactly one option, else no match.

    First the strict form: the first non-empty line, normalised, equals an option. Otherwise
    every option mentioned anywhere is collected (a mention inside a longer option's mention,
    e.g. "box" within "blue gift box", does not count); exactly one distinct option matches.
    """
    names = {item.name: normalise(item.name) for item in items}
    first_line = next((line for line in reply.splitlines() if line.strip()), "")
    head = normalise(first_line)
    for name, tokens in names.items():
        if tokens and _same(head, tokens):
            return Match(name, (name,))
    tokens = normalise(reply)
    spans = {name: _occurrences(tokens, needle) for name, needle in names.items() if needle}
    mentioned: list[str] = []
    for name, found in spans.items():
        others = [o for other, got in spans.items() if other != name for o in got]
        if any(not _inside(span, others) for span in found):
            mentioned.append(name)
    if len(mentioned) == 1:
        return Match(mentioned[0], tuple(mentioned))
    return Match(None, tuple(mentioned))
