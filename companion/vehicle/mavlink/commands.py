"""The MAVLink command client: COMMAND_LONG until its COMMAND_ACK (with retries), PARAM_SET
until its PARAM_VALUE echo, PARAM_REQUEST_READ, and the stream requests made at connect.

One command or PARAM_SET at a time (a lock); the answers arrive through `on_ack` and
`on_param_value`, called by the vehicle for the autopilot's COMMAND_ACK / PARAM_VALUE, and a
lost link fails whatever is pending (`fail_pending`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import CommandTimeout, VehicleRejected
from companion.vehicle.base import AutopilotLimits
from companion.vehicle.flavours import CommandLong, Flavour
from companion.vehicle.mavlink.connection import MavlinkConnection

log = logging.getLogger(__name__)

PARAM_READ_TIMEOUT_S = 1.0  # per batch of PARAM_REQUEST_READ, sent twice at most


def result_name(result: int | None) -> str:
    """MAV_RESULT's name for `result` ('' when it has none, e.g. -1 or None: no answer)."""
    entry = None if result is None else mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else ""


class CommandClient:
    """Commands and parameters to the autopilot at `target()` (which raises LinkLostError
    while it is not heard); `autopilot_id` is where blind sends go."""

    def __init__(
        self,
        link: MavlinkConnection,
        counts: dict[str, int],
        *,
        target: Callable[[], tuple[int, int]],
        autopilot_id: tuple[int, int],
        timeout_s: float = 1.0,
        attempts: int = 4,
        clock: Callable[[], float] = time.monotonic,
        status_texts: Callable[[], Sequence[str]] = tuple,
    ) -> None:
        self._link = link
        self._counts = counts
        self._target = target
        self.autopilot_id = autopilot_id
        self.timeout_s = timeout_s
        self.attempts = attempts
        self._clock = clock
        self._status_texts = status_texts  # the autopilot's latest STATUSTEXTs, for refusals
        self._lock = asyncio.Lock()
        self._pending_ack: tuple[int, asyncio.Future[int]] | None = None
        self._ack_in_progress = False
        self._pending_param: tuple[str, asyncio.Future[float]] | None = None
        self._param_reads: dict[str, asyncio.Future[float]] = {}  # PARAM_REQUEST_READ answers

    # --- answers from the autopilot (loop thread) --------------------------------------------

    def addressed_to_us(self, msg: Any) -> bool:
        """A COMMAND_ACK for the companion (or unaddressed). PX4 sends every ACK on every link."""
        target = (msg.target_system, msg.target_component)
        return target == (0, 0) or target == self._link.companion_id

    def on_ack(self, msg: Any) -> None:
        """A COMMAND_ACK addressed to the companion: the answer to the pending command."""
        pending = self._pending_ack
        if pending is None or pending[0] != msg.command or pending[1].done():
            return
        if msg.result == mavlink2.MAV_RESULT_IN_PROGRESS:
            self._ack_in_progress = True
            return
        pending[1].set_result(int(msg.result))

    def on_param_value(self, msg: Any) -> None:
        pending = self._pending_param
        if pending is not None and msg.param_id == pending[0] and not pending[1].done():
            pending[1].set_result(float(msg.param_value))
        read = self._param_reads.get(str(msg.param_id))
        if read is not None and not read.done():
            read.set_result(float(msg.param_value))

    def fail_pending(self, error: Exception) -> None:
        """The pending command and PARAM_SET raise `error` (the link is lost or closed)."""
        for pending in (self._pending_ack, self._pending_param):
            if pending is not None and not pending[1].done():
                pending[1].set_exception(error)

    # --- sending -----------------------------------------------------------------------------

    def request_heartbeat(self) -> None:
        """REQUEST_MESSAGE HEARTBEAT: a mode or arming shows now, not at the next 1 Hz one."""
        system, component = self.autopilot_id
        self._link.send(
            "command_long_send", system, component,
            mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, float(mavlink2.MAVLINK_MSG_ID_HEARTBEAT),
            0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def send_once(self, cmd: CommandLong) -> None:
        """One COMMAND_LONG, not waiting for its ACK (the supervisor's blind last resort)."""
        system, component = self.autopilot_id
        self._link.send("command_long_send", system, component, cmd.command, 0, *cmd.params)
        self._counts["commands_sent"] += 1

    async def command(
        self, cmd: CommandLong, *, timeout_s: float | None = None, attempts: int | None = None
    ) -> None:
        """Send COMMAND_LONG until its COMMAND_ACK; raise unless the result is ACCEPTED.

        Each resend increments the confirmation field (MAVLink command protocol). An
        IN_PROGRESS ack stops the resends and extends the wait.
        """
        system, component = self._target()
        timeout = self.timeout_s if timeout_s is None else timeout_s
        max_attempts = self.attempts if attempts is None else attempts
        async with self._lock:
            future: asyncio.Future[int] = asyncio.get_running_loop().create_future()
            self._pending_ack = (cmd.command, future)
            self._ack_in_progress = False
            try:
                attempt = 0
                while attempt < max_attempts:
                    if not self._ack_in_progress:
                        self._link.send(
                            "command_long_send",
                            system,
                            component,
                            cmd.command,
                            attempt,
                            *cmd.params,
                        )
                        self._counts["commands_sent"] += 1
                        attempt += 1
                    try:
                        result = await asyncio.wait_for(asyncio.shield(future), timeout)
                        break
                    except TimeoutError:
                        continue
                else:
                    self._counts["command_timeouts"] += 1
                    raise CommandTimeout(cmd.command, attempt)
            finally:
                self._pending_ack = None
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            self._counts["commands_rejected"] += 1
            raise VehicleRejected.mavlink(cmd.command, result, result_name(result))
        self._counts["commands_acked"] += 1

    async def set_param(self, name: str, value: float) -> float:
        """PARAM_SET a float parameter and wait for the PARAM_VALUE echo; returns the value."""
        system, component = self._target()
        async with self._lock:
            future: asyncio.Future[float] = asyncio.get_running_loop().create_future()
            self._pending_param = (name, future)
            try:
                for _ in range(self.attempts):
                    self._link.send(
                        "param_set_send",
                        system,
                        component,
                        name.encode(),
                        float(value),
                        mavlink2.MAV_PARAM_TYPE_REAL32,
                    )
                    self._counts["commands_sent"] += 1
                    try:
                        echoed = await asyncio.wait_for(asyncio.shield(future), self.timeout_s)
                        break
                    except TimeoutError:
                        continue
                else:
                    self._counts["command_timeouts"] += 1
                    raise CommandTimeout(mavlink2.MAVLINK_MSG_ID_PARAM_SET, self.attempts)
            finally:
                self._pending_param = None
        if not math.isclose(echoed, value, rel_tol=1e-5, abs_tol=1e-6):
            self._counts["commands_rejected"] += 1
            raise VehicleRejected.mavlink(
                mavlink2.MAVLINK_MSG_ID_PARAM_SET,
                mavlink2.MAV_RESULT_DENIED,
                f"{name} set to {value} but the autopilot kept {echoed}",
            )
        self._counts["commands_acked"] += 1
        return echoed

    async def read_params(
        self, names: list[str], timeout_s: float = PARAM_READ_TIMEOUT_S
    ) -> dict[str, float]:
        """PARAM_REQUEST_READ each name (all at once, once more for those unanswered); returns
        the values heard, by name (an autopilot without the parameter simply never answers).
        Integer parameters come back as their wire float; the ones read here are all REAL32."""
        system, component = self._target()
        loop = asyncio.get_running_loop()
        futures = {name: loop.create_future() for name in names}
        self._param_reads.update(futures)
        try:
            for _ in range(2):
                missing = [name for name, future in futures.items() if not future.done()]
                if not missing:
                    break
                for name in missing:
                    self._link.send("param_request_read_send", system, component, name.encode(), -1)
                    self._counts["commands_sent"] += 1
                await asyncio.wait([futures[name] for name in missing], timeout=timeout_s / 2)
        finally:
            for name in futures:
                self._param_reads.pop(name, None)
        return {
            name: future.result()
            for name, future in futures.items()
            if future.done() and not future.cancelled() and future.exception() is None
        }

    async def retry_while_not_ready(
        self,
        attempt: Callable[[], Awaitable[object]],
        deadline_s: float,
    ) -> None:
        """Retry a command the autopilot refuses as FAILED / TEMPORARILY_REJECTED (not ready)
        until `deadline_s`; the last refusal then carries the autopilot's last two texts."""
        while True:
            try:
                await attempt()
                return
            except CommandTimeout:
                raise
            except VehicleRejected as error:
                retryable = error.result in (
                    mavlink2.MAV_RESULT_FAILED,
                    mavlink2.MAV_RESULT_TEMPORARILY_REJECTED,
                    mavlink2.MAV_RESULT_ACCEPTED,  # accepted, then undone (ArduCopter at boot)
                )
                if not retryable or self._clock() >= deadline_s:
                    if error.command is None or error.result is None:
                        raise  # not a COMMAND_ACK's refusal: nothing to add
                    reason = "; ".join(self._status_texts()[-2:]) or str(error)
                    raise VehicleRejected.mavlink(error.command, error.result, reason) from None
                await asyncio.sleep(0.5)

    # --- what the companion asks for at connect ----------------------------------------------

    async def read_autopilot_params(
        self, flavour: Flavour
    ) -> tuple[dict[str, float], AutopilotLimits, float | None]:
        """The autopilot's speed and acceleration limits and, on PX4, NAV_MC_ALT_RAD (where PX4
        ends a take-off by itself; None when unanswered or implausible): (the values heard,
        the limits, NAV_MC_ALT_RAD). What is not answered stays unknown (logged)."""
        table = flavour.limit_params()
        names = list(table) + (["NAV_MC_ALT_RAD"] if flavour.name == "px4" else [])
        values = await self.read_params(names)
        limits = AutopilotLimits.from_params(values, table)
        rad = values.get("NAV_MC_ALT_RAD")
        usable_rad = rad if rad is not None and math.isfinite(rad) and 0 < rad < 10 else None
        missing = [name for name in names if name not in values]
        if missing:
            log.warning(
                "the %s autopilot did not answer PARAM_REQUEST_READ for %s: using defaults",
                flavour.name,
                ", ".join(missing),
            )
        return values, limits, usable_rad

    async def request_telemetry(self, flavour: Flavour, answers: dict[str, str]) -> dict[str, str]:
        """Ask for every stream the companion reads (SET_MESSAGE_INTERVAL), as MAVSDK does:
        stock ArduCopter streams almost nothing on most ports until asked. Records in `answers`
        (and returns a copy of) what the autopilot answered for each message."""
        for msg_id, rate_hz in flavour.telemetry_rates_hz().items():
            name = mavlink2.mavlink_map[msg_id].msgname
            interval_us = 1e6 / rate_hz
            cmd = CommandLong(
                mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                (float(msg_id), interval_us, 0.0, 0.0, 0.0, 0.0, 0.0),
            )
            try:
                await self.command(cmd, timeout_s=0.5, attempts=2)
                answers[name] = "accepted"
            except VehicleRejected as error:
                answers[name] = result_name(error.result) or "no answer"
        refused = {k: v for k, v in answers.items() if v != "accepted"}
        if refused and flavour.name == "ardupilot":
            self._request_data_streams()  # older ArduPilot: the stream groups instead
        if refused:
            log.warning("telemetry requests not accepted: %s", refused)
        return dict(answers)

    def _request_data_streams(self) -> None:
        system, component = self._target()
        for stream, rate in ((mavlink2.MAV_DATA_STREAM_POSITION, 20),
                             (mavlink2.MAV_DATA_STREAM_EXTRA1, 20),
                             (mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS, 2),
                             (mavlink2.MAV_DATA_STREAM_EXTRA3, 2)):  # fmt: skip
            self._link.send("request_data_stream_send", system, component, stream, rate, 1)
