"""MAVSDK's telemetry subscriptions, as changes to the `Telemetry` snapshot.

MAVSDK calls back on its own threads; each callback only turns its reading into snapshot
fields and `post`s them (the backend hands them to the event loop). Readings that build on the
latest snapshot (attitude from two streams, the status-text history) travel as private keys
and are combined on the loop thread by `merge`, never on MAVSDK's threads, where a newer
queued update could be rolled back.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from typing import Any

from companion.types import Attitude, PositionNed, Telemetry, VelocityNed

#: MAVSDK's flight modes by the names the pymavlink backend reports for PX4.
PX4_MODE_NAMES = {
    "READY": "AUTO.READY",
    "TAKEOFF": "AUTO.TAKEOFF",
    "HOLD": "AUTO.LOITER",
    "MISSION": "AUTO.MISSION",
    "RETURN_TO_LAUNCH": "AUTO.RTL",
    "LAND": "AUTO.LAND",
    "OFFBOARD": "OFFBOARD",
    "FOLLOW_ME": "AUTO.FOLLOW_TARGET",
    "MANUAL": "MANUAL",
    "ALTCTL": "ALTCTL",
    "POSCTL": "POSCTL",
    "ACRO": "ACRO",
    "STABILIZED": "STABILIZED",
    "RATTITUDE": "RATTITUDE",
}


def set_rates(tel: Any, telemetry_hz: float) -> None:
    """Blocking (each waits for the autopilot's answer): call it in a worker thread."""
    with contextlib.suppress(Exception):  # the autopilot may refuse a rate: keep its own
        tel.set_rate_position_velocity_ned(telemetry_hz)
        tel.set_rate_attitude_euler(telemetry_hz)


def merge(latest: Telemetry, changes: dict[str, Any]) -> dict[str, Any]:
    """On the loop thread: `changes` with the private keys combined into snapshot fields."""
    if "_euler" in changes or "_yaw_rate" in changes:
        old = latest.attitude or Attitude(0.0, 0.0, 0.0, 0.0)
        roll, pitch, yaw = changes.pop("_euler", (old.roll_rad, old.pitch_rad, old.yaw_rad))
        rate = changes.pop("_yaw_rate", old.yaw_rate_rad_s)
        changes["attitude"] = Attitude(roll, pitch, yaw, rate)
    if "_status_text" in changes:
        changes["status_texts"] = (*latest.status_texts[-19:], changes.pop("_status_text"))
    return changes


def subscribe(
    tel: Any, post: Callable[..., None], clock: Callable[[], float], counts: dict[str, int]
) -> None:
    """Subscribe to every stream the companion reads; `counts` gets `invalid_values`."""

    def position(pv: Any, _: Any) -> None:
        p, v = pv.position, pv.velocity
        values = (p.north_m, p.east_m, p.down_m, v.north_m_s, v.east_m_s, v.down_m_s)
        if not all(math.isfinite(x) for x in values):
            counts["invalid_values"] += 1
            return
        post(
            position_ned=PositionNed(p.north_m, p.east_m, p.down_m),
            velocity_ned=VelocityNed(v.north_m_s, v.east_m_s, v.down_m_s),
            position_time_s=clock(),
        )

    def attitude(e: Any, _: Any) -> None:
        rad = math.radians
        post(_euler=(rad(e.roll_deg), rad(e.pitch_deg), rad(e.yaw_deg)),
             attitude_time_s=clock())  # fmt: skip

    def angular(a: Any, _: Any) -> None:
        post(_yaw_rate=a.yaw_rad_s)

    def flight_mode(mode: Any, _: Any) -> None:
        post(mode=PX4_MODE_NAMES.get(mode.name, mode.name))

    def health(h: Any, _: Any) -> None:
        ok = bool(h.is_local_position_ok)
        post(estimator_ok=ok, estimator_detail="" if ok else "local position not ok",
             estimator_time_s=clock())  # fmt: skip

    def battery(b: Any, _: Any) -> None:
        pct = b.remaining_percent
        post(
            battery_remaining_pct=pct if math.isfinite(pct) and pct >= 0 else None,
            battery_voltage_v=b.voltage_v if math.isfinite(b.voltage_v) else None,
            battery_time_s=clock(),
        )

    tel.subscribe_position_velocity_ned(position)
    tel.subscribe_attitude_euler(attitude)
    tel.subscribe_attitude_angular_velocity_body(angular)
    tel.subscribe_flight_mode(flight_mode)
    tel.subscribe_armed(lambda armed, _: post(armed=bool(armed)))
    tel.subscribe_in_air(lambda in_air, _: post(in_air=bool(in_air)))
    tel.subscribe_health(health)
    tel.subscribe_battery(battery)
    tel.subscribe_status_text(lambda st, _: post(_status_text=str(st.text)))
