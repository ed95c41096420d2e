"""STATUSTEXT for the companion's own messages: a severity name to MAV_SEVERITY, long text in
50-character chunks sharing one id (MAVLink 2), at most eight chunks. Pure: no sending here."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

STATUSTEXT_LEN = 50  # bytes of text in one STATUSTEXT
STATUSTEXT_MAX_CHUNKS = 8


def severity_level(severity: str) -> int:
    """'info', 'warning', ... -> MAV_SEVERITY_*; INFO for a name MAVLink does not know."""
    level: int = getattr(mavlink2, f"MAV_SEVERITY_{severity.upper()}", mavlink2.MAV_SEVERITY_INFO)
    return level


class StatusTextChunker:
    """Splits text into STATUSTEXT fields; keeps the running id of multi-chunk texts."""

    def __init__(self) -> None:
        self.last_id = 0

    def frames(self, severity: str, text: str) -> list[tuple[int, bytes, int, int]]:
        """The (severity, text, id, chunk_seq) of each STATUSTEXT to send for `text`: one with
        id 0 when it fits, else up to eight chunks under a fresh id (1..65535, wrapping)."""
        level = severity_level(severity)
        data = text.encode("utf-8", "replace")
        chunks = [data[i : i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        if len(chunks) == 1:
            return [(level, chunks[0], 0, 0)]
        self.last_id = self.last_id % 0xFFFF + 1
        return [
            (level, chunk, self.last_id, seq)
            for seq, chunk in enumerate(chunks[:STATUSTEXT_MAX_CHUNKS])
        ]
