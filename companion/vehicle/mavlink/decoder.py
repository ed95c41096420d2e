"""MAVLink messages from the autopilot -> `Telemetry`: pure decoding, no I/O, no clock.

`TelemetryDecoder.decode(t, msg, now_s, home)` returns the snapshot after one message (None for
a message that changes no telemetry); a message with impossible content (a NaN position, ...)
raises `InvalidMessage`, which the vehicle counts in `invalid_values`, and changes nothing. The
decoder keeps only what decoding itself needs: whether EXTENDED_SYS_STATE has been heard (then
`in_air` is the autopilot's, else a guess from the height) and the recent ground positions for
the steady-estimate readiness check.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.types import Attitude, PositionNed, Telemetry, VelocityNed
from companion.vehicle.flavours import Flavour

_IN_AIR_STATES = {
    mavlink2.MAV_LANDED_STATE_IN_AIR,
    mavlink2.MAV_LANDED_STATE_TAKEOFF,
    mavlink2.MAV_LANDED_STATE_LANDING,
}
STATUS_TEXTS_KEPT = 20
# Readiness waits for a steady position: on PX4 SIH the local position still walked about
# 2.5 m in the seconds after "Ready for takeoff" (a take-off then drifted sideways and once
# ended low enough to be read as a take-over). Steady: the position spread over
# READY_STEADY_S under READY_STEADY_SPREAD_M.
READY_STEADY_S = 2.0
READY_STEADY_SPREAD_M = 0.15


class InvalidMessage(ValueError):
    """A decodable message with impossible content; it changes no telemetry."""


def _finite(*values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise InvalidMessage("non-finite value")


class TelemetryDecoder:
    """Decodes the autopilot's telemetry messages for one flavour (PX4 or ArduCopter)."""

    def __init__(self, flavour: Flavour) -> None:
        self.flavour = flavour
        self.have_landed_state = False  # EXTENDED_SYS_STATE heard: in_air is the autopilot's
        # (time, position) samples on the ground, for the steady-estimate readiness check.
        self.ground_samples: deque[tuple[float, PositionNed]] = deque()
        self._decoders = {
            "LOCAL_POSITION_NED": self._local_position,
            "ATTITUDE": self._attitude,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "SYS_STATUS": self._sys_status,
            "BATTERY_STATUS": self._battery_status,
            "HOME_POSITION": self._home_position,
            "ESTIMATOR_STATUS": self._estimator,
            "EKF_STATUS_REPORT": self._estimator,
            "STATUSTEXT": self._statustext,
            "RC_CHANNELS": self._rc_channels,
        }

    def handles(self, kind: str) -> bool:
        return kind in self._decoders

    def decode(
        self, t: Telemetry, msg: Any, now_s: float, home: PositionNed | None = None
    ) -> Telemetry | None:
        """The snapshot after `msg` (a telemetry message other than HEARTBEAT), None when it
        changes nothing. `home`: the vehicle's home, for the in-air guess."""
        decoder = self._decoders.get(msg.get_type())
        return None if decoder is None else decoder(t, msg, now_s, home)

    def heartbeat(
        self, t: Telemetry, msg: Any, now_s: float, home: PositionNed | None = None
    ) -> Telemetry:
        """The snapshot after the autopilot's own HEARTBEAT: armed, mode, connected."""
        armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        custom_mode = int(msg.custom_mode)
        in_air = t.in_air if self.have_landed_state else self.guess_in_air(armed, t, home)
        return replace(
            t,
            time_s=now_s,
            armed=armed,
            mode=self.flavour.mode_name(custom_mode),
            custom_mode=custom_mode,
            in_air=in_air,
            autopilot_connected=True,
            last_heartbeat_s=now_s,
        )

    @staticmethod
    def guess_in_air(armed: bool, t: Telemetry, home: PositionNed | None) -> bool:
        # Without EXTENDED_SYS_STATE: armed and clearly above home.
        if not armed or t.position_ned is None:
            return False
        return t.position_ned.down_m - (home.down_m if home else 0.0) < -0.3

    def position_steady(self, now_s: float) -> bool:
        """The local position has been sampled on the ground for READY_STEADY_S and spread less
        than READY_STEADY_SPREAD_M in that time (any axis)."""
        samples = [p for t, p in self.ground_samples if now_s - t <= READY_STEADY_S + 0.5]
        if not self.ground_samples or now_s - self.ground_samples[0][0] < READY_STEADY_S:
            return False
        if not samples:
            return False
        spread = max(
            max(values) - min(values)
            for values in zip(*((p.north_m, p.east_m, p.down_m) for p in samples), strict=True)
        )
        return bool(spread <= READY_STEADY_SPREAD_M)

    # --- one decoder per message -----------------------------------------------------------

    def _local_position(
        self, t: Telemetry, msg: Any, now_s: float, home: PositionNed | None
    ) -> Telemetry:
        # A NaN position is no position: it ages like a missing one.
        _finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        t = replace(
            t,
            time_s=now_s,
            position_ned=PositionNed(float(msg.x), float(msg.y), float(msg.z)),
            velocity_ned=VelocityNed(float(msg.vx), float(msg.vy), float(msg.vz)),
            position_time_s=now_s,
        )
        if not self.have_landed_state:
            t = replace(t, in_air=self.guess_in_air(t.armed, t, home))
        samples = self.ground_samples
        if t.armed or t.in_air:
            samples.clear()
        else:
            assert t.position_ned is not None
            samples.append((now_s, t.position_ned))
            while len(samples) > 2 and now_s - samples[1][0] >= READY_STEADY_S:
                samples.popleft()  # keep one sample at least READY_STEADY_S old
        return t

    def _attitude(self, t: Telemetry, msg: Any, now_s: float, home: Any) -> Telemetry:
        values = (msg.roll, msg.pitch, msg.yaw, msg.yawspeed)
        _finite(*values)
        attitude = Attitude(*(float(v) for v in values))
        return replace(t, time_s=now_s, attitude=attitude, attitude_time_s=now_s)

    def _extended_sys_state(self, t: Telemetry, msg: Any, now_s: float, home: Any) -> Telemetry:
        self.have_landed_state = True
        return replace(t, time_s=now_s, in_air=msg.landed_state in _IN_AIR_STATES)

    def _sys_status(self, t: Telemetry, msg: Any, now_s: float, home: Any) -> Telemetry:
        volts = None if msg.voltage_battery in (0, 0xFFFF) else msg.voltage_battery / 1000.0
        return _with_battery(t, now_s, msg.battery_remaining, volts)

    def _battery_status(self, t: Telemetry, msg: Any, now_s: float, home: Any) -> Telemetry | None:
        if msg.id != 0:
            return None  # the first battery is the one SYS_STATUS reports too
        cells = [v for v in msg.voltages if v not in (0xFFFF, 0)]
        volts = sum(cells) / 1000.0 if cells else t.battery_voltage_v
        return _with_battery(t, now_s, msg.battery_remaining, volts)

    def _home_position(self, t: Telemetry, msg: Any, now_s: float, home: Any) -> Telemetry | None:
        if not self.flavour.home_in_local_frame:
            return None  # ArduPilot sends x = y = z = 0: home is where it armed
        values = (msg.x, msg.y, msg.z)
        _finite(*values)
        return replace(t, time_s=now_s, home_ned=PositionNed(*(float(v) for v in values)))

    def _estimator(self, t: Telemetry, msg: Any, now_s: float, home: Any) -> Telemetry:
        ok, detail = self.flavour.estimator_verdict(int(msg.flags))
        return replace(
            t, time_s=now_s, estimator_ok=ok, estimator_detail=detail, estimator_time_s=now_s
        )

    def _statustext(self, t: Telemetry, msg: Any, now_s: float, home: Any) -> Telemetry:
        texts = (*t.status_texts, str(msg.text))[-STATUS_TEXTS_KEPT:]
        return replace(t, time_s=now_s, status_texts=texts)

    def _rc_channels(self, t: Telemetry, msg: Any, now_s: float, home: Any) -> Telemetry:
        count = max(0, min(18, int(msg.chancount)))
        raw = [int(getattr(msg, f"chan{i}_raw")) for i in range(1, count + 1)]
        channels = tuple(0 if v == 0xFFFF else v for v in raw)
        return replace(t, time_s=now_s, rc_channels_us=channels, rc_time_s=now_s)


def missing_for_flight(
    t: Telemetry, now_s: float, max_age_s: float, position_steady: bool
) -> list[str]:
    """What keeps the vehicle from flying: stale position or attitude, an estimator that says
    no, or (on the ground) a position still settling. Empty: ready."""
    missing = []
    if not now_s - t.position_time_s <= max_age_s:
        missing.append("LOCAL_POSITION_NED")
    if not now_s - t.attitude_time_s <= max_age_s:
        missing.append("ATTITUDE")
    if t.estimator_ok is False:
        missing.append(f"a usable position estimate ({t.estimator_detail})")
    if not missing and not t.armed and not position_steady:
        missing.append(
            f"steady position (it moved more than {READY_STEADY_SPREAD_M} m within "
            f"{READY_STEADY_S} s on the ground: the estimate is still settling)"
        )
    return missing


def _with_battery(t: Telemetry, now_s: float, remaining: int, volts: float | None) -> Telemetry:
    """SYS_STATUS and BATTERY_STATUS report the battery alike (remaining < 0: unknown)."""
    pct = None if remaining < 0 else float(remaining)
    return replace(
        t, time_s=now_s, battery_remaining_pct=pct, battery_voltage_v=volts, battery_time_s=now_s
    )
