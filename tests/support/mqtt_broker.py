"""A real mosquitto for the tests: free port, TLS with certificates made here, passwords, ACL.

The ACL is the one the README documents (`mission_profiles/mosquitto/acl`): only the operator
role may publish commands; the drone publishes its telemetry and reads its commands; a viewer
only reads.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import paho.mqtt.client as mqtt
import pytest

REPO = Path(__file__).resolve().parents[2]
ACL_FILE = REPO / "mission_profiles" / "mosquitto" / "acl"
PREFIX = "vlfly/drone1"
USERS = {"drone1": "drone-secret", "operator": "operator-secret", "viewer": "viewer-secret"}


def mosquitto_binary() -> str:
    found = shutil.which("mosquitto") or shutil.which("/usr/sbin/mosquitto")
    if found is None:
        pytest.skip("mosquitto is not installed (scripts/ensure_system_deps.sh installs it)")
    return found


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_certificates(folder: Path) -> dict[str, Path]:
    """A CA and a server certificate for 127.0.0.1 (openssl), as an integrator would make."""
    folder.mkdir(parents=True, exist_ok=True)
    ca_key, ca = folder / "ca.key", folder / "ca.crt"
    key, csr, cert = folder / "server.key", folder / "server.csr", folder / "server.crt"
    ext = folder / "san.ext"
    ext.write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=vlfly-test-ca",
        "-keyout", str(ca_key), "-out", str(ca))  # fmt: skip
    run("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1",
        "-keyout", str(key), "-out", str(csr))  # fmt: skip
    run("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key),
        "-CAcreateserial", "-days", "2", "-extfile", str(ext), "-out", str(cert))  # fmt: skip
    return {"ca": ca, "cert": cert, "key": key}


@dataclass
class Broker:
    folder: Path
    secure: bool = True
    port: int = field(default_factory=free_tcp_port)
    proc: subprocess.Popen[bytes] | None = None
    certs: dict[str, Path] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        conf = [f"listener {self.port} 127.0.0.1", "persistence false", "log_dest stderr"]
        if os.getuid() == 0:
            # As root mosquitto drops to the "mosquitto" user, who cannot read pytest's
            # private tmp folder; the test broker keeps the test's own user.
            conf.append("user root")
        if self.secure:
            self.certs = make_certificates(self.folder / "certs")
            passwords = self.folder / "passwords"
            passwords.write_text("")
            for user, password in USERS.items():
                subprocess.run(
                    ["mosquitto_passwd", "-b", str(passwords), user, password],
                    check=True,
                    capture_output=True,
                )
            passwords.chmod(0o600)
            conf += [
                "allow_anonymous false",
                f"password_file {passwords}",
                f"acl_file {ACL_FILE}",
                f"cafile {self.certs['ca']}",
                f"certfile {self.certs['cert']}",
                f"keyfile {self.certs['key']}",
            ]
        else:
            conf.append("allow_anonymous true")
        (self.folder / "mosquitto.conf").write_text("\n".join(conf) + "\n")

    def password_file(self, user: str) -> Path:
        path = self.folder / f"{user}.password"
        path.write_text(USERS[user] + "\n")
        return path

    def start(self) -> Broker:
        log = open(self.folder / "mosquitto.log", "ab")
        self.proc = subprocess.Popen(
            [mosquitto_binary(), "-c", str(self.folder / "mosquitto.conf")],
            stdout=log,
            stderr=log,
        )
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return self
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"mosquitto did not start:\n{self.log()}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(5)

    def log(self) -> str:
        path = self.folder / "mosquitto.log"
        return path.read_text(errors="replace")[-3000:] if path.exists() else ""

    def mqtt_section(self, prefix: str = "vlfly/drone1") -> dict[str, object]:
        """The profile's operator.mqtt for the drone's account."""
        section: dict[str, object] = {
            "host": "127.0.0.1",
            "port": self.port,
            "topic_prefix": prefix,
            "telemetry_hz": 5,
            "reconnect_max_s": 1.0,
        }
        if self.secure:
            section |= {
                "username": "drone1",
                "password_file": str(self.password_file("drone1")),
                "tls": {"ca_file": str(self.certs["ca"])},
            }
        return section

    def __enter__(self) -> Broker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.kill()


class MqttOperator:
    """A paho-mqtt client logged in as `user`; records what it receives, with its times."""

    def __init__(self, broker: Broker, user: str) -> None:
        self.received: list[tuple[float, str, dict]] = []
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"test-{user}")
        client.username_pw_set(user, USERS[user])
        client.tls_set(ca_certs=str(broker.certs["ca"]))
        client.on_message = self._on_message
        client.connect("127.0.0.1", broker.port)
        for topic in ("status", "telemetry", "event", "goal", "command/reply"):
            client.subscribe(f"{PREFIX}/{topic}", qos=1)
        client.loop_start()
        self.client = client
        self._count = 0

    def _on_message(self, client, userdata, message) -> None:
        try:
            data = json.loads(message.payload)
        except (ValueError, RecursionError):
            return
        self.received.append((time.monotonic(), message.topic, data))

    def send(self, command: str, **extra) -> tuple[str, float]:
        self._count += 1
        message_id = f"{command}-{self._count}"
        payload = {"id": message_id, "command": command, "timestamp": time.time(), **extra}
        sent = time.monotonic()
        self.client.publish(f"{PREFIX}/command", json.dumps(payload), qos=1)
        return message_id, sent

    def reply(self, message_id: str, timeout_s: float = 5.0) -> dict | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for _, topic, data in list(self.received):
                if topic.endswith("/command/reply") and data.get("id") == message_id:
                    return data
            time.sleep(0.01)
        return None

    def latest(self, topic: str) -> list[dict]:
        return [d for _, t, d in list(self.received) if t == f"{PREFIX}/{topic}"]

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()
