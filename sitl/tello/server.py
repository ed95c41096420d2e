"""The emulated Tello on real sockets: SDK commands on UDP, state datagrams to the client.

Like the drone: it answers on its command port to whoever sent the command, and sends the state
string about every 100 ms to that client's address on the state port (8890 by default; the real
drone always uses 8890). Loopback ports are configurable so tests run side by side.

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
    COMMAND_PORT,
    STATE_PERIOD_S,
    STATE_PORT,
    format_state,
)
from sitl.tello.drone import EmulatedTello

TICK_S = 0.01


def serve(host: str, command_port: int, state_port: int, battery_pct: float) -> dict[str, int]:
    drone = EmulatedTello(battery_pct=battery_pct)
    commands = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    commands.bind((host, command_port))
    state_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    selector = selectors.DefaultSelector()
    selector.register(commands, selectors.EVENT_READ)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    client: tuple[str, int] | None = None
    stats = {"datagrams": 0, "replies": 0, "state_sent": 0}
    print("READY " + json.dumps({"command_port": commands.getsockname()[1],
                                 "state_port": state_port}), flush=True)  # fmt: skip
    next_state = time.monotonic()
    try:
        while not stop["now"]:
            for _key, _ in selector.select(timeout=TICK_S):
                data, address = commands.recvfrom(2048)
                stats["datagrams"] += 1
                reply = drone.command(data, time.monotonic())
                if drone.sdk_mode:
                    client = address
                if reply is not None:
                    commands.sendto(reply, address)
                    stats["replies"] += 1
            now = time.monotonic()
            for reply in drone.step(now):
                if client is not None:
                    commands.sendto(reply, client)
                    stats["replies"] += 1
            if client is not None and now >= next_state:
                next_state = max(next_state + STATE_PERIOD_S, now - STATE_PERIOD_S)
                state_out.sendto(format_state(drone.state()), (client[0], state_port))
                stats["state_sent"] += 1
    except KeyboardInterrupt:
        pass
    finally:
        commands.close()
        state_out.close()
    stats.update(errors=drone.errors, ignored=drone.ignored, auto_landed=drone.auto_landed)
    return stats


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--command-port", type=int, default=COMMAND_PORT, help="0: any free")
    parser.add_argument("--state-port", type=int, default=STATE_PORT)
    parser.add_argument("--battery", type=float, default=100.0, help="battery at start, %%")
    args = parser.parse_args(argv)
    stats = serve(args.host, args.command_port, args.state_port, args.battery)
    print("STATS " + json.dumps(stats), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
