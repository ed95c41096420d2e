"""The Tello's command socket: one answered command at a time, replies matched without ids.

The SDK's replies carry no id, so one answered command is in flight at a time (a lock); a reply
that arrives with none waiting, or a value while a control command waits for `ok` / `error`,
is the late answer to an earlier command: dropped and counted (`late_replies`). Only idempotent
commands (`RETRIED`, and reads) are sent more than once.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from typing import Any

from companion.errors import LinkLostError, VehicleRejected

log = logging.getLogger(__name__)

RETRIED = {"command", "streamon", "streamoff", "stop"}  # safe to send twice


class TelloRejected(VehicleRejected):
    """The drone answered `error` (or something else than `ok`) to a command."""

    def __init__(self, command: str, reply: str) -> None:
        super().__init__(command, reply, message=f"Tello refused {command!r}: {reply!r}")
        self.text = command
        self.reply = reply


class TelloTimeout(VehicleRejected):
    """No reply to a command after every attempt."""

    def __init__(self, command: str, attempts: int, timeout_s: float) -> None:
        reason = f"no reply after {attempts} x {timeout_s:.1f} s"
        super().__init__(
            command,
            reason,
            message=f"no reply from the Tello to {command!r} after {attempts} x {timeout_s:.1f} s",
        )
        self.text = command
        self.attempts = attempts


class Endpoint(asyncio.DatagramProtocol):
    """An asyncio datagram endpoint that hands each datagram and socket error to callbacks."""

    def __init__(
        self, on_datagram: Callable[[bytes, Any], None], on_error: Callable[[Exception], None]
    ) -> None:
        self.on_datagram = on_datagram
        self.on_error = on_error

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        self.on_error(exc)


class TelloCommandLink:
    """Sends text commands to `address` and waits for their replies; counts into `counts`
    (the vehicle's `VehicleCounters` bookkeeping, plus `late_replies`)."""

    def __init__(
        self,
        address: tuple[str, int],
        counts: dict[str, int],
        *,
        reply_timeout_s: float,
        attempts: int,
        clock: Callable[[], float],
    ) -> None:
        self.address = address
        self.reply_timeout_s = reply_timeout_s
        self.attempts = attempts
        self.transport: asyncio.DatagramTransport | None = None
        self.reply: asyncio.Future[str] | None = None  # the answer the command in flight awaits
        self.reply_is_read = False  # ... which is a value (`battery?`), not `ok` / `error`
        self.last_sent_s = -math.inf
        self._counts = counts
        self._clock = clock
        self._lock = asyncio.Lock()

    async def open(
        self, bind_host: str, local_port: int, on_error: Callable[[Exception], None]
    ) -> None:
        """Bind the command socket (replies come back to the port we send from)."""
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: Endpoint(self.on_reply, on_error), local_addr=(bind_host, local_port)
        )

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
        self.transport = None
        self.fail_pending(LinkLostError("vehicle closed"))

    @property
    def busy(self) -> bool:
        """A command is waiting for its reply (a keep-alive must not queue behind it)."""
        return self._lock.locked()

    def fail_pending(self, error: Exception) -> None:
        """Fail the command waiting for a reply, if any (link lost, closed)."""
        if self.reply is not None and not self.reply.done():
            self.reply.set_exception(error)

    def on_reply(self, data: bytes, addr: Any) -> None:
        if addr is not None and addr[0] != self.address[0]:
            self._counts["foreign_datagrams"] += 1
            return
        text = data.decode("utf-8", "replace").strip()
        reply = self.reply
        # A control command is answered `ok` or `error`; anything else (a value) is the late
        # answer to an earlier read that timed out, not this command's.
        value_for_control = not self.reply_is_read and not (
            text == "ok" or text.startswith("error")
        )
        if reply is None or reply.done() or value_for_control:
            self._counts["late_replies"] += 1
            log.debug("tello reply with no command waiting for it: %r", text)
            return
        reply.set_result(text)

    async def enter_sdk_mode(self, deadline_s: float, timeout_s: float) -> None:
        """`command` until answered (the drone may still be booting its Wi-Fi); LinkLostError
        at `deadline_s` (the vehicle's clock; `timeout_s` is for the message)."""
        while True:
            left = deadline_s - self._clock()
            if left <= 0:
                raise LinkLostError(
                    f"no answer from the Tello at {self.address[0]}:{self.address[1]} to "
                    f"'command' in {timeout_s:.0f} s (joined its Wi-Fi? is it powered on?)"
                )
            with contextlib.suppress(TimeoutError, VehicleRejected):
                await self.exchange("command", timeout_s=min(1.0, left), attempts=1)
                return

    async def keepalive_forever(
        self, keepalive_s: Callable[[], float], connected: Callable[[], bool]
    ) -> None:
        """Something every `keepalive_s`, or the drone lands itself 15 s after the last."""
        while True:
            await asyncio.sleep(0.5)
            quiet = self._clock() - self.last_sent_s >= keepalive_s()
            if quiet and not self.busy and connected():
                # A short wait: a safety command (stop, land) queues behind it for the lock.
                with contextlib.suppress(VehicleRejected, LinkLostError, TimeoutError):
                    await self.exchange("battery?", timeout_s=1.0, attempts=1)

    def send_text(self, text: str) -> None:
        """One datagram, unanswered (`rc`) or not; LinkLostError when the socket is closed."""
        if self.transport is None:
            raise LinkLostError("not connected to the Tello")
        self.transport.sendto(text.encode("ascii"), self.address)
        self.last_sent_s = self._clock()

    async def exchange(
        self, text: str, *, timeout_s: float | None = None, attempts: int | None = None
    ) -> str:
        """Send one answered command and return its reply (`ok`, a value); `error` raises
        TelloRejected, silence TelloTimeout. Only idempotent commands are sent twice."""
        timeout = self.reply_timeout_s if timeout_s is None else timeout_s
        tries = attempts or (self.attempts if text in RETRIED or text.endswith("?") else 1)
        loop = asyncio.get_running_loop()
        async with self._lock:
            self.reply_is_read = text.endswith("?")
            for _ in range(tries):
                self.reply = loop.create_future()
                self.send_text(text)
                self._counts["commands_sent"] += 1
                try:
                    reply = await asyncio.wait_for(asyncio.shield(self.reply), timeout)
                except TimeoutError:
                    continue
                finally:
                    pending, self.reply = self.reply, None
                    if pending is not None and not pending.done():
                        pending.cancel()
                if reply.startswith("error") or (not text.endswith("?") and reply != "ok"):
                    self._counts["commands_rejected"] += 1
                    raise TelloRejected(text, reply)
                self._counts["commands_acked"] += 1
                return reply
        self._counts["command_timeouts"] += 1
        raise TelloTimeout(text, tries, timeout)
