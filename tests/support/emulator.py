"""Test helpers: run an emulated autopilot as a separate process and talk to it with pymavlink.

`EmulatorProcess` starts `python -m sitl.autopilot`, waits for its READY line and always kills
it on exit; `MavPeer` is a raw pymavlink client (a companion or GCS stand-in) with the few
waits the tests need. Test support, outside the packages (tests/support/); bench/ uses it too.
"""

from __future__ import annotations

import json
import os
import selectors
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

# mavutil picks MAVLink 1 or 2 from this variable at import; the autopilots speak MAVLink 2.
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

MAV_MSG = mavutil.mavlink


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class EmulatorProcess:
    """`python -m sitl.autopilot ARGS` (or another emulator `module` that prints READY and
    STATS lines the same way, such as sitl.tello) as a child process (context manager)."""

    def __init__(
        self, args: Sequence[str], startup_timeout_s: float = 30.0, module: str = "sitl.autopilot"
    ) -> None:
        self.args = [sys.executable, "-m", module, *args]
        self.startup_timeout_s = startup_timeout_s
        self.proc: subprocess.Popen[str] | None = None
        self.ready: dict = {}
        self.stats: dict | None = None
        self.output = ""

    def __enter__(self) -> EmulatorProcess:
        self.proc = subprocess.Popen(
            self.args,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
        )
        try:
            self.ready = self._wait_ready()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _wait_ready(self) -> dict:
        assert self.proc is not None and self.proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + self.startup_timeout_s
        while time.monotonic() < deadline:
            if not sel.select(timeout=0.2):
                if self.proc.poll() is not None:
                    break
                continue
            line = self.proc.stdout.readline()
            if not line:
                break
            self.output += line
            if line.startswith("READY "):
                return json.loads(line[len("READY ") :])
        raise RuntimeError(f"emulator did not start: {self.output}")

    def port(self, index: int = 0) -> int:
        return int(self.ready["links"][index]["port"])

    def stop(self) -> dict | None:
        """Terminate (SIGTERM, then kill) and return the STATS printed on exit."""
        if self.proc is None:
            return self.stats
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self.output += out or ""
        for line in self.output.splitlines():
            if line.startswith("STATS "):
                self.stats = json.loads(line[len("STATS ") :])
        self.proc = None
        return self.stats

    def __exit__(self, *exc: object) -> None:
        self.stop()


