"""Goal confirmation over MQTT before take-off: the operator sees the candidates and picks one.

With `grounding.on_ambiguous: ask` (or `grounding.confirm: always`) and an `operator.mqtt`
section, the companion publishes the top candidates on P/goal (retained; `awaiting_confirmation`
true) and each candidate's image file on P/goal/image/<k>, then waits for a command on P/command:
`{"id", "command": "confirm", "choice": k, "timestamp"}` with k 1-based, or `"choice": 0` to
refuse. Nothing arms until then; no answer within `confirm_timeout_s` refuses to fly.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from dataclasses import replace
from typing import Any

from companion.operator.commands import CONFIRM, OperatorCommand, Outcome
from companion.operator.config import MqttConfig
from companion.operator.mqtt_link import make_client
from companion.operator.schema import CommandRejected, CommandReply, CommandValidator

log = logging.getLogger(__name__)

MAX_IMAGE_BYTES = 2 << 20  # larger goal images are announced by path only


def candidates(outcome: Any, top_k: int) -> list[dict[str, Any]]:
    return [
        {"choice": k, "label": e.label, "probability": e.p, "image": str(e.path)}
        for k, e in enumerate(outcome.ranking.entries[:top_k], start=1)
    ]


def chosen_outcome(outcome: Any, choice: int) -> Any:
    """`outcome` with the `choice`-th entry (1-based) first and the ambiguity resolved."""
    entries = list(outcome.ranking.entries)
    picked = entries.pop(choice - 1)
    ranking = replace(
        outcome.ranking,
        entries=[picked, *entries],
        ambiguous=False,
        reason=f"operator chose {picked.path.name} over MQTT",
    )
    return replace(outcome, ranking=ranking)


async def confirm_over_mqtt(
    config: MqttConfig, outcome: Any, top_k: int, timeout_s: float
) -> int | None:
    """The operator's choice (1-based), or None (refused, or no answer in `timeout_s`)."""
    import aiomqtt

    prefix = config.topic_prefix
    options = candidates(outcome, top_k)
    validator = CommandValidator(config.command_max_age_s)
    announcement = {
        "instruction": outcome.instruction,
        "item": outcome.item,
        "awaiting_confirmation": True,
        "reason": outcome.ranking.reason,
        "candidates": options,
        "time": time.time(),
    }
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            async with make_client(config) as client:
                await client.subscribe(f"{prefix}/command", qos=1)
                await client.publish(f"{prefix}/goal", json.dumps(announcement), qos=1, retain=True)
                for option in options:
                    await _publish_image(client, f"{prefix}/goal/image/{option['choice']}", option)
                log.info("waiting %.0f s for the operator to confirm the goal", timeout_s)
                async with asyncio.timeout(max(0.1, deadline - time.monotonic())):
                    async for message in client.messages:
                        choice = await _answer(client, prefix, validator, message, len(options))
                        if choice is not None:
                            return choice or None
        except TimeoutError:
            break
        except aiomqtt.MqttError as error:
            log.warning("goal confirmation: MQTT %s; retrying", error)
            await asyncio.sleep(1.0)
    return None


def _read_head(path: str) -> bytes | None:
    try:
        with open(path, "rb") as file:
            return file.read(MAX_IMAGE_BYTES + 1)
    except OSError:
        return None


async def _publish_image(client: Any, topic: str, option: dict[str, Any]) -> None:
    data = await asyncio.to_thread(_read_head, option["image"])
    if data is not None and len(data) <= MAX_IMAGE_BYTES:
        await client.publish(topic, data, qos=1, retain=True)


async def _answer(
    client: Any, prefix: str, validator: CommandValidator, message: Any, count: int
) -> int | None:
    """Reply to one command; the choice it makes (0: refused), or None to keep waiting."""
    now = time.time()
    payload = message.payload if isinstance(message.payload, bytes | bytearray) else b""
    choice: int | None = None
    try:
        command = validator.parse(bytes(payload), now)
        if command.command == OperatorCommand.ABORT:
            command = command.model_copy(update={"command": CONFIRM, "choice": 0})
        if command.command != CONFIRM:
            raise CommandRejected("not_now", "waiting for a goal confirmation", command.id,
                                  command.command)  # fmt: skip
        if command.choice is None or not 0 <= command.choice <= count:
            raise CommandRejected("invalid", f"choice must be 0-{count}", command.id, CONFIRM)
        choice = command.choice
        reply = CommandReply(
            id=command.id,
            command=CONFIRM,
            outcome=str(Outcome.ACCEPTED),
            reason="refused: not flying" if choice == 0 else f"flying to choice {choice}",
            time=now,
        )
    except CommandRejected as rejected:
        reply = CommandReply.refusal(rejected, now)
    await client.publish(f"{prefix}/command/reply", reply.model_dump_json(), qos=1)
    return choice
