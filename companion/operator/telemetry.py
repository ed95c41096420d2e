"""The mission as an operator watches it: one JSON-ready snapshot (MQTT P/telemetry)."""

from __future__ import annotations

import time
from typing import Any

from companion.mission import MissionRunner
from companion.safety.monitors import altitude_above_home_m


class TelemetrySnapshot:
    """Callable building the snapshot; remembers counters to turn them into rates."""

    def __init__(self, runner: MissionRunner, goal: dict[str, Any] | None = None) -> None:
        self.runner = runner
        self.goal = goal
        self._last: tuple[float, int, int] | None = None

    def _rates(self) -> dict[str, float | None]:
        now = time.monotonic()
        sent = self.runner.vehicle.counters.setpoints_sent
        ticks = self.runner.supervisor.counters.ticks
        last, self._last = self._last, (now, sent, ticks)
        if last is None or now - last[0] <= 0:
            return {"setpoint_hz": None, "supervisor_hz": None}
        dt = now - last[0]
        return {
            "setpoint_hz": round((sent - last[1]) / dt, 1),
            "supervisor_hz": round((ticks - last[2]) / dt, 1),
        }

    def __call__(self) -> dict[str, Any]:
        runner = self.runner
        sup, nav = runner.supervisor, runner.navigator
        tel = runner.vehicle.telemetry
        p, v = tel.position_ned, tel.velocity_ned
        home = sup.home or tel.home_ned
        command = sup.last_sent
        waypoint = nav.info().last_waypoint
        return {
            "time": time.time(),
            "position_ned_m": None if p is None else [p.north_m, p.east_m, p.down_m],
            "altitude_m": None if p is None else altitude_above_home_m(p, home),
            "velocity_ned_m_s": None if v is None else [v.north_m_s, v.east_m_s, v.down_m_s],
            "yaw_rad": None if tel.attitude is None else tel.attitude.yaw_rad,
            "armed": tel.armed,
            "mode": tel.mode,
            "battery_pct": tel.battery_remaining_pct,
            "battery_v": tel.battery_voltage_v,
            "supervisor": runner.operator.status(),
            "distance_to_goal_m": None if p is None else nav.distance_to_goal_m(p),
            "fence_margin_m": sup.fence_margin_m,
            "goal": self.goal,
            "waypoint": _numbers(waypoint),
            "command": None
            if command is None
            else {
                "forward_m_s": command.forward_m_s,
                "right_m_s": command.right_m_s,
                "down_m_s": command.down_m_s,
                "yaw_rate_rad_s": command.yaw_rate_rad_s,
            },
            **self._rates(),
        }


def _numbers(value: Any) -> list[float] | None:
    """A waypoint (array, tuple or dataclass of numbers) as a short list, else None."""
    if value is None:
        return None
    try:
        return [float(x) for x in list(value)[:4]]
    except (TypeError, ValueError):
        return None
