"""The MQTT operator link: payload checks alone, then flights with a real mosquitto.

The flights run the emulated autopilot, `vlfly fly` and a real broker (TLS, passwords, the
documented ACL) as separate processes; an operator and a viewer connect with paho-mqtt. Effects
are measured at the autopilot, from the moment the test published the command.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import threading
import time

import pytest

from companion.operator.schema import CommandRejected, CommandValidator
from tests.support.emulator import MAV_MSG
from tests.support.fault_harness import (
    REPO,
    SETPOINT_PERIOD_S,
    Reaction,
    companion,
    is_hover,
    rig,
    save_reaction,
    write_profile,
)
from tests.support.mqtt_broker import PREFIX, Broker, MqttOperator

EFFECT_BOUND_S = 2 * SETPOINT_PERIOD_S  # one period by design, jitter on shared cores


# --- payload checks ----------------------------------------------------------------------


def _payload(**fields) -> bytes:
    return json.dumps({"id": "a1", "command": "pause", "timestamp": 1000.0, **fields}).encode()


@pytest.mark.parametrize(
    ("payload", "kind"),
    [
        (b"\xff\xfe", "malformed"),
        (b"{not json", "malformed"),
        (b"[1, 2]", "invalid"),
        (_payload(command="selfdestruct"), "unknown_command"),
        (_payload(command=3), "invalid"),
        (_payload(timestamp="1000"), "invalid"),  # strict: a string is not a time
        (_payload(extra=1), "invalid"),
        (_payload(id=""), "invalid"),
        (_payload(timestamp=900.0), "stale"),
        (_payload(timestamp=1100.0), "stale"),  # from the future
        (b'{"id": "a1", "command": "pause", "timestamp": NaN}', "stale"),
        (b" " * 5000, "too_large"),
    ],
)
def test_bad_payloads_are_rejected_with_a_reason(payload, kind):
    with pytest.raises(CommandRejected) as caught:
        CommandValidator(max_age_s=10.0).parse(payload, now_unix_s=1000.0)
    assert caught.value.kind == kind and caught.value.text


def test_a_valid_command_once_then_its_duplicate_is_refused():
    validator = CommandValidator(max_age_s=10.0)
    message = validator.parse(_payload(), 1001.0)
    assert (message.id, message.command) == ("a1", "pause")
    with pytest.raises(CommandRejected) as caught:
        validator.parse(_payload(), 1001.5)
    assert caught.value.kind == "duplicate" and caught.value.id == "a1"


# --- flights -----------------------------------------------------------------------------


def _first_setpoint(rig_, after_s: float, hover: bool) -> float:
    for row in rig_.records("setpoint"):
        if row["t"] >= after_s and is_hover(row) == hover:
            return row["t"]
    raise AssertionError(f"no {'hover' if hover else 'moving'} setpoint after {after_s}")


def _profile(tmp_path, r, broker, **kw):
    path = write_profile(tmp_path, r, **kw)
    import yaml

    data = yaml.safe_load(path.read_text())
    data["operator"] = {"mqtt": broker.mqtt_section(PREFIX)}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.network
@pytest.mark.sitl
def test_mqtt_pause_resume_viewer_refused_broker_killed_mission_completes(tmp_path):
    with Broker(tmp_path / "broker") as broker, rig("px4", tmp_path) as r:
        profile = _profile(
            tmp_path, r, broker, goal=(9.0, 0.0), safety={"geofence": {"radius_m": 30}}
        )
        operator = MqttOperator(broker, "operator")
        viewer = MqttOperator(broker, "viewer")
        try:
            with companion(tmp_path, profile) as comp:
                comp.wait_for("navigating", 40.0)
                time.sleep(1.0)
                assert operator.latest("status")[-1]["online"] is True  # retained, then live
                assert operator.latest("telemetry"), "no telemetry"
                denied_id, _ = viewer.send("pause")  # the ACL lets viewers only read
                assert operator.reply(denied_id, 1.0) is None

                watch = subprocess.Popen(
                    [sys.executable, "-m", "companion.cli", "operator", "--profile", str(profile),
                     "--username", "operator", "--password-file",
                     str(broker.password_file("operator")), "watch", "--duration", "4"],
                    cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                )  # fmt: skip
                watched_lines: list[str] = []
                threading.Thread(
                    target=lambda: watched_lines.extend(iter(watch.stdout.readline, "")),
                    daemon=True,
                ).start()
                deadline = time.monotonic() + 15  # the CLI starts (slowly on a busy machine)
                while time.monotonic() < deadline and not any(
                    "vehicle online" in line for line in watched_lines
                ):
                    time.sleep(0.05)
                pause_id, pause_s = operator.send("pause")
                reply = operator.reply(pause_id)
                assert reply is not None and reply["outcome"] == "accepted", reply
                assert reply["status"]["state"] == "PAUSED" and reply["status"]["paused"], reply
                confirm_id, _ = operator.send("confirm", choice=1)
                assert "nothing to confirm" in operator.reply(confirm_id)["reason"]
                time.sleep(1.5)
                paused = operator.latest("telemetry")[-1]["supervisor"]
                assert paused["state"] == "PAUSED" and paused["paused"], paused
                resume_id, resume_s = operator.send("resume")
                reply = operator.reply(resume_id)
                assert reply["outcome"] == "accepted", reply
                assert reply["status"]["state"] == "NOMINAL" and not reply["status"]["paused"]

                time.sleep(0.5)
                broker.kill()  # mid-flight: nothing in the air may change
                killed_s = time.monotonic()
                time.sleep(1.0)
                operator.close()
                broker.start()  # the link comes back by itself (back-off, max 1 s here)
                watcher = MqttOperator(broker, "operator")
                restarted_s = time.monotonic()
                deadline = restarted_s + 20
                while time.monotonic() < deadline and not watcher.latest("status"):
                    time.sleep(0.1)
                back_online = watcher.latest("status")
                back_online_s = time.monotonic() - restarted_s
                code = comp.wait(60.0)
                report = comp.report()
                watcher.close()
        finally:
            viewer.close()
    watch.wait(timeout=20)
    time.sleep(0.2)
    watched = "".join(watched_lines)
    assert report["outcome"] == "reached" and code == 0, report["failsafe"]
    assert " PAUSED HOVER [pause] OFFBOARD alt " in watched, watched
    assert "event: operator pause from MQTT operator: accepted" in watched, watched
    mqtt_lines = [line for line in comp.output.splitlines() if "MQTT" in line]
    why = (report["operator"]["mqtt"], mqtt_lines, broker.log())
    assert back_online and back_online[-1]["online"] is True, why
    print(f"status back {back_online_s:.1f} s after the broker restarted")
    assert report["operator"]["mqtt"]["connects"] >= 2
    assert report["operator"]["pause:accepted"] == 1  # the viewer's pause never arrived
    assert report["setpoint_max_gap_s"] < 0.2  # the broker's death did not starve the stream
    gaps = [row["t"] for row in r.records("setpoint") if row["t"] > killed_s]
    assert gaps, "no setpoints after the broker died"
    hover_s = _first_setpoint(r, pause_s, hover=True)
    moving_s = _first_setpoint(r, resume_s, hover=False)
    for name, command_s, effect_s in (
        ("MQTT pause", pause_s, hover_s),
        ("MQTT resume", resume_s, moving_s),
    ):
        save_reaction(
            Reaction(name, "px4", "operator", command_s, command_s, effect_s, outcome="reached")
        )
        assert effect_s - command_s <= EFFECT_BOUND_S, (name, effect_s - command_s)


def _fuzzed_payloads(rng: random.Random, n: int) -> list[bytes]:
    """Every way a command can be wrong; none of them a valid, fresh, new command."""
    now = time.time()
    good = {"id": "x", "command": "pause", "timestamp": now}
    out: list[bytes] = []
    for i in range(n):
        kind = i % 8
        if kind == 0:
            out.append(rng.randbytes(rng.randint(0, 200)))
        elif kind == 1:
            text = json.dumps({**good, "id": f"f{i}"})
            out.append(text[: rng.randint(0, len(text) - 1)].encode())
        elif kind == 2:
            out.append(
                json.dumps({**good, "id": f"f{i}", "command": f"cmd{rng.random()}"}).encode()
            )
        elif kind == 3:
            out.append(json.dumps({**good, "id": f"f{i}", "timestamp": now - 3600}).encode())
        elif kind == 4:
            key = rng.choice(["id", "command", "timestamp"])
            bad = dict(good, id=f"f{i}")
            bad[key] = rng.choice([None, [], {}, 1e308, -1, "", True])
            out.append(json.dumps(bad).encode())
        elif kind == 5:
            out.append(json.dumps([rng.random() for _ in range(5)]).encode())
        elif kind == 6:
            out.append(b'{"a":' * 3000)  # deep nesting, over the size cap
        else:
            out.append(json.dumps({**good, "id": f"f{i}", "extra": rng.random()}).encode())
    return out


def _fuzz_gcs(gcs, rng: random.Random, n: int, rate_hz: float) -> None:
    """COMMAND_LONGs for the companion that mean nothing it obeys (it must answer each)."""
    meaningful = {
        MAV_MSG.MAV_CMD_DO_PAUSE_CONTINUE,
        MAV_MSG.MAV_CMD_OVERRIDE_GOTO,
        MAV_MSG.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        MAV_MSG.MAV_CMD_NAV_LAND,
    }
    values = [0.0, 1.0, -1.0, 2.0, float("nan"), float("inf"), 1e9]
    next_s = time.monotonic()
    for i in range(n):
        command = rng.randrange(0, 65536)
        params = [rng.choice(values) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)]
        params += [rng.uniform(-1e4, 1e4) for _ in range(6)]
        if i % 10 == 0:
            command = rng.choice(sorted(meaningful - {20, 21}))
            params[0] = rng.choice([2.0, -1.0, float("nan"), 0.5])  # not 0 / 1: refused
        elif command in meaningful:
            command = 31000
        gcs.mav.command_long_send(1, 191, command, rng.randrange(256), *params)
        next_s += 1.0 / rate_hz
        time.sleep(max(0.0, next_s - time.monotonic()))


@pytest.mark.network
@pytest.mark.sitl
def test_10000_fuzzed_mqtt_and_10000_fuzzed_mavlink_commands_then_operator_cli_abort(tmp_path):
    n = 10_000
    with Broker(tmp_path / "broker") as broker, rig("px4", tmp_path) as r:
        profile = _profile(
            tmp_path, r, broker, goal=(60.0, 0.0), safety={"geofence": {"radius_m": 70}},
            mission={"timeout_s": 120},
        )  # fmt: skip
        operator = MqttOperator(broker, "operator")
        try:
            with companion(tmp_path, profile) as comp:
                comp.wait_for("navigating", 40.0)
                rng = random.Random(7)
                payloads = _fuzzed_payloads(rng, n)
                rate_hz = 400.0  # each stream; with both, the companion reads 800 a second
                gcs_fuzz = threading.Thread(target=_fuzz_gcs, args=(r.gcs, rng, n, rate_hz))
                gcs_fuzz.start()
                for i, payload in enumerate(payloads):
                    operator.client.publish(f"{PREFIX}/command", payload, qos=0)
                    if i % 40 == 39:
                        time.sleep(40 / rate_hz)
                gcs_fuzz.join()
                deadline = time.monotonic() + 30
                while time.monotonic() < deadline:
                    if len(operator.latest("command/reply")) >= n:
                        break
                    time.sleep(0.2)
                cli_password = broker.password_file("operator")
                abort = subprocess.run(
                    [sys.executable, "-m", "companion.cli", "operator", "--profile", str(profile),
                     "--username", "operator", "--password-file", str(cli_password),
                     "send", "abort"],
                    cwd=REPO, capture_output=True, text=True, timeout=30,
                )  # fmt: skip
                code = comp.wait(60.0)
                report = comp.report()
        finally:
            operator.close()
    replies = operator.latest("command/reply")
    mqtt_stats = report["operator"]["mqtt"]
    assert abort.returncode == 0 and "abort: in_progress" in abort.stdout, abort
    assert report["outcome"] == "aborted", report["failsafe"]
    assert code != 0
    assert mqtt_stats["commands_received"] == n + 1
    assert mqtt_stats["command/reply_sent"] == n + 1
    assert sum(1 for d in replies if d["outcome"] == "rejected") >= n
    rejected = sum(v for k, v in mqtt_stats.items() if k.startswith("rejected_"))
    assert rejected == n, mqtt_stats
    assert report["operator"].get("pause:accepted", 0) == 0  # no fuzzed payload acted
    assert report["link"]["inbound_commands"] == n
    acks = [
        row
        for row in r.records("forwarded")
        if row["type"] == "COMMAND_ACK" and row["src"] == [1, 191] and row["target"] == [255, 190]
    ]
    assert len(acks) >= n  # every fuzzed COMMAND_LONG answered (+ the abort's none: MQTT)
    # 0.07 s measured on an idle machine; PX4 fails safe past 1 s (another test's load here)
    assert report["setpoint_max_gap_s"] < 0.5, report["setpoint_max_gap_s"]


@pytest.mark.network
def test_goal_confirmation_over_mqtt_shows_candidates_and_takes_the_operators_pick(tmp_path):
    import asyncio
    from pathlib import Path

    from companion.grounding import GroundingOutcome
    from companion.operator.config import MqttConfig, MqttTlsConfig
    from companion.operator.goal_confirm import chosen_outcome, confirm_over_mqtt
    from models.instruction.base import EncodeResult
    from models.retrieval.ranker import RankedImage, Ranking

    images = []
    for name in ("mug", "cup"):
        path = tmp_path / f"{name}.png"
        path.write_bytes(b"\x89PNG fake " + name.encode())
        images.append(path)
    ranking = Ranking(
        "a photo of coffee cup",
        [RankedImage(images[0], None, "mug", 0.52, 0.3),
         RankedImage(images[1], None, "cup", 0.41, 0.29)],
        ambiguous=True, latency_ms=1.0, reason="top-1 p 0.52 < 0.6",
    )  # fmt: skip
    outcome = GroundingOutcome(
        "fly where I get my caffeine",
        EncodeResult("coffee cup", "a photo of coffee cup", "", "embedding"),
        ranking,
    )
    with Broker(tmp_path / "broker") as broker:
        config = MqttConfig(
            host="127.0.0.1", port=broker.port, topic_prefix=PREFIX, username="drone1",
            password_file=broker.password_file("drone1"),
            tls=MqttTlsConfig(ca_file=broker.certs["ca"]),
        )  # fmt: skip
        operator = MqttOperator(broker, "operator")
        operator.client.subscribe(f"{PREFIX}/goal/image/+", qos=1)
        images_seen: dict[str, bytes] = {}
        operator.client.on_message = lambda c, u, m: (
            images_seen.__setitem__(m.topic, m.payload)
            if "/goal/image/" in m.topic
            else MqttOperator._on_message(operator, c, u, m)
        )

        def answer() -> None:
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not operator.latest("goal"):
                time.sleep(0.05)
            operator.send("pause")  # not now: only a confirmation is awaited
            operator.send("confirm", choice=7)  # no such candidate
            operator.send("confirm", choice=2)

        threading.Thread(target=answer, daemon=True).start()
        try:
            choice = asyncio.run(confirm_over_mqtt(config, outcome, 5, timeout_s=15))
            time.sleep(0.3)
        finally:
            operator.close()
    goal = operator.latest("goal")[-1]
    assert goal["awaiting_confirmation"] and [c["label"] for c in goal["candidates"]] == [
        "mug",
        "cup",
    ]
    assert images_seen[f"{PREFIX}/goal/image/2"] == images[1].read_bytes()
    replies = [(r["command"], r["outcome"]) for r in operator.latest("command/reply")]
    assert replies == [("pause", "rejected"), ("confirm", "rejected"), ("confirm", "accepted")]
    assert choice == 2
    picked = chosen_outcome(outcome, choice)
    assert picked.ranking.best.label == "cup" and not picked.ambiguous
    assert Path(picked.goal_summary()["image"]) == images[1]
