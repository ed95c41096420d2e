"""The MQTT operator link (aiomqtt): telemetry and events out, commands in, never in the way.

The flight never waits on the broker: the link is one background task that connects, and on
any failure (broker down at start, killed, slow) drops what it cannot send and reconnects with
exponential back-off. The supervisor's timer and the setpoint stream do not know it exists;
a command reaches them only through `OperatorControl`, as a GCS command does. Topics and
payloads: `companion.operator.schema`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import ssl
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.errors import ConfigError
from companion.operator.commands import CONFIRM, OperatorCommand
from companion.operator.config import MqttConfig
from companion.operator.control import OperatorControl
from companion.operator.schema import CommandRejected, CommandReply, CommandValidator

log = logging.getLogger(__name__)

PUBLISH_TIMEOUT_S = 1.0  # a publish the broker does not take in this long is dropped
REPLY_QUEUE = 20_000  # replies waiting for the broker; more are dropped (and counted)
CLOSE_ATTEMPTS = 3  # aiomqtt's graceful disconnect waits for the broker without a bound


def _json(data: Any) -> bytes:
    def default(value: Any) -> Any:
        if hasattr(value, "tolist"):
            return value.tolist()
        return str(value)

    return json.dumps(data, default=default, allow_nan=False).encode()


def _finite(data: Any) -> Any:
    """JSON has no NaN / inf: they travel as null."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: _finite(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_finite(v) for v in data]
    return data


def tls_context(ca_file: Path, cert_file: Path | None, key_file: Path | None) -> ssl.SSLContext:
    try:
        context = ssl.create_default_context(cafile=str(ca_file))
        if cert_file is not None:
            context.load_cert_chain(str(cert_file), None if key_file is None else str(key_file))
    except (OSError, ssl.SSLError) as error:
        raise ConfigError(f"operator.mqtt.tls: {error}") from None
    return context


def read_password(path: Path | None) -> str | None:
    if path is None:
        return None
    try:
        return path.read_text(encoding="utf-8").strip()
    except OSError as error:
        raise ConfigError(f"operator.mqtt.password_file: {error}") from None


def make_client(
    config: MqttConfig,
    *,
    password: str | None = None,
    tls: ssl.SSLContext | None = None,
    will: bool = False,
) -> Any:
    """An aiomqtt client for `config` (password and TLS read from its files unless given);
    `will`: the broker announces the vehicle offline on P/status if the connection dies."""
    import aiomqtt

    if password is None:
        password = read_password(config.password_file)
    if tls is None and config.tls is not None:
        tls = tls_context(config.tls.ca_file, config.tls.cert_file, config.tls.key_file)
    offline = _json({"online": False, "time": None, "reason": "connection lost"})
    return aiomqtt.Client(
        config.host,
        config.port,
        identifier=config.client_id,
        username=config.username,
        password=password,
        tls_context=tls,
        will=aiomqtt.Will(f"{config.topic_prefix}/status", offline, qos=1, retain=True)
        if will
        else None,
        keepalive=5,
        timeout=5.0,
    )