class MavPeer:
    """A raw pymavlink peer. `udpin` listens (like MAVSDK udpin://); `tcp` connects."""

    def __init__(
        self,
        url: str,
        source_system: int = 245,
        source_component: int = 191,
        heartbeat_as: int | None = None,
    ) -> None:
        self.conn = mavutil.mavlink_connection(
            url, source_system=source_system, source_component=source_component, autoreconnect=True
        )
        self.mav = self.conn.mav
        self.latest: dict[str, object] = {}  # last message of each type seen
        self.statustexts: list[tuple[float, int, str]] = []  # (monotonic time, severity, text)
        # MAV_TYPE to heartbeat as, at 1 Hz while receiving (MAV_TYPE_GCS: PX4 then sends this
        # link STATUSTEXT, as it does only to GCS links); None: no heartbeats.
        self.heartbeat_as = heartbeat_as
        self.heartbeats_sent = 0
        self._next_heartbeat_s = 0.0

    @classmethod
    def udp_listener(cls, **kw) -> MavPeer:
        peer = cls("udpin:127.0.0.1:0", **kw)
        # A test that looks away for seconds must not lose what comes meanwhile (a small UDP
        # buffer overflows in 2-3 s at 100 datagrams a second).
        peer.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        return peer

    @property
    def local_port(self) -> int:
        return self.conn.port.getsockname()[1]

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> MavPeer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def recv(self, types: str | Sequence[str] | None = None, timeout_s: float = 5.0, cond=None):
        """Next message of `types` (and satisfying `cond`) within timeout_s, else None."""
        deadline = time.monotonic() + timeout_s
        if isinstance(types, str):
            types = [types]
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            msg = self._recv_one(min(left, 0.2))
            if msg is None or (types is not None and msg.get_type() not in types):
                continue
            if cond is None or cond(msg):
                return msg

    def _recv_one(self, timeout_s: float):
        if self.heartbeat_as is not None and time.monotonic() >= self._next_heartbeat_s:
            self._next_heartbeat_s = time.monotonic() + 1.0
            self.mav.heartbeat_send(self.heartbeat_as, MAV_MSG.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self.heartbeats_sent += 1
        msg = self.conn.recv_match(blocking=timeout_s > 0, timeout=max(timeout_s, 0.0))
        return self._note(msg)

    def _note(self, msg):
        if msg is None or msg.get_type() == "BAD_DATA":
            return None
        self.latest[msg.get_type()] = msg
        if msg.get_type() == "STATUSTEXT":
            self.statustexts.append((time.monotonic(), msg.severity, msg.text))
        return msg

    def drain(self) -> None:
        """Read (and record) whatever is already waiting, without blocking."""
        for _ in range(100_000):
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            self._note(msg)

    def pump(self, seconds: float) -> None:
        """Receive (and record) everything for `seconds`."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self._recv_one(min(left, 0.1))

    def stream_velocity(
        self,
        seconds: float,
        vn: float = 0.0,
        ve: float = 0.0,
        vd: float = 0.0,
        yaw_rate: float = 0.0,
        frame: int = 1,
        rate_hz: float = 20.0,
    ) -> float:
        """Stream a velocity setpoint for `seconds` while receiving; returns the last send time."""
        end = time.monotonic() + seconds
        next_send = time.monotonic()
        last = next_send
        while (now := time.monotonic()) < end:
            if now >= next_send:
                self.velocity_ned(vn, ve, vd, yaw_rate, frame)
                last = now
                next_send += 1.0 / rate_hz
            self._recv_one(max(0.0, min(next_send, end) - time.monotonic()))
        return last

    def request_streams(self, rate_hz: int = 10, target_system: int = 1) -> None:
        """REQUEST_DATA_STREAM for every group, as MAVProxy does on connecting (stock
        ArduCopter streams almost nothing on a port until asked)."""
        self.mav.request_data_stream_send(target_system, 1, MAV_MSG.MAV_DATA_STREAM_ALL, rate_hz, 1)

    def wait_heartbeat(self, timeout_s: float = 10.0, cond=None):
        return self.recv("HEARTBEAT", timeout_s, cond=cond)

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(
            MAV_MSG.MAV_TYPE_ONBOARD_CONTROLLER, MAV_MSG.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )

    def command(
        self,
        command: int,
        *params: float,
        timeout_s: float = 5.0,
        target_system: int = 1,
        target_component: int = 1,
    ) -> int | None:
        """COMMAND_LONG and wait for its COMMAND_ACK; returns the MAV_RESULT (None on timeout)."""
        ack = self.command_ack(
            command, *params, timeout_s=timeout_s, target=(target_system, target_component)
        )
        return None if ack is None else ack.result

    def command_ack(
        self, command: int, *params: float, timeout_s: float = 5.0, target=(1, 1)
    ) -> Any:
        """COMMAND_LONG to `target` and its first COMMAND_ACK from there (None on timeout)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.drain()  # an ACK must not land in a socket buffer already full of telemetry
        self.mav.command_long_send(*target, command, 0, *p)
        return self.recv(
            "COMMAND_ACK",
            timeout_s,
            cond=lambda m: (
                m.command == command and (m.get_srcSystem(), m.get_srcComponent()) == tuple(target)
            ),
        )

    def velocity_ned(self, vn: float, ve: float, vd: float, yaw_rate: float = 0.0, frame=1):
        """Velocity + yaw-rate setpoint (type_mask 1479) in `frame`."""
        self.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, 1479, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, yaw_rate
        )


class UdpRelay:
    """A UDP link in the middle, that a test can cut: autopilot <-> relay <-> companion.

    The autopilot's link sends to `autopilot_side_port`; the relay forwards to the companion's
    `companion_port` from `companion_side_port`, and what comes back goes to whichever address
    the autopilot last sent from. `cut()` drops everything both ways (a radio out of range)
    until `restore()`; works the same in front of an emulator or a real autopilot.
    """

    def __init__(
        self, companion_port: int, host: str = "127.0.0.1", autopilot_side_port: int = 0
    ) -> None:
        self._to_autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._to_autopilot.bind((host, autopilot_side_port))  # PX4 SITL sends to 14540+N
        self._to_companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._to_companion.bind((host, 0))
        self._companion = (host, companion_port)
        self._autopilot: tuple[str, int] | None = None
        self.cut_since: float | None = None
        self.dropped = 0
        self.forwarded = 0
        self._stop = False
        import threading

        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)

    @property
    def autopilot_side_port(self) -> int:
        return self._to_autopilot.getsockname()[1]

    def __enter__(self) -> UdpRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop = True
        self._thread.join(2.0)
        self._to_autopilot.close()
        self._to_companion.close()

    def cut(self) -> float:
        self.cut_since = time.monotonic()
        return self.cut_since

    def restore(self) -> float:
        self.cut_since = None
        return time.monotonic()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._to_autopilot, selectors.EVENT_READ)
        sel.register(self._to_companion, selectors.EVENT_READ)
        while not self._stop:
            for key, _ in sel.select(timeout=0.05):
                sock = key.fileobj
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self._to_autopilot:
                    self._autopilot = addr
                    target, out = self._companion, self._to_companion
                else:
                    if self._autopilot is None:
                        continue
                    target, out = self._autopilot, self._to_autopilot
                if self.cut_since is not None:
                    self.dropped += 1
                    continue
                try:
                    out.sendto(data, target)
                    self.forwarded += 1
                except OSError:
                    pass
