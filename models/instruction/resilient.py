"""Never fly to something off the list: retry an LLM once, then fall back to embeddings.

The wrapper accepts a reply only when the matcher maps it onto exactly one option. A reply that
names none (or several) gets one corrective retry; a second miss, or any exception from the
backend (server down, HTTP error, timeout, malformed body), hands the instruction to the
always-available embedding backend. Exceptions are not retried here: transport retries belong
to the backend (the openai backend has its own), and repeating a timeout only doubles the wait.
"""

from __future__ import annotations

import logging

from models.instruction.base import EncodeResult, InstructionEncoder, Item

log = logging.getLogger(__name__)


class ResilientEncoder(InstructionEncoder):
    """Wraps an LLM encoder; the fallback is built eagerly so a failure mid-mission is instant."""

    def __init__(
        self,
        inner: InstructionEncoder,
        fallback: InstructionEncoder | None = None,
        *,
        retries: int = 1,
    ) -> None:
        if fallback is None:
            from models.instruction.embedding import EmbeddingEncoder

            fallback = EmbeddingEncoder()
        self.inner = inner
        self.fallback = fallback
        self.retries = max(0, retries)
        self.backend = inner.backend

    def _encode(
        self, instruction: str, items: list[Item], previous_reply: str | None
    ) -> EncodeResult:
        names = {item.name for item in items}
        notes: list[str] = []
        reply: str | None = previous_reply
        for attempt in range(1 + self.retries):
            try:
                result = self.inner.encode(instruction, items, previous_reply=reply)
            except Exception as error:  # any backend failure must end in a grounded item
                notes.append(f"attempt {attempt + 1}: {type(error).__name__}: {error}")
                break
            if result.item is not None and result.item in names:
                if notes:
                    return _with_note(result, "; ".join([*notes, "retry succeeded"]))
                return result
            reply = result.raw_reply
            notes.append(f"attempt {attempt + 1}: {result.note or 'no option named'}")
        backup = self.fallback.encode(instruction, items)
        note = "; ".join([*notes, f"fell back to {self.fallback.backend}"])
        log.warning("instruction encoder %s fell back: %s", self.inner.backend, note)
        return EncodeResult(
            item=backup.item,
            prompt=backup.prompt,
            raw_reply=reply or "",
            backend=backup.backend,
            fell_back=True,
            note=note,
        )

    def close(self) -> None:
        self.inner.close()
        self.fallback.close()


def _with_note(result: EncodeResult, note: str) -> EncodeResult:
    return EncodeResult(
        item=result.item,
        prompt=result.prompt,
        raw_reply=result.raw_reply,
        backend=result.backend,
        fell_back=False,
        note=note,
    )
