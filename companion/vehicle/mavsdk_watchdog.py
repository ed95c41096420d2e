"""A watchdog thread for MAVSDK's offboard: MAVSDK resends the last setpoint by itself, so a
hung event loop would leave the vehicle flying its last velocity (PX4's own setpoint-loss
failsafe never fires). Outside the event loop, it sets a hover once `send_velocity` has been
silent for `stale_setpoint_s`, and after `hand_back_after_s` ends offboard (PX4 holds), as PX4
itself does when setpoints stop arriving."""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)


class SetpointWatchdog:
    """Runs from `start` to `stop`. The callables read and change the backend's state:
    `has_control` (offboard is ours), `release` (it no longer is), `last_setpoint_s`, `offboard`
    (the plugin, None when closed), `hover` (set a hover setpoint), `handed_back` (told once
    offboard is ended: called on the watchdog's thread)."""

    def __init__(
        self,
        *,
        clock: Callable[[], float],
        stale_setpoint_s: float,
        hand_back_after_s: float,
        has_control: Callable[[], bool],
        release: Callable[[], None],
        last_setpoint_s: Callable[[], float],
        offboard: Callable[[], Any],
        hover: Callable[[], None],
        handed_back: Callable[[], None],
    ) -> None:
        self._clock = clock
        self.stale_setpoint_s = stale_setpoint_s
        self.hand_back_after_s = hand_back_after_s
        self._has_control = has_control
        self._release = release
        self._last_setpoint_s = last_setpoint_s
        self._offboard = offboard
        self._hover = hover
        self._handed_back = handed_back
        self.hovers = 0  # hover setpoints the watchdog set (a stalled event loop)
        self.hand_backs = 0
        self._stop = threading.Event()  # set once: a closed vehicle's watchdog stays stopped
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._main, name="mavsdk-watchdog")
        self._thread.daemon = True
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    async def join(self, timeout_s: float) -> None:
        """Wait (in a worker thread) for the stopped thread to end."""
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, timeout_s)
            self._thread = None

    def _main(self) -> None:
        hovered = False
        while not self._stop.wait(0.1):
            if not self._has_control():
                hovered = False
                continue
            quiet = self._clock() - self._last_setpoint_s()
            offboard = self._offboard()
            if offboard is None:
                continue
            try:
                if quiet >= self.hand_back_after_s:
                    log.error("no setpoint for %.1f s: ending offboard (PX4 holds)", quiet)
                    self._release()
                    self.hand_backs += 1
                    offboard.stop()
                    self._handed_back()
                elif quiet >= self.stale_setpoint_s and not hovered:
                    self._hover()
                    self.hovers += 1
                    hovered = True
                elif quiet < self.stale_setpoint_s:
                    hovered = False
            except Exception as error:  # the watchdog itself must never die
                log.warning("watchdog: %r", error)
