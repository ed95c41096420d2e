"""The Tello SDK 2.0 text protocol as the drone speaks it: commands in, replies and state out.

Pure (no sockets, no clock), so the Tello backend, the emulator (`sitl`) and their tests share
one reading of the SDK:

- commands are UTF-8 text on UDP 8889; the first must be `command` (SDK mode); a control or
  set command is answered `ok` or `error`, a read command (`battery?`) with its value, and
  `rc a b c d` with nothing at all;
- anything malformed, unknown or out of range is answered `error` (never a crash);
- the state string goes to the client's port 8890 about every 100 ms, in the SDK 2.0 field
  order (mission-pad fields first, -1 / 0 without pads).

Facts: `../shared/REFERENCE.md` (Tello SDK 2.0), checked against the SDK 2.0 user guide and
djitellopy's parser (which reads the same fields by name).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

COMMAND_PORT, STATE_PORT, VIDEO_PORT = 8889, 8890, 11111
AUTO_LAND_S = 15.0  # the drone lands by itself this long after its last command
STATE_PERIOD_S = 0.1

_MOVES = {"up", "down", "left", "right", "forward", "back"}  # cm, 20-500
_TURNS = {"cw", "ccw"}  # degrees, 1-360
_BARE = {"command", "takeoff", "land", "streamon", "streamoff", "emergency", "stop"}
_READS = {"speed?", "battery?", "time?", "wifi?", "sdk?", "sn?", "height?", "temp?", "attitude?",
          "baro?", "tof?", "acceleration?"}  # fmt: skip


@dataclass(frozen=True)
class TelloCommand:
    """One parsed command: its word and integer arguments."""

    name: str
    args: tuple[int, ...] = ()

    @property
    def answered(self) -> bool:
        """`rc` is the one command the drone never answers."""
        return self.name != "rc"


class BadCommand(ValueError):
    """Malformed, unknown or out of range: the drone answers `error`."""


def _ints(words: list[str], count: int, low: int, high: int) -> tuple[int, ...]:
    if len(words) != count:
        raise BadCommand(f"expected {count} argument(s), got {len(words)}")
    try:
        values = tuple(int(w) for w in words)
    except ValueError:
        raise BadCommand(f"not integers: {words}") from None
    if not all(low <= v <= high for v in values):
        raise BadCommand(f"out of range {low}..{high}: {values}")
    return values


def parse_command(data: bytes) -> TelloCommand:
    """The command in one datagram; raises BadCommand for anything the drone refuses."""
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise BadCommand("not UTF-8") from None
    words = text.split()
    if not words or len(text) > 100:
        raise BadCommand("empty or too long")
    name, rest = words[0].lower(), words[1:]
    if name in _BARE or name in _READS:
        if rest:
            raise BadCommand(f"{name} takes no argument")
        return TelloCommand(name)
    if name == "rc":
        return TelloCommand(name, _ints(rest, 4, -100, 100))
    if name in _MOVES:
        return TelloCommand(name, _ints(rest, 1, 20, 500))
    if name in _TURNS:
        return TelloCommand(name, _ints(rest, 1, 1, 360))
    if name == "speed":
        return TelloCommand(name, _ints(rest, 1, 10, 100))
    raise BadCommand(f"unknown command {name!r}")


@dataclass(frozen=True)
class TelloState:
    """What the state string reports, in the units of the protocol's fields."""

    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    yaw_deg: float = 0.0  # -180..180, clockwise from the heading at power-on
    vgx_cm_s: float = 0.0  # velocities along the power-on heading's axes (x forward, y right)
    vgy_cm_s: float = 0.0
    vgz_cm_s: float = 0.0  # positive down
    templ_c: int = 60
    temph_c: int = 63
    tof_cm: float = 10.0  # time-of-flight distance to the floor (10 when on the ground)
    height_cm: float = 0.0
    battery_pct: float = 100.0
    baro_m: float = 0.0
    motor_time_s: float = 0.0
    agx: float = 0.0  # acceleration, 0.001 g
    agy: float = 0.0
    agz: float = -1000.0


def format_state(state: TelloState) -> bytes:
    """The SDK 2.0 state string (`mid:-1;x:0;...;agz:-1000.00;\\r\\n`), as the drone sends it:
    angles, velocities, temperatures, distances, battery and time as integers; the rest with two
    decimals. Velocities are in the SDK's dm/s, a tenth of `vg*_cm_s`."""

    def i(value: float) -> int:
        return round(value) if math.isfinite(value) else 0

    s = state
    fields = (
        "mid:-1;x:0;y:0;z:0;mpry:0,0,0;"
        f"pitch:{i(s.pitch_deg)};roll:{i(s.roll_deg)};yaw:{i(s.yaw_deg)};"
        f"vgx:{i(s.vgx_cm_s / 10)};vgy:{i(s.vgy_cm_s / 10)};vgz:{i(s.vgz_cm_s / 10)};"
        f"templ:{s.templ_c};temph:{s.temph_c};tof:{i(s.tof_cm)};h:{i(s.height_cm)};"
        f"bat:{i(s.battery_pct)};baro:{s.baro_m:.2f};time:{i(s.motor_time_s)};"
        f"agx:{s.agx:.2f};agy:{s.agy:.2f};agz:{s.agz:.2f};\r\n"
    )
    return fields.encode("ascii")


def parse_state(data: bytes) -> dict[str, str]:
    """field -> text for one state datagram (the companion's side converts units)."""
    text = data.decode("ascii", "replace").strip()
    out = {}
    for part in text.split(";"):
        key, sep, value = part.partition(":")
        if sep and key:
            out[key.strip()] = value.strip()
    return out
