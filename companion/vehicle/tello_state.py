"""Reading the Tello's state datagrams: the values the backend flies on, and the one take-over
a Tello can show (landing by itself). Pure (no sockets, no clock): the backend feeds it."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from companion.vehicle.tello_protocol import parse_state

GROUND_TOF_CM = 10  # the time-of-flight sensor's reading on the ground (its minimum)
LANDED_AFTER_S = 0.5  # on the ground this long while we thought it flew: it landed itself


@dataclass(frozen=True)
class TelloReading:
    """One state datagram in SI units (the drone's frame: velocities north/east/down)."""

    pitch_rad: float
    roll_rad: float
    yaw_rad: float
    north_m_s: float
    east_m_s: float
    down_m_s: float
    height_m: float
    tof_cm: float
    battery_pct: float


def decode_state(data: bytes) -> TelloReading | str:
    """The reading in one datagram, or the counter its drop goes to (`bad_packets`: missing or
    unparsable fields; `invalid_values`: NaN or infinite ones)."""
    try:
        fields = parse_state(data)
        pitch, roll, yaw = (math.radians(float(fields[k])) for k in ("pitch", "roll", "yaw"))
        vgx, vgy, vgz = (float(fields[k]) / 10.0 for k in ("vgx", "vgy", "vgz"))
        height_m = float(fields["h"]) / 100.0
        tof_cm = float(fields["tof"])
        battery = float(fields["bat"])
    except (KeyError, ValueError):
        return "bad_packets"
    values = (pitch, roll, yaw, vgx, vgy, vgz, height_m, tof_cm, battery)
    if not all(math.isfinite(v) for v in values):
        return "invalid_values"
    return TelloReading(pitch, roll, yaw, vgx, vgy, vgz, height_m, tof_cm, battery)


class YawRate:
    """The yaw rate from successive yaw readings (the state has no gyro rates)."""

    def __init__(self) -> None:
        self._last: tuple[float, float] | None = None

    def update(self, yaw_rad: float, now_s: float) -> float:
        rate = 0.0
        if self._last is not None and now_s > self._last[1]:
            step = math.remainder(yaw_rad - self._last[0], math.tau)
            rate = step / (now_s - self._last[1])
        self._last = (yaw_rad, now_s)
        return rate


class Landing(enum.Enum):
    """What `SelfLandingWatch` saw."""

    TOUCHED_DOWN = "touched down"  # the landing we (or the drone) began is over
    BY_ITSELF = "landing by itself"  # a descent nobody asked for: still in the air
    LANDED_BY_ITSELF = "landed by itself"  # ... or on the ground already


class SelfLandingWatch:
    """The one take-over a Tello can show: it lands by itself (its 15 s auto-land, a low
    battery, another app's `land`). Seen as a descent our sticks never asked for, lasting
    `LANDED_AFTER_S`, or as sitting on the ground while we think it flies. During a landing,
    touchdown is what the state says, not the reply to `land` (which may be lost, or an
    earlier command's): on the ground for `LANDED_AFTER_S`."""

    def __init__(self) -> None:
        self.ground_since_s: float | None = None

    def update(
        self,
        reading: TelloReading,
        now_s: float,
        *,
        flying: bool,
        landing: bool,
        taking_off: bool,
        in_companion_mode: bool,
        last_rc_up: int,
    ) -> Landing | None:
        """`landing`: in LANDING or AUTO_LAND; `last_rc_up`: the up/down stick last sent."""
        on_ground = reading.height_m <= 0.0 and reading.tof_cm <= GROUND_TOF_CM
        if landing and flying:
            if not on_ground:
                self.ground_since_s = None
            elif self.ground_since_s is None:
                self.ground_since_s = now_s
            elif now_s - self.ground_since_s >= LANDED_AFTER_S:
                self.ground_since_s = None
                return Landing.TOUCHED_DOWN
            return None
        if not flying or taking_off:
            self.ground_since_s = None
            return None
        sinking = in_companion_mode and reading.down_m_s >= 0.3 and last_rc_up >= 0
        if not (on_ground or sinking):
            self.ground_since_s = None
            return None
        if self.ground_since_s is None:
            self.ground_since_s = now_s
            return None
        if now_s - self.ground_since_s < LANDED_AFTER_S:
            return None
        self.ground_since_s = None
        return Landing.LANDED_BY_ITSELF if on_ground else Landing.BY_ITSELF
