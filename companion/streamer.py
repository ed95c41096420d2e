"""SetpointStreamer: sends the latest velocity command at a fixed rate, on its own timer.

Why a separate timer: autopilots judge the companion alive by the setpoint stream (PX4 fails
safe after COM_OF_LOSS_T = 1 s without one), while the planner runs at its own, irregular pace.
So the planner only `set()`s its newest command; this task sends whatever is newest every
period, and hover instead when the newest is older than `stale_after_s` (a stalled planner must
stop the vehicle, not leave the last command applied, which is a gap in the paper's code).

With a `source` (the safety supervisor), each tick asks it what to send instead: the supervisor
decides on the streamer's timer, so a decision reaches the wire in the same tick, and `None`
sends nothing (the operator has the vehicle, or the autopilot's own mode does). The stream only
paces: it knows its source as that one callable. An operator's command (or a stop request) is
decided at once, outside the schedule, by the source's owner (one tick of its own, so the
answer describes the state it led to), which hands the setpoint to `send_now`: sent between
two ticks.

Timing: ticks are scheduled on absolute deadlines (`next += period`) so the rate does not drift
with the send time; if the loop was blocked for more than a whole period, the missed ticks are
skipped (counted), not sent in a burst.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Self

from companion.errors import LinkLostError, OperatorTookOver
from companion.types import VelocityCommand
from companion.vehicle.base import Vehicle

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StreamerStats:
    """What the stream did; intervals are between consecutive sends, in the loop's clock."""

    sent: int
    stale_ticks: int  # ticks that sent hover because the latest command was too old
    silent_ticks: int  # ticks the source said to send nothing
    skipped_ticks: int  # deadlines missed by more than a period (loop blocked)
    send_errors: int
    achieved_rate_hz: float
    interval_error_p50_s: float
    interval_error_p99_s: float
    interval_error_max_s: float
    interval_max_s: float  # the longest time between two sends
    lateness_p99_s: float  # how far after its deadline a send happened
    extra_ticks: int = 0  # sends between ticks (`send_now`: an operator's command, a stop)


def _percentile(sorted_values: list[float], q: float) -> float:
    # Nearest-rank percentile on a short list; numpy is not needed for a few thousand floats.
    if not sorted_values:
        return math.nan
    index = min(len(sorted_values) - 1, max(0, math.ceil(q / 100 * len(sorted_values)) - 1))
    return sorted_values[index]


def _wake(future: asyncio.Future[bool], early: bool) -> None:
    if not future.done():
        future.set_result(early)


