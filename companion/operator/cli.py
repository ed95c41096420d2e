"""`vlfly operator`: command a mission and watch it over MQTT, with no other MQTT tool.

    vlfly operator --profile P.yaml --username operator --password-file op.pw send pause
    vlfly operator --profile P.yaml --username operator --password-file op.pw watch

Connection settings come from the profile's `operator.mqtt` (host, port, prefix, TLS CA); the
account is the operator's own (`--username`, `--password-file`), never the drone's.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
import uuid
from pathlib import Path
from typing import Any

from companion.errors import ConfigError
from companion.operator.commands import MQTT_COMMANDS
from companion.operator.config import MqttConfig, MqttTlsConfig
from companion.operator.mqtt_link import make_client
from companion.profile import load_profile

COMMANDS = MQTT_COMMANDS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--profile", type=Path, help="mission profile with an operator.mqtt section"
    )
    parser.add_argument("--host", help="broker host (default: the profile's, else 127.0.0.1)")
    parser.add_argument("--port", type=int)
    parser.add_argument("--prefix", help="topic prefix (default: the profile's)")
    parser.add_argument("--username")
    parser.add_argument("--password-file", type=Path)
    parser.add_argument("--ca-file", type=Path, help="TLS: the broker's CA certificate")
    sub = parser.add_subparsers(dest="action", required=True)
    send = sub.add_parser("send", help="send one command and print the vehicle's reply")
    send.add_argument("command", choices=COMMANDS)
    send.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the reply")
    send.add_argument("--choice", type=int, help="confirm: the candidate (1-based; 0 refuses)")
    watch = sub.add_parser("watch", help="tail telemetry (one line a second) and events")
    watch.add_argument("--duration", type=float, default=None, help="stop after this long")


def _config(args: argparse.Namespace) -> MqttConfig:
    base = MqttConfig()
    if args.profile is not None:
        mqtt = load_profile(args.profile).operator.mqtt
        if mqtt is None:
            raise ConfigError(f"{args.profile}: no operator.mqtt section")
        base = mqtt
    changes: dict[str, Any] = {"username": args.username, "password_file": args.password_file}
    if args.host:
        changes["host"] = args.host
    if args.port:
        changes["port"] = args.port
    if args.prefix:
        changes["topic_prefix"] = args.prefix
    if args.ca_file:
        changes["tls"] = MqttTlsConfig(ca_file=args.ca_file)
    return base.model_copy(update=changes)


async def send(
    config: MqttConfig, command: str, timeout_s: float, choice: int | None = None
) -> int:
    """Publish one command; print the reply. 0 accepted / in progress, 1 rejected, 2 none."""
    prefix = config.topic_prefix
    message_id = uuid.uuid4().hex[:16]
    async with make_client(config) as client:
        await client.subscribe(f"{prefix}/command/reply", qos=1)
        payload: dict[str, Any] = {"id": message_id, "command": command, "timestamp": time.time()}
        if choice is not None:
            payload["choice"] = choice
        await client.publish(f"{prefix}/command", json.dumps(payload), qos=1)
        try:
            async with asyncio.timeout(timeout_s):
                async for message in client.messages:
                    reply = json.loads(bytes(message.payload))
                    if reply.get("id") == message_id:
                        state = reply.get("status", {}).get("state", "?")
                        print(f"{command}: {reply['outcome']}: {reply['reason']} (state {state})")
                        return 1 if reply["outcome"] == "rejected" else 0
        except TimeoutError:
            pass
    print(f"{command}: no reply in {timeout_s:g} s (vehicle offline, or not allowed to command)")
    return 2


def format_telemetry(t: dict[str, Any]) -> str:
    """One human-readable line of a telemetry payload."""

    def num(value: Any, fmt: str) -> str:
        return "-" if value is None else format(value, fmt)

    sup = t.get("supervisor") or {}
    stamp = time.strftime("%H:%M:%S", time.localtime(t.get("time") or 0))
    why = f" [{sup['trigger']}]" if sup.get("trigger") else ""
    return (
        f"{stamp} {sup.get('state', '?')} {sup.get('action', '?')}{why} {t.get('mode', '?')}"
        f" alt {num(t.get('altitude_m'), '.1f')} m"
        f" goal {num(t.get('distance_to_goal_m'), '.1f')} m"
        f" fence {num(t.get('fence_margin_m'), '.1f')} m"
        f" batt {num(t.get('battery_pct'), '.0f')} %"
        f" sp {num(t.get('setpoint_hz'), '.0f')} Hz"
    )


def format_goal(goal: dict[str, Any]) -> str:
    if not goal.get("awaiting_confirmation"):
        return f"{goal.get('item')} p={goal.get('probability')} {goal.get('image')}"
    options = "; ".join(
        f"{c['choice']}: {c['label']} p={c['probability']:.2f}" for c in goal.get("candidates", [])
    )
    return (
        f"CONFIRM for {goal.get('instruction')!r} ({goal.get('reason')}): {options} "
        "-- vlfly operator ... send confirm --choice K"
    )


async def watch(config: MqttConfig, duration_s: float | None) -> int:
    prefix = config.topic_prefix
    last_line = 0.0
    async with make_client(config) as client:
        for topic in ("telemetry", "event", "status", "goal", "command/reply"):
            await client.subscribe(f"{prefix}/{topic}", qos=1)
        try:
            async with asyncio.timeout(duration_s):
                async for message in client.messages:
                    topic = str(message.topic).removeprefix(prefix + "/")
                    try:
                        data = json.loads(bytes(message.payload))
                    except (ValueError, TypeError):
                        continue
                    if topic == "telemetry":
                        if time.monotonic() - last_line >= 1.0:
                            last_line = time.monotonic()
                            print(format_telemetry(data), flush=True)
                    elif topic == "event":
                        print(f"  event: {data.get('text')}", flush=True)
                    elif topic == "status":
                        print(f"  vehicle {'online' if data.get('online') else 'OFFLINE'}")
                    elif topic == "goal":
                        print(f"  goal: {format_goal(data)}", flush=True)
                    else:
                        print(
                            f"  reply {data.get('id')}: {data.get('outcome')} {data.get('reason')}"
                        )
        except TimeoutError:
            pass
    return 0


def run(args: argparse.Namespace) -> int:
    import aiomqtt

    config = _config(args)
    try:
        if args.action == "send":
            return asyncio.run(send(config, args.command, args.timeout, args.choice))
        return asyncio.run(watch(config, args.duration))
    except aiomqtt.MqttError as error:
        print(f"MQTT broker {config.host}:{config.port}: {error}", file=sys.stderr)
        return 2
