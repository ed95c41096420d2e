"""The emulated Tello on real sockets: SDK commands on UDP, state and video to the client.

Like the drone: it answers on its command port to whoever sent the command, sends the state
string about every 100 ms to that client's address on the state port (8890 by default; the real
drone always uses 8890) and, after `streamon`, raw H.264 to the client's video port (11111).
Loopback ports are configurable so tests run side by side. `TelloServer` is the socket side
only; `serve` runs it on the free kinematic body, `vlfly sim --vehicle tello` in the world.

    python -m sitl.tello [--host 127.0.0.1] [--command-port 8889] [--state-port 8890]
"""

from __future__ import annotations

import argparse
import json
import selectors
import signal
import socket
import sys
import time

from companion.vehicle.tello_protocol import (
    AUTO_LAND_S,
    COMMAND_PORT,
    STATE_PERIOD_S,
    STATE_PORT,
    format_state,
)
from sitl.tello.drone import EmulatedTello, StickResponse

TICK_S = 0.005


class TelloServer:
    """The drone's UDP side around an `EmulatedTello`; call `poll()` in the caller's loop."""

    def __init__(self, drone: EmulatedTello, host: str, command_port: int, state_port: int) -> None:
        self.drone = drone
        self.state_port = state_port
        self._commands = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._commands.bind((host, command_port))
        self.command_port = self._commands.getsockname()[1]
        self._state_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._commands, selectors.EVENT_READ)
        self.client: tuple[str, int] | None = None
        self.stats = {"datagrams": 0, "replies": 0, "state_sent": 0}
        self._next_state = time.monotonic()

    def poll(self, timeout_s: float = TICK_S) -> None:
        """Wait up to `timeout_s` for commands, answer them, advance the drone, send state."""
        for _key, _ in self._selector.select(timeout=timeout_s):
            data, address = self._commands.recvfrom(2048)
            self.stats["datagrams"] += 1
            reply = self.drone.command(data, time.monotonic())
            if self.drone.sdk_mode:
                self.client = address
            if reply is not None:
                self._reply(reply, address)
        now = time.monotonic()
        for reply in self.drone.step(now):
            if self.client is not None:
                self._reply(reply, self.client)
        if self.client is not None and now >= self._next_state:
            self._next_state = max(self._next_state + STATE_PERIOD_S, now - STATE_PERIOD_S)
            state = format_state(self.drone.state())
            self._state_out.sendto(state, (self.client[0], self.state_port))
            self.stats["state_sent"] += 1

    def _reply(self, reply: bytes, address: tuple[str, int]) -> None:
        self._commands.sendto(reply, address)
        self.stats["replies"] += 1

    def summary(self) -> dict[str, object]:
        d = self.drone
        return {
            **self.stats,
            "errors": d.errors,
            "ignored": d.ignored,
            "auto_landed": d.auto_landed,
            "flying": d.flying,
            "battery_pct": round(d.battery_pct, 2),
            # Ground truth, in the drone's own frame (x along its heading at power-on).
            "position_local": [round(v, 3) for v in d.local_position()],
        }

    def close(self) -> None:
        self._selector.close()
        self._commands.close()
        self._state_out.close()


def serve(
    host: str,
    command_port: int,
    state_port: int,
    battery_pct: float,
    auto_land_s: float,
    sticks: StickResponse,
) -> dict[str, object]:
    drone = EmulatedTello(sticks=sticks, battery_pct=battery_pct, auto_land_s=auto_land_s)
    server = TelloServer(drone, host, command_port, state_port)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    print("READY " + json.dumps({"command_port": server.command_port,
                                 "state_port": state_port}), flush=True)  # fmt: skip
    try:
        while not stop["now"]:
            server.poll()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return server.summary()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--command-port", type=int, default=COMMAND_PORT, help="0: any free")
    parser.add_argument("--state-port", type=int, default=STATE_PORT)
    parser.add_argument("--battery", type=float, default=100.0, help="battery at start, %%")
    parser.add_argument(
        "--auto-land-s", type=float, default=AUTO_LAND_S, help="quiet time before it lands itself"
    )
    parser.add_argument("--stick-max-m-s", type=float, default=1.0, help="speed at full stick")
    parser.add_argument("--stick-dead-band", type=int, default=5)
    args = parser.parse_args(argv)
    sticks = StickResponse(
        max_horizontal_m_s=args.stick_max_m_s,
        max_vertical_m_s=args.stick_max_m_s,
        dead_band=args.stick_dead_band,
    )
    stats = serve(
        args.host, args.command_port, args.state_port, args.battery, args.auto_land_s, sticks
    )
    print("STATS " + json.dumps(stats), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
