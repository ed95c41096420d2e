"""A noisy link, on demand: malformed and misleading MAVLink sent from the autopilot's own port.

Set the emulator-only parameter SIM_MAV_FUZZ to N (like ArduPilot SITL's SIM_* fault
parameters) and the autopilot sends N fuzz datagrams on its first link, about 1000 a second,
from its own address: the companion's address filter cannot help, only its parser and its
identity checks can. Each datagram is of one kind, in turn, and the autopilot counts how many of
each it sent (`fuzz_sent` in its STATS line), so a test can check that every one was counted:

- `garbage`: random bytes; `bad_crc`: a real frame with one byte changed; `truncated`: a real
  frame cut short (all three are bad data to the receiver);
- `unknown_id`: a well-formed frame of a message id no dialect has;
- `nan_position`: a LOCAL_POSITION_NED from the autopilot's own id holding NaN;
- `other_system`: a HEARTBEAT of another autopilot (system id + 100) claiming POSCTL;
- `other_component`: an ATTITUDE from component 50 of the autopilot's system.
"""

from __future__ import annotations

import math
import random
import struct
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

if TYPE_CHECKING:
    from sitl.autopilot.base import EmulatedAutopilot

KINDS = (
    "garbage",
    "bad_crc",
    "truncated",
    "unknown_id",
    "nan_position",
    "other_system",
    "other_component",
)
RATE_PER_S = 1000.0
_POSCTL = 3 << 16
_UNKNOWN_MSG_ID = 0xFFFE0  # a 24-bit id no dialect uses


def _frame(message: mavlink2.MAVLink_message, system: int, component: int) -> bytes:
    encoder = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    return bytes(message.pack(encoder))


def _unknown_frame(system: int, component: int, rng: random.Random) -> bytes:
    payload = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
    msg_id = _UNKNOWN_MSG_ID
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, rng.randrange(256), system, component,
        msg_id & 0xFFFF, msg_id >> 16,
    )  # fmt: skip
    crc = mavlink2.x25crc(header[1:] + payload)  # no CRC extra is known for an unknown id
    return header + payload + struct.pack("<H", crc.crc)


class FuzzSender:
    """Sends `count` fuzz datagrams on the autopilot's first link, spread over time."""

    def __init__(self, autopilot: EmulatedAutopilot, count: int, seed: int = 0) -> None:
        self.autopilot = autopilot
        self.remaining = count
        self.rng = random.Random(seed)
        self._started_s: float | None = None
        self._sent = 0

    def make(self, kind: str) -> bytes:
        ap, rng = self.autopilot, self.rng
        sys_id, comp_id = ap.system_id, ap.component_id
        if kind == "garbage":
            return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120)))
        good = _frame(
            mavlink2.MAVLink_local_position_ned_message(0, 1.0, 2.0, -1.0, 0.0, 0.0, 0.0),
            sys_id,
            comp_id,
        )
        if kind == "bad_crc":
            data = bytearray(good)
            index = rng.randrange(10, len(data))
            data[index] ^= 1 << rng.randrange(8)
            return bytes(data)
        if kind == "truncated":
            return good[: rng.randrange(11, len(good) - 1)]
        if kind == "unknown_id":
            return _unknown_frame(sys_id, comp_id, rng)
        if kind == "nan_position":
            nan = math.nan
            message = mavlink2.MAVLink_local_position_ned_message(0, nan, nan, nan, 0.0, 0.0, 0.0)
            return _frame(message, sys_id, comp_id)
        if kind == "other_system":
            heartbeat = mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR, ap.autopilot_type, 1 | 128, _POSCTL, 4, 3
            )
            return _frame(heartbeat, (sys_id + 100) % 256, comp_id)
        attitude = mavlink2.MAVLink_attitude_message(0, 0.5, 0.5, 3.0, 0.0, 0.0, 0.0)
        return _frame(attitude, sys_id, 50)

    def send_due(self, now_s: float) -> bool:
        """Send what is due by now; True once all are sent."""
        if self._started_s is None:
            self._started_s = now_s
        due = min(self.remaining, int((now_s - self._started_s) * RATE_PER_S) + 1 - self._sent)
        link = self.autopilot.links[0]
        for _ in range(max(0, due)):
            kind = KINDS[self._sent % len(KINDS)]
            link.send_raw(self.make(kind))
            self.autopilot.fuzz_sent[kind] = self.autopilot.fuzz_sent.get(kind, 0) + 1
            self._sent += 1
            self.remaining -= 1
        return self.remaining <= 0