class MqttOperatorLink:
    """Async context manager running the link for one mission (see the module docstring).

    `snapshot` returns the telemetry payload; `control` answers commands. `events()` lines and
    `set_goal` are published when connected and dropped (counted) when not.
    """

    def __init__(
        self,
        config: MqttConfig,
        control: OperatorControl,
        snapshot: Callable[[], dict[str, Any]],
        *,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.config = config
        self.control = control
        self.snapshot = snapshot
        self.wall_clock = wall_clock
        self.prefix = config.topic_prefix
        self.validator = CommandValidator(config.command_max_age_s)
        self.counts: Counter[str] = Counter()
        self.connected = asyncio.Event()
        self._password = read_password(config.password_file)
        self._tls = (
            tls_context(config.tls.ca_file, config.tls.cert_file, config.tls.key_file)
            if config.tls is not None
            else None
        )
        self._client: Any = None
        self._task: asyncio.Task[None] | None = None
        self._events: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=256)
        # Replies leave through their own sender, so a flood of commands waiting for PUBACKs
        # never delays the decision on the next command (an abort behind 10,000 bad payloads).
        self._replies: asyncio.Queue[CommandReply] = asyncio.Queue(maxsize=REPLY_QUEUE)
        self._goal: dict[str, Any] | None = None

    # --- what the mission tells the link ----------------------------------------------------

    def event(self, text: str) -> None:
        """A progress line or transition, for P/event (dropped, counted, when the queue is full)."""
        try:
            self._events.put_nowait({"time": self.wall_clock(), "text": text})
        except asyncio.QueueFull:
            self.counts["events_dropped"] += 1

    def set_goal(self, goal: dict[str, Any]) -> None:
        self._goal = _finite(goal)

    # --- lifecycle --------------------------------------------------------------------------

    async def __aenter__(self) -> MqttOperatorLink:
        self._task = asyncio.get_running_loop().create_task(self._run(), name="mqtt-operator")
        return self

    async def __aexit__(self, *exc: object) -> None:
        client = self._client
        if client is not None and self.connected.is_set():
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._publish_status(client, online=False), 1.0)
        task = self._task
        if task is None:
            return
        for _ in range(CLOSE_ATTEMPTS):  # a second cancel ends a disconnect the broker stalls
            task.cancel()
            done, _ = await asyncio.wait({task}, timeout=1.0)
            if done:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    task.result()
                return
        log.warning("MQTT operator link did not close in %d s; left behind", CLOSE_ATTEMPTS)

    def stats(self) -> dict[str, int]:
        return dict(self.counts)

    # --- the connection loop ----------------------------------------------------------------

    def _client_for(self) -> Any:
        return make_client(self.config, password=self._password, tls=self._tls, will=True)

    async def _run(self) -> None:
        import aiomqtt

        backoff = 0.5
        while True:
            client = self._client_for()
            try:
                async with client:
                    self._client = client
                    self.counts["connects"] += 1
                    backoff = 0.5
                    log.info("MQTT operator link up: %s:%d", self.config.host, self.config.port)
                    await self._connected(client)
            except aiomqtt.MqttError as error:
                self.counts["connection_errors"] += 1
                log.warning("MQTT operator link: %s; retrying in %.1f s", error, backoff)
            except Exception:  # a bug here must cost the link one reconnect, never the link
                self.counts["link_errors"] += 1
                log.exception("MQTT operator link failed; retrying in %.1f s", backoff)
            finally:
                self.connected.clear()
                self._client = None
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, self.config.reconnect_max_s)

    async def _connected(self, client: Any) -> None:
        await client.subscribe(f"{self.prefix}/command", qos=1)
        await self._publish_status(client, online=True)
        if self._goal is not None:
            await self._publish(client, "goal", self._goal, qos=1, retain=True)
        self.connected.set()
        loop = asyncio.get_running_loop()
        senders = [
            loop.create_task(self._telemetry_forever(client), name="mqtt-telemetry"),
            loop.create_task(self._events_forever(client), name="mqtt-events"),
            loop.create_task(self._replies_forever(client), name="mqtt-replies"),
        ]
        try:
            async for message in client.messages:
                payload = message.payload
                data = bytes(payload) if isinstance(payload, bytes | bytearray) else b""
                try:
                    self._on_command(data)
                except Exception:  # one bad command must not take the link down
                    self.counts["command_errors"] += 1
                    log.exception("MQTT command handling failed")
        finally:
            for task in senders:
                task.cancel()
            await asyncio.gather(*senders, return_exceptions=True)

    async def _publish(
        self, client: Any, topic: str, data: Any, *, qos: int = 0, retain: bool = False
    ) -> None:
        import aiomqtt

        try:
            payload = _json(_finite(data))
        except (TypeError, ValueError):
            self.counts["unencodable"] += 1
            return
        try:
            await asyncio.wait_for(
                client.publish(f"{self.prefix}/{topic}", payload, qos=qos, retain=retain),
                PUBLISH_TIMEOUT_S,
            )
            self.counts[f"{topic}_sent"] += 1
        except (TimeoutError, aiomqtt.MqttError):
            self.counts[f"{topic}_dropped"] += 1

    async def _publish_status(self, client: Any, *, online: bool) -> None:
        await self._publish(
            client, "status", {"online": online, "time": self.wall_clock()}, qos=1, retain=True
        )

    async def _telemetry_forever(self, client: Any) -> None:
        period = 1.0 / self.config.telemetry_hz
        while True:
            try:
                data = self.snapshot()
            except Exception:  # telemetry must never take the link down
                log.exception("telemetry snapshot failed")
                self.counts["snapshot_errors"] += 1
            else:
                await self._publish(client, "telemetry", data)
            await asyncio.sleep(period)

    async def _events_forever(self, client: Any) -> None:
        while True:
            await self._publish(client, "event", await self._events.get(), qos=1)

    async def _replies_forever(self, client: Any) -> None:
        while True:
            reply = await self._replies.get()
            await self._publish(client, "command/reply", reply.model_dump(), qos=1)

    # --- commands ---------------------------------------------------------------------------

    def _on_command(self, payload: bytes) -> None:
        """Decide at once; the reply joins the reply sender's queue."""
        self.counts["commands_received"] += 1
        now = self.wall_clock()
        try:
            message = self.validator.parse(payload, now)
            if message.command == CONFIRM:
                raise CommandRejected(
                    "not_now", "nothing to confirm: the goal is chosen before take-off",
                    message.id, message.command,
                )  # fmt: skip
        except CommandRejected as rejected:
            self.counts[f"rejected_{rejected.kind}"] += 1
            reply = CommandReply.refusal(rejected, now)
        else:
            answer = self.control.handle(OperatorCommand(message.command), "MQTT operator")
            self.counts[f"{message.command}_{answer.outcome}"] += 1
            reply = CommandReply(
                id=message.id,
                command=message.command,
                outcome=str(answer.outcome),
                reason=answer.reason,
                status=answer.status,
                time=now,
            )
        try:
            self._replies.put_nowait(reply)
        except asyncio.QueueFull:
            self.counts["replies_dropped"] += 1
