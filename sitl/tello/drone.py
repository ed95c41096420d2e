"""An emulated DJI Tello: the SDK 2.0 behaviour on the kinematic multirotor, no sockets.

What a companion must handle, as the real drone does it: nothing is obeyed before `command`
(SDK mode); `takeoff`, `land` and the moves answer `ok` only once done; `rc` sticks are stick
fractions with a dead band, not m/s, and are never answered; `stop` hovers; `emergency` cuts the
motors; 15 s without any command it lands by itself; the battery drains and `takeoff` is refused
below 10 %. The UDP side is `sitl.tello.server`; time is passed in (`now_s`), so tests step it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from companion.vehicle.tello_protocol import (
    AUTO_LAND_S,
    BadCommand,
    TelloState,
    parse_command,
)
from sitl.dynamics import Multirotor, MultirotorLimits, MultirotorState, body_to_ned, wrap_pi


class TelloBody(Protocol):
    """What the emulator flies: the free kinematic body below, or the simulator's `World`
    (obstacles, collisions, the rendered camera) behind the same five members."""

    @property
    def state(self) -> MultirotorState: ...

    def set_velocity_target_ned(
        self, north_m_s: float, east_m_s: float, down_m_s: float, yaw_rate_rad_s: float
    ) -> None: ...

    def set_velocity_target_body(
        self, forward_m_s: float, right_m_s: float, down_m_s: float, yaw_rate_rad_s: float
    ) -> None: ...

    def step(self, dt_s: float) -> Any: ...

    def place(self, position_ned: tuple[float, float, float], yaw_rad: float) -> Any: ...


class FreeBody(Multirotor):
    """The kinematic multirotor alone (no world), for tests and the bare UDP emulator."""

    def place(self, position_ned: tuple[float, float, float], yaw_rad: float) -> MultirotorState:
        self.reset(position_ned, yaw_rad)
        return self.state


@dataclass(frozen=True)
class StickResponse:
    """How the emulated drone turns `rc` stick values (-100..100) into rates."""

    max_horizontal_m_s: float = 1.0  # full stick (SDK mode, not sport)
    max_vertical_m_s: float = 1.0
    max_yaw_rate_deg_s: float = 100.0
    dead_band: int = 5  # sticks inside +-dead_band do nothing


def stick_velocity(
    sticks: tuple[int, int, int, int], response: StickResponse
) -> tuple[float, float, float, float]:
    """What `rc a b c d` makes the drone fly: (forward, right, down m/s, yaw rate rad/s)."""
    a, b, c, d = (0 if abs(v) <= response.dead_band else v for v in sticks)
    return (
        b / 100 * response.max_horizontal_m_s,
        a / 100 * response.max_horizontal_m_s,
        -c / 100 * response.max_vertical_m_s,
        math.radians(d / 100 * response.max_yaw_rate_deg_s),
    )


TAKEOFF_HEIGHT_M = 0.8
MOVE_SPEED_M_S = 0.6  # `forward 100` and the like, and take-off / landing climb rates
FLYING_DRAIN_PCT_S = 0.13  # about 13 minutes of flight
IDLE_DRAIN_PCT_S = 0.01
MIN_TAKEOFF_BATTERY_PCT = 10.0


class EmulatedTello:
    """Feed it datagrams with `command(data, now_s)` and time with `step(now_s)`; it returns
    the replies to send (bytes) as they become due."""

    def __init__(
        self,
        sticks: StickResponse | None = None,
        battery_pct: float = 100.0,
        body: TelloBody | None = None,
        auto_land_s: float = AUTO_LAND_S,
    ) -> None:
        self.auto_land_s = auto_land_s
        self.sticks = sticks or StickResponse()
        self.body: TelloBody = body or FreeBody(MultirotorLimits(max_horizontal_speed_m_s=3.0))
        # The drone's own frame: yaw 0 and x forward at power-on (it has no compass heading).
        self.power_on_yaw_rad = float(self.body.state.yaw_rad)
        self._origin_ned = np.array(self.body.state.position_ned, dtype=float)
        self.battery_pct = battery_pct
        self.sdk_mode = False
        self.streaming = False
        self.flying = False
        self.motor_time_s = 0.0
        self.last_command_s: float | None = None
        self.auto_landed = 0
        self.errors = 0  # commands answered `error`
        self.ignored = 0  # datagrams before SDK mode
        self._rc = (0, 0, 0, 0)
        self._task: tuple[str, float] | None = None  # (what, target) finishing with `ok`
        self._move_target = np.zeros(3)
        self._now_s: float | None = None

    # --- commands ---------------------------------------------------------------------------

    def command(self, data: bytes, now_s: float) -> bytes | None:
        """One datagram on the command port; the immediate reply, or None (rc, deferred ok)."""
        self.step(now_s)
        try:
            cmd = parse_command(data)
        except BadCommand:
            if not self.sdk_mode:
                self.ignored += 1
                return None
            self.errors += 1
            return b"error"
        if not self.sdk_mode and cmd.name != "command":
            self.ignored += 1
            return None
        self.last_command_s = now_s
        if cmd.name.endswith("?"):
            reply = self._read(cmd.name)
        else:
            reply = getattr(self, f"_do_{cmd.name}")(*cmd.args)
        if reply == b"error":
            self.errors += 1
        return reply

    def _do_command(self) -> bytes:
        self.sdk_mode = True
        return b"ok"

    def _do_takeoff(self) -> bytes | None:
        if self.flying or self.battery_pct < MIN_TAKEOFF_BATTERY_PCT or self._task:
            return b"error"
        self.flying = True
        self._rc = (0, 0, 0, 0)
        self._task = ("takeoff", TAKEOFF_HEIGHT_M)
        return None  # `ok` once up there

    def _do_land(self) -> bytes | None:
        if not self.flying:
            return b"error"
        self._rc = (0, 0, 0, 0)
        self._task = ("land", 0.0)
        return None

    def _do_emergency(self) -> bytes:
        self.flying = False
        self._task = None
        self._rc = (0, 0, 0, 0)
        st = self.body.state
        self.body.place((float(st.position_ned[0]), float(st.position_ned[1]), 0.0), st.yaw_rad)
        return b"ok"

    def _do_stop(self) -> bytes:
        self._rc = (0, 0, 0, 0)
        self._task = None if self._task is None or self._task[0] != "land" else self._task
        return b"ok"

    def _do_rc(self, a: int, b: int, c: int, d: int) -> None:
        if self.flying and (self._task is None or self._task[0] not in ("takeoff", "land")):
            self._task = None  # sticks override a move
            self._rc = (a, b, c, d)
        return None

    def _do_streamon(self) -> bytes:
        self.streaming = True
        return b"ok"

    def _do_streamoff(self) -> bytes:
        self.streaming = False
        return b"ok"

    def _do_speed(self, cm_s: int | None = None) -> bytes:
        return b"ok"

    def _move(self, forward_m: float, right_m: float, up_m: float) -> bytes | None:
        if not self.flying or self._task is not None:
            return b"error"
        st = self.body.state
        north, east = body_to_ned(forward_m, right_m, st.yaw_rad)
        self._move_target = st.position_ned + np.array([north, east, -up_m])
        self._rc = (0, 0, 0, 0)
        self._task = ("move", 0.0)
        return None

    def _do_forward(self, cm: int) -> bytes | None:
        return self._move(cm / 100, 0.0, 0.0)

    def _do_back(self, cm: int) -> bytes | None:
        return self._move(-cm / 100, 0.0, 0.0)

    def _do_right(self, cm: int) -> bytes | None:
        return self._move(0.0, cm / 100, 0.0)

    def _do_left(self, cm: int) -> bytes | None:
        return self._move(0.0, -cm / 100, 0.0)

    def _do_up(self, cm: int) -> bytes | None:
        return self._move(0.0, 0.0, cm / 100)

    def _do_down(self, cm: int) -> bytes | None:
        return self._move(0.0, 0.0, -cm / 100)

    def _turn(self, degrees: float) -> bytes | None:
        if not self.flying or self._task is not None:
            return b"error"
        self._task = ("turn", wrap_pi(self.body.state.yaw_rad + math.radians(degrees)))
        self._rc = (0, 0, 0, 0)
        return None

    def _do_cw(self, degrees: int) -> bytes | None:
        return self._turn(degrees)

    def _do_ccw(self, degrees: int) -> bytes | None:
        return self._turn(-degrees)

    def _read(self, name: str) -> bytes:
        st = self.state()
        values = {
            "battery?": f"{round(st.battery_pct)}",
            "speed?": "100.0",
            "time?": f"{round(st.motor_time_s)}s",
            "height?": f"{round(st.height_cm / 10)}dm",
            "temp?": f"{st.templ_c}~{st.temph_c}C",
            "attitude?": f"pitch:{round(st.pitch_deg)};roll:{round(st.roll_deg)};"
            f"yaw:{round(st.yaw_deg)};",
            "baro?": f"{st.baro_m:.2f}",
            "tof?": f"{round(st.tof_cm * 10)}mm",
            "acceleration?": f"agx:{st.agx:.2f};agy:{st.agy:.2f};agz:{st.agz:.2f};",
            "wifi?": "90",
            "sdk?": "20",
            "sn?": "0TQZVLFLYSIM01",
        }
        return values.get(name, "error").encode()

    # --- time -------------------------------------------------------------------------------

    def step(self, now_s: float) -> list[bytes]:
        """Advance to `now_s`; the deferred replies (`ok` of a finished take-off, land, move)."""
        if self._now_s is None:
            self._now_s = now_s
        dt = now_s - self._now_s
        if dt <= 0:
            return []
        self._now_s = now_s
        replies: list[bytes] = []
        quiet = self.last_command_s is not None and now_s - self.last_command_s > self.auto_land_s
        landing = self._task is not None and self._task[0] in ("land", "auto_land")
        if self.flying and quiet and not landing:
            self.auto_landed += 1
            self._rc = (0, 0, 0, 0)
            self._task = ("auto_land", 0.0)
        self._steer()
        self.body.step(dt)
        st = self.body.state
        if self.flying:
            self.motor_time_s += dt
        drain = FLYING_DRAIN_PCT_S if self.flying else IDLE_DRAIN_PCT_S
        self.battery_pct = max(0.0, self.battery_pct - drain * dt)
        done = self._task_done(st)
        if done is not None:
            self._task = None
            if done in ("land", "auto_land"):
                self.flying = False
            if done != "auto_land":
                replies.append(b"ok")
        return replies

    def _steer(self) -> None:
        st = self.body.state
        if self._task is None:
            sticks = self._rc if self.flying else (0, 0, 0, 0)
            self.body.set_velocity_target_body(*stick_velocity(sticks, self.sticks))
            return
        what, target = self._task
        if what == "takeoff":  # slowing into the take-off height, as the drone does
            climb = min(MOVE_SPEED_M_S, 1.5 * (target - st.altitude_m) + 0.05)
            self.body.set_velocity_target_ned(0.0, 0.0, -climb, 0.0)
        elif what in ("land", "auto_land"):
            self.body.set_velocity_target_ned(0.0, 0.0, MOVE_SPEED_M_S, 0.0)
        elif what == "turn":
            error = wrap_pi(target - st.yaw_rad)
            self.body.set_velocity_target_ned(0.0, 0.0, 0.0, max(-1.5, min(1.5, 2.0 * error)))
        else:
            delta = self._move_target - st.position_ned
            distance = float(math.sqrt(float((delta**2).sum())))
            speed = min(MOVE_SPEED_M_S, 2.0 * distance)
            v = delta / distance * speed if distance > 1e-6 else np.zeros(3)
            self.body.set_velocity_target_ned(float(v[0]), float(v[1]), float(v[2]), 0.0)

    def _task_done(self, st) -> str | None:
        if self._task is None:
            return None
        what, target = self._task
        if what == "takeoff" and st.altitude_m >= target - 0.02:
            return what
        if what in ("land", "auto_land") and st.on_ground:
            return what
        if what == "turn" and abs(wrap_pi(target - st.yaw_rad)) < math.radians(1.0):
            return what
        if what == "move":
            delta = self._move_target - st.position_ned
            if float((delta**2).sum()) < 0.03**2:
                return what
        return None

    # --- what the state string says ---------------------------------------------------------

    def local_position(self) -> tuple[float, float, float]:
        """Where the drone is in its own frame (x ahead at power-on, y right, z down) from
        where it was powered on: the truth the companion's dead reckoning estimates."""
        yaw0 = self.power_on_yaw_rad
        delta = np.asarray(self.body.state.position_ned, dtype=float) - self._origin_ned
        north, east, down = (float(v) for v in delta)
        return (
            north * math.cos(yaw0) + east * math.sin(yaw0),
            -north * math.sin(yaw0) + east * math.cos(yaw0),
            down,
        )

    def state(self) -> TelloState:
        st = self.body.state
        yaw0 = self.power_on_yaw_rad
        north, east, down = (float(v) for v in st.velocity_ned)
        # vgx / vgy along the power-on heading's axes, yaw from it, as the drone reports them.
        ahead = north * math.cos(yaw0) + east * math.sin(yaw0)
        right = -north * math.sin(yaw0) + east * math.cos(yaw0)
        height_m = st.altitude_m
        return TelloState(
            pitch_deg=0.0,
            roll_deg=0.0,
            yaw_deg=math.degrees(wrap_pi(st.yaw_rad - yaw0)),
            vgx_cm_s=100 * ahead,
            vgy_cm_s=100 * right,
            vgz_cm_s=100 * down,
            tof_cm=max(10.0, 100 * height_m),
            height_cm=100 * height_m,
            battery_pct=self.battery_pct,
            baro_m=height_m,
            motor_time_s=self.motor_time_s,
        )
