"""An in-process `Vehicle` for the MissionRunner and supervisor unit tests.

A test double of our own interface (the integration suites use real autopilots and emulators
in other processes): a point mass that follows the companion's velocity setpoints in OFFBOARD,
climbs in TAKEOFF, holds in HOLD, descends in LAND and flies home in RETURN, with its telemetry
published at 50 Hz on the event loop. Knobs inject the faults: a pilot's mode change, a frozen
position, a silent link, a bad estimate, a low battery, a refused mode, a take-off that never
completes. It records what the companion commanded, with loop times.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass, replace

from companion.errors import LinkLostError, OperatorTookOver, SafetyTrip, VehicleRejected
from companion.types import Attitude, PositionNed, Telemetry, VelocityCommand, VelocityNed
from companion.vehicle.base import CompanionHealth, SafeMode, Vehicle, VehicleCounters

COMPANION_MODE = "OFFBOARD"
_MODE_OF = {SafeMode.HOLD: "HOLD", SafeMode.RETURN: "RETURN", SafeMode.LAND: "LAND"}


@dataclass
class Knobs:
    position_frozen: bool = False
    link_up: bool = True
    estimator_ok: bool | None = True
    battery_pct: float = 90.0
    refuse_modes: frozenset[str] = frozenset()
    takeoff_stalls: bool = False
    drop_setpoints: bool = False  # the setpoints never arrive (PX4's offboard loss follows)
    forced_velocity: tuple[float, float, float] | None = None  # flies this whatever it is told
    arm_delay_s: float = 0.0  # between the arm request and the vehicle showing armed
    return_alt_m: float = 0.0  # RETURN first climbs to this height (PX4 RTL_RETURN_ALT)
    takeoff_param_s: float = 0.0  # the MIS_TAKEOFF_ALT round trip before the take-off command


class VehicleDouble(Vehicle):
    def __init__(self, *, rate_hz: float = 50.0, link_timeout_s: float = 0.5) -> None:
        super().__init__()
        self.knobs = Knobs()
        self.rate_hz = rate_hz
        self.link_timeout_s = link_timeout_s
        self.mode = "HOLD"
        self.armed = False
        self.north = self.east = 0.0
        self.down = 0.0
        self.yaw = 0.0
        self.velocity = (0.0, 0.0, 0.0)
        self.target_velocity = (0.0, 0.0, 0.0, 0.0)  # n, e, d, yaw rate
        self.takeoff_alt = 0.0
        self.setpoints: list[tuple[float, VelocityCommand]] = []
        self.mode_requests: list[tuple[float, str]] = []  # (loop time, mode) asked by the companion
        self.blind: list[tuple[float, SafeMode]] = []
        self.arm_requests: list[float] = []
        self.max_height = 0.0
        self.disarm_requests: list[float] = []
        self.statustexts: list[tuple[str, str]] = []
        self.health = CompanionHealth.STANDBY
        self._task: asyncio.Task[None] | None = None
        self._last_setpoint_s = -math.inf
        self._last_heartbeat_s = -math.inf

    # --- lifecycle -------------------------------------------------------------------------

    async def connect(self, timeout_s: float = 30) -> None:
        self._task = asyncio.create_task(self._simulate(), name="vehicle-double")
        await self.wait_until_connected()

    async def wait_until_connected(self) -> None:
        for _ in range(100):
            if self.telemetry.autopilot_connected:
                return
            await asyncio.sleep(0.01)

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    @property
    def is_connected(self) -> bool:
        return self.telemetry.autopilot_connected

    async def wait_ready(self, timeout_s: float) -> Telemetry:
        return self.telemetry

    @property
    def home(self) -> PositionNed:
        return PositionNed(0.0, 0.0, 0.0)

    # --- the simulated vehicle ----------------------------------------------------------------

    async def _simulate(self) -> None:
        loop = asyncio.get_running_loop()
        dt = 1.0 / self.rate_hz
        last = loop.time()
        while True:
            await asyncio.sleep(dt)
            now = loop.time()
            self._step(now - last, now)
            last = now

    def _step(self, dt: float, now: float) -> None:
        vn, ve, vd, yaw_rate = self._control(now)
        self.velocity = (vn, ve, vd)
        self.north += vn * dt
        self.east += ve * dt
        self.down = min(0.0, self.down + vd * dt)
        self.yaw = (self.yaw + yaw_rate * dt + math.pi) % (2 * math.pi) - math.pi
        self.max_height = max(self.max_height, -self.down)
        if self.mode == "LAND" and self.down >= 0.0 and self.armed:
            self.armed = False
        if self.mode == "TAKEOFF" and -self.down >= self.takeoff_alt - 0.05:
            self.mode = "HOLD"
        if self.knobs.link_up:
            self._last_heartbeat_s = now
        t = self._hub.latest
        update: dict[str, object] = {
            "time_s": now,
            "armed": self.armed,
            "mode": self.mode,
            "in_air": self.down < -0.05,
            "last_heartbeat_s": self._last_heartbeat_s,
            "autopilot_connected": now - self._last_heartbeat_s < self.link_timeout_s,
            "attitude": Attitude(0.0, 0.0, self.yaw, yaw_rate),
            "attitude_time_s": now,
            "estimator_ok": self.knobs.estimator_ok,
            "battery_remaining_pct": self.knobs.battery_pct,
        }
        if not self.knobs.position_frozen and self.knobs.link_up:
            update["position_ned"] = PositionNed(self.north, self.east, self.down)
            update["velocity_ned"] = VelocityNed(vn, ve, vd)
            update["position_time_s"] = now
        if not self.knobs.link_up:
            update = {"autopilot_connected": update["autopilot_connected"]}
        was_connected = t.autopilot_connected
        self._hub.publish(replace(t, **update))
        if was_connected and not self._hub.latest.autopilot_connected:
            self._hub.fail_waiters(LinkLostError("double: link lost"))

    def _control(self, now: float) -> tuple[float, float, float, float]:
        if not self.armed:
            return 0.0, 0.0, 0.0, 0.0
        if self.mode == COMPANION_MODE and self.knobs.forced_velocity is not None:
            return (*self.knobs.forced_velocity, 0.0)  # a motor out, a gale: it cannot follow
        if self.mode == COMPANION_MODE:
            if now - self._last_setpoint_s > 1.0:  # PX4: offboard loss -> hold
                self.mode = "HOLD"
                return 0.0, 0.0, 0.0, 0.0
            return self.target_velocity
        if self.mode == "TAKEOFF":
            return 0.0, 0.0, 0.0 if self.knobs.takeoff_stalls else -1.0, 0.0
        if self.mode == "LAND":
            return 0.0, 0.0, 1.0, 0.0
        if self.mode == "RETURN":
            if -self.down < self.knobs.return_alt_m - 0.05:
                return 0.0, 0.0, -1.0, 0.0
            d = math.hypot(self.north, self.east)
            if d < 0.1:
                self.mode = "LAND"
                return 0.0, 0.0, 0.0, 0.0
            return -self.north / d, -self.east / d, 0.0, 0.0
        return 0.0, 0.0, 0.0, 0.0  # HOLD, or a pilot's mode

    # --- faults --------------------------------------------------------------------------------

    def pilot_switches_to(self, mode: str) -> None:
        self.mode = mode
        if self.armed:
            self._flag_takeover(mode)

    # --- commands ------------------------------------------------------------------------------

    def _now(self) -> float:
        return asyncio.get_running_loop().time()

    def _check_takeover(self) -> None:
        if self._operator_took_over.is_set():
            raise OperatorTookOver(self._takeover_mode or "?")

    async def _set_mode(self, mode: str) -> None:
        self._check_takeover()
        if not self.knobs.link_up:
            raise LinkLostError("double: link down")
        self.mode_requests.append((self._now(), mode))
        if mode in self.knobs.refuse_modes:
            raise VehicleRejected.mavlink(176, 4, f"double refuses {mode}")
        await asyncio.sleep(0.02)
        self.mode = mode
        # Shown before returning, as the interface promises (a backend waits for the heartbeat
        # that shows the mode): the caller reads it from telemetry next.
        self._hub.update(mode=mode)

    async def arm(self, ready_timeout_s: float = 20.0) -> None:
        self._refuse_after_hand_over("arming")
        self.arm_requests.append(self._now())
        await asyncio.sleep(self.knobs.arm_delay_s)  # the ACK's round trip
        self.armed = True

    async def disarm(self, timeout_s: float = 5.0) -> None:
        self._check_takeover()
        self.disarm_requests.append(self._now())
        if self.down < -0.05:
            raise VehicleRejected.mavlink(400, 4, "double: not landed")
        self.armed = False
        self._hub.update(armed=False)

    async def takeoff(self, altitude_m: float) -> None:
        self._refuse_after_hand_over("take-off")
        self.takeoff_alt = altitude_m
        await asyncio.sleep(self.knobs.takeoff_param_s)
        self._refuse_after_hand_over("take-off")  # as the MAVLink backend, after its PARAM_SET
        await self._set_mode("TAKEOFF")
        deadline = time.monotonic() + 3.0
        while self.mode == "TAKEOFF" or -self.down < altitude_m - 0.1:
            self._check_takeover()
            if self.hand_over_reason is not None:
                raise SafetyTrip(f"take-off ended: {self.hand_over_reason}")
            if time.monotonic() > deadline:
                raise TimeoutError("double: take-off never completed")
            await asyncio.sleep(0.02)

    async def start_velocity_control(self) -> None:
        self._refuse_after_hand_over("the companion's mode")
        await self._set_mode(COMPANION_MODE)

    async def send_velocity(self, command: VelocityCommand) -> None:
        self._check_takeover()
        now = self._now()
        self.setpoints.append((now, command))
        if self.knobs.drop_setpoints or not self.knobs.link_up:
            return
        self._last_setpoint_s = now
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        vn = c * command.forward_m_s - s * command.right_m_s
        ve = s * command.forward_m_s + c * command.right_m_s
        self.target_velocity = (vn, ve, command.down_m_s, command.yaw_rate_rad_s)

    async def hover(self) -> None:
        await self.send_velocity(VelocityCommand.hover(time.monotonic()))

    async def land(self) -> None:
        await self.enter_safe_mode(SafeMode.LAND)
        await self.wait_landed(60)

    async def enter_safe_mode(self, mode: SafeMode) -> None:
        await self._set_mode(_MODE_OF[mode])

    def send_safe_mode_blind(self, mode: SafeMode) -> None:
        self.blind.append((self._now(), mode))

    async def wait_landed(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self.armed:
            self._check_takeover()
            if time.monotonic() > deadline:
                raise TimeoutError("double: not landed")
            await asyncio.sleep(0.02)

    async def hand_back(self) -> None:
        return None

    def send_statustext(self, severity: str, text: str) -> None:
        self.statustexts.append((severity, text))

    def set_health(self, health: CompanionHealth) -> None:
        self.health = health

    @property
    def in_companion_mode(self) -> bool:
        return self.mode == COMPANION_MODE

    @property
    def counters(self) -> VehicleCounters:
        return VehicleCounters(setpoints_sent=len(self.setpoints))

    # --- for assertions ------------------------------------------------------------------------

    def setpoints_after(self, time_s: float) -> list[VelocityCommand]:
        return [c for t, c in self.setpoints if t > time_s]
