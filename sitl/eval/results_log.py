"""Results as they come: every finished episode (or room) appended at once to a JSON-lines file
beside the run's ``--json``, read back by ``--resume``, and a progress display.

The file's first line is a header naming the run (what was flown, with which options): a
``--resume`` whose run differs is refused, naming the field, so results of two different runs
never mix. Each further line is one finished unit under its key. A line cut short by a kill is
dropped and counted, and the unit is flown again. Writes are appended and flushed per line, so
Ctrl-C or a killed process leaves every finished unit on disk.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

FORMAT = "vlfly-results/1"


class ResumeError(ValueError):
    """The results file belongs to another run, or exists and ``--resume`` was not given."""


def lines_path(json_path: str | Path) -> Path:
    """Where a run with ``--json out.json`` streams its units: ``out.jsonl`` beside it."""
    path = Path(json_path)
    return path.with_suffix(".jsonl")


class ResultsLog:
    """Append-only JSON lines: a header, then ``{"key": [...], "value": {...}}`` per unit."""

    def __init__(self, path: Path, run: dict[str, Any], *, resume: bool) -> None:
        self.path = path
        self.run = run
        self.done: dict[tuple, Any] = {}
        self.dropped_lines = 0
        if path.exists() and path.stat().st_size > 0:
            header, done, dropped = _read(path)
            if not resume:
                if done:
                    raise ResumeError(
                        f"{path} holds {len(done)} finished results of an earlier run: pass "
                        "--resume to go on from them, or remove the file"
                    )
            else:
                _check_same_run(path, header, run)
                self.done, self.dropped_lines = done, dropped
        torn = bool(self.done) and not path.read_bytes().endswith(b"\n")
        self._file: IO[str] = path.open("a" if self.done else "w", encoding="utf-8")
        if not self.done:
            self._write({"format": FORMAT, "run": run})
        elif torn:  # a line cut short has no newline: the next one starts on a line of its own
            self._file.write("\n")

    def append(self, key: Iterable[Any], value: Any) -> None:
        key = tuple(key)
        self.done[key] = value
        self._write({"key": list(key), "value": value})

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> ResultsLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write(self, obj: dict[str, Any]) -> None:
        self._file.write(json.dumps(obj) + "\n")
        self._file.flush()


def _read(path: Path) -> tuple[dict[str, Any], dict[tuple, Any], int]:
    header: dict[str, Any] = {}
    done: dict[tuple, Any] = {}
    dropped = 0
    with path.open(encoding="utf-8") as f:
        for number, line in enumerate(f):
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                dropped += 1  # cut short by a kill mid-write
                continue
            if number == 0:
                if obj.get("format") != FORMAT:
                    raise ResumeError(f"{path} is not a vlfly results file (no {FORMAT} header)")
                header = obj["run"]
            elif isinstance(obj, dict) and "key" in obj and "value" in obj:
                done[tuple(_hashable(k) for k in obj["key"])] = obj["value"]
            else:
                dropped += 1
    return header, done, dropped


def _hashable(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def _check_same_run(path: Path, header: dict[str, Any], run: dict[str, Any]) -> None:
    for name in sorted(set(header) | set(run)):
        if header.get(name) != run.get(name):
            raise ResumeError(
                f"--resume: {path} was written by another run: {name} was "
                f"{header.get(name)!r}, now {run.get(name)!r}"
            )


class Progress:
    """Units done, success so far and time left: a bar on a terminal, plain lines otherwise.

    Plain lines come at most every ``every_s`` seconds (and for the last unit), so a CI log
    of a long run stays readable.
    """

    def __init__(
        self,
        total: int,
        label: str,
        *,
        done: int = 0,
        stream: IO[str] | None = None,
        every_s: float = 10.0,
    ) -> None:
        self.total, self.label, self.count = total, label, done
        self.resumed = done
        self.successes = 0
        self.stream = stream or sys.stderr
        self.every_s = every_s
        self._started = time.monotonic()
        self._last_line = -float("inf")
        self._bar = None
        if _is_terminal(self.stream):
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=done, desc=label, file=self.stream, unit="ep")

    def update(self, success: bool) -> None:
        self.count += 1
        self.successes += bool(success)
        rate = 100.0 * self.successes / max(1, self.count - self.resumed)
        if self._bar is not None:
            self._bar.set_postfix_str(f"success {rate:.0f}%", refresh=False)
            self._bar.update(1)
            return
        now = time.monotonic()
        if now - self._last_line < self.every_s and self.count < self.total:
            return
        self._last_line = now
        flown = self.count - self.resumed
        left = (now - self._started) / max(1, flown) * (self.total - self.count)
        print(
            f"{self.label}: {self.count}/{self.total} done, success {rate:.0f}% of "
            f"{flown} flown here, about {left / 60.0:.1f} min left",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _is_terminal(stream: IO[str]) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())
