"""`none` backend: the raw instruction is the retrieval prompt (the paper's "w/o prompting").

The encoder chooses nothing. `item` is a best-effort literal reading only: set when the
instruction itself names exactly one option (by the reply matcher's rules, e.g. "fly to the
coffee cup"), else None. The mission runner must ground with the retriever on `prompt`.
"""

from __future__ import annotations

from models.instruction.base import EncodeResult, InstructionEncoder, Item
from models.instruction.prompt import match_reply


class PassthroughEncoder(InstructionEncoder):
    backend = "none"

    def _encode(
        self, instruction: str, items: list[Item], previous_reply: str | None
    ) -> EncodeResult:
        match = match_reply(instruction, items)
        return EncodeResult(
            item=match.item,
            prompt=instruction,
            raw_reply="",
            backend=self.backend,
            note="no prompting: the raw instruction is the prompt; item is a literal mention only",
        )
