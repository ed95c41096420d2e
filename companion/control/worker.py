"""The navigator's worker thread: model inference off the event loop, and abandonable.

Why not a `ThreadPoolExecutor`: its threads are joined at interpreter exit, so one navigator call
that never returns (a deadlocked driver, an endless loop in a model) keeps the process alive
forever. Here the thread is a daemon and nobody ever joins it: the safety supervisor notices the
hung call and acts, and the process still exits when the mission is over.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import queue
import threading
from collections.abc import Callable
from typing import Any

_Call = tuple[concurrent.futures.Future[Any], Callable[..., Any], tuple[Any, ...]]


class NavigatorWorker:
    """Runs one call at a time in a daemon thread; `submit` returns an asyncio future."""

    def __init__(self, name: str = "navigator") -> None:
        self._queue: queue.SimpleQueue[_Call | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> asyncio.Future[Any]:
        future: concurrent.futures.Future[Any] = concurrent.futures.Future()
        self._queue.put((future, fn, args))
        return asyncio.wrap_future(future)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            future, fn, args = item
            if not future.set_running_or_notify_cancel():
                continue
            try:
                result = fn(*args)
            except BaseException as exc:  # handed to the awaiting side, which decides
                future.set_exception(exc)
            else:
                future.set_result(result)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def shutdown(self) -> None:
        """Ask the thread to stop after its current call; never waits for it."""
        self._queue.put(None)