class SetpointStreamer:
    """Async context manager; while open, one task streams setpoints to `vehicle`.

    `clock` decides staleness and must be the clock `VelocityCommand.time_s` is stamped with.
    Without a `source`, it stops by itself (and sets `stopped`) when the vehicle reports an
    operator takeover; with one, the source decides (and returns None). It never sends after
    `__aexit__` returns.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        rate_hz: float = 20.0,
        stale_after_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        history: int = 4096,
        source: Callable[[float], VelocityCommand | None] | None = None,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self._vehicle = vehicle
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.stale_after_s = stale_after_s
        self._clock = clock
        self._source = source
        self._latest: VelocityCommand | None = None
        self._task: asyncio.Task[None] | None = None
        self.send_times_s: deque[float] = deque(maxlen=history)  # loop time of each send
        self.lateness_s: deque[float] = deque(maxlen=history)
        self.stopped = asyncio.Event()
        self.stop_reason: str | None = None
        self._sent = 0
        self._stale = 0
        self._silent = 0
        self._skipped = 0
        self._errors = 0
        self._extra = 0
        self._sleeping: asyncio.Future[bool] | None = None
        # A setpoint the source decided outside the schedule, not sent yet (`send_now`).
        self._decided: tuple[VelocityCommand | None] | None = None

    async def __aenter__(self) -> Self:
        if self._task is not None:
            raise RuntimeError("SetpointStreamer is not reentrant")
        self.stopped.clear()
        self.stop_reason = None
        self._task = asyncio.create_task(self._run(), name="setpoint-streamer")
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self.stop_reason is None:
            self._stop("closed")

    def send_now(self, command: VelocityCommand | None) -> None:
        """Send `command`, which the source has just decided outside the schedule (one tick of
        its own, on an operator's command), between two ticks and keeping the schedule; None
        sends nothing. Not a second decision: the extra tick sends what was decided. Decided
        while a tick was sending, it goes out right after that send; a tick that decides afresh
        before it went out replaces it. Nothing is sent while the stream is closed."""
        if not self.running:
            return
        self._decided = (command,)
        if self._sleeping is not None:
            _wake(self._sleeping, True)

    async def _sleep_until(self, loop: asyncio.AbstractEventLoop, deadline: float) -> bool:
        """Sleep to an absolute loop time (`call_at` on the deadline itself, so the time spent
        computing a relative delay never accumulates); True when `send_now` woke it early, or
        has a setpoint waiting."""
        if self._decided is not None:
            return True
        future: asyncio.Future[bool] = loop.create_future()
        handle = loop.call_at(deadline, _wake, future, False)
        self._sleeping = future
        try:
            return await future
        finally:
            self._sleeping = None
            handle.cancel()

    def set(self, command: VelocityCommand) -> None:
        """Make `command` the one to send from the next tick on."""
        self._latest = command

    @property
    def latest(self) -> VelocityCommand | None:
        return self._latest

    @property
    def running(self) -> bool:
        return self._task is not None and not self._task.done()

    def _stop(self, reason: str) -> None:
        self.stop_reason = reason
        self.stopped.set()

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        takeover = self._vehicle.operator_took_over
        period = self.period_s
        deadline = loop.time()
        while True:
            if takeover.is_set() and self._source is None:
                self._stop(f"operator took over ({self._vehicle.takeover_mode})")
                return
            now = loop.time()
            self.lateness_s.append(max(0.0, now - deadline))
            sent = True
            try:
                sent = await self._send_one()
            except OperatorTookOver as exc:
                if self._source is None:
                    self._stop(f"operator took over ({exc.mode})")
                    return
                sent = False  # taken over between the source's decision and the send
            except (OSError, LinkLostError) as exc:
                self._errors += 1  # keep streaming: the link may come back, PX4 wants the flow
                log.debug("setpoint send failed: %s", exc)
            except Exception as exc:
                self._stop(f"error: {exc!r}")  # surfaces again from __aexit__
                raise
            else:
                if sent:
                    self._sent += 1
                    self.send_times_s.append(now)
            deadline += period
            now = loop.time()
            if now - deadline > period:  # blocked for a whole period: skip, do not burst
                missed = int((now - deadline) / period)
                self._skipped += missed
                deadline += missed * period
            while await self._sleep_until(loop, deadline):  # takeover is checked on waking
                await self._extra_tick()

    async def _extra_tick(self) -> None:
        """One `send_now` send; outside the schedule, so not in the interval statistics."""
        decided, self._decided = self._decided, None
        try:
            if await self._send_one(decided):
                self._extra += 1
        except (OperatorTookOver, OSError, LinkLostError) as exc:
            log.debug("extra setpoint not sent: %s", exc)

    async def _send_one(self, decided: tuple[VelocityCommand | None] | None = None) -> bool:
        """Send this tick's setpoint (or the one `send_now` was given: `decided`); False when
        there was nothing to send."""
        if self._source is not None:
            if decided is None:
                self._decided = None  # decided afresh: an older `send_now` is superseded
                command = self._source(self._clock())
            else:
                (command,) = decided
            if command is None:
                self._silent += 1
                return False
            await self._vehicle.send_velocity(command)
            return True
        command = self._latest
        # `not age <= limit` so that a NaN time stamp counts as stale, never as fresh.
        if command is None or not self._clock() - command.time_s <= self.stale_after_s:
            self._stale += 1
            await self._vehicle.hover()
        else:
            await self._vehicle.send_velocity(command)
        return True

    @property
    def stats(self) -> StreamerStats:
        times = list(self.send_times_s)
        intervals = [b - a for a, b in itertools.pairwise(times)]
        errors = sorted(abs(i - self.period_s) for i in intervals)
        span = times[-1] - times[0] if len(times) > 1 else 0.0
        return StreamerStats(
            sent=self._sent,
            stale_ticks=self._stale,
            silent_ticks=self._silent,
            skipped_ticks=self._skipped,
            send_errors=self._errors,
            achieved_rate_hz=(len(times) - 1) / span if span > 0 else 0.0,
            interval_error_p50_s=_percentile(errors, 50),
            interval_error_p99_s=_percentile(errors, 99),
            interval_error_max_s=errors[-1] if errors else math.nan,
            interval_max_s=max(intervals, default=math.nan),
            lateness_p99_s=_percentile(sorted(self.lateness_s), 99),
            extra_ticks=self._extra,
        )
