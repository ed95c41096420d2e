"""MavlinkVehicle against a minimal scripted autopilot built on pymavlink, over real UDP.

The peer is deliberately tiny (not the SITL emulator): it heartbeats as PX4 or ArduCopter,
ACKs (or denies, or ignores) commands, echoes PARAM_SET, climbs/descends on takeoff/land,
streams LOCAL_POSITION_NED / ATTITUDE / EXTENDED_SYS_STATE, and records what the companion sent.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import math
import threading
import time
from collections.abc import Callable, Coroutine, Iterator
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import (
    ConfigError,
    LinkLostError,
    OperatorTookOver,
    SafetyTrip,
    VehicleRejected,
)
from companion.streamer import SetpointStreamer
from companion.types import VelocityCommand
from companion.vehicle import mavlink_codec as codec
from companion.vehicle.base import CommandTimeout, ModeChange, SafeMode
from companion.vehicle.mavlink import MavlinkVehicle

pytestmark = pytest.mark.network

PEER_SYSID = 42


def run_async(fn: Callable[..., Coroutine[Any, Any, None]]) -> Callable[..., None]:
    """No pytest-asyncio here: each test runs its coroutine in a fresh event loop."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> None:
        asyncio.run(asyncio.wait_for(fn(*args, **kwargs), 60))

    return wrapper


class ScriptedAutopilot:
    """A pymavlink socket that behaves just enough like PX4 / ArduCopter."""

    def __init__(self, flavour: str, *, transport: str = "udp") -> None:
        self.flavour = flavour
        self.transport = transport
        self.conn = mavutil.mavlink_connection(
            f"{transport}in:127.0.0.1:0", source_system=PEER_SYSID, source_component=1
        )
        self.conn.mav = mavlink2.MAVLink(self.conn, srcSystem=PEER_SYSID, srcComponent=1)
        self.conn.mav.robust_parsing = True
        self.conn.first_byte = False
        sock = self.conn.port if transport == "udp" else self.conn.listen
        self.port: int = sock.getsockname()[1]
        px4 = flavour == "px4"
        self.autopilot = 12 if px4 else 3
        self.custom_mode = codec.PX4_LOITER.custom_mode if px4 else codec.ARDUCOPTER_MODES["LOITER"]
        self.armed = False
        self.down_m = 0.0
        self.target_down_m = 0.0
        self.pitch_rad = 0.0
        # Read at connect (PARAM_REQUEST_READ): the take-off radius and the motion limits.
        self.params: dict[str, float] = (
            {"NAV_MC_ALT_RAD": 0.8, "MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0,
             "MPC_Z_VEL_MAX_DN": 1.5, "MPC_ACC_HOR": 3.0}
            if px4
            else {"WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
                  "WPNAV_ACCEL": 250.0}
        )  # fmt: skip
        self.deny: set[int] = set()
        self.ignore: dict[int, int] = {}  # command -> how many to leave unanswered
        self.send_heartbeats = True
        self.commands: list[tuple[int, int, tuple[float, ...]]] = []
        self.setpoints: list[tuple[float, Any]] = []
        self.companion_heartbeats: list[Any] = []
        self.intervals: dict[int, float] = {}  # SET_MESSAGE_INTERVAL requests: id -> us
        self.double_mode_acks = False
        self.climb_m_s = 2.0
        # PX4 ends AUTO.TAKEOFF within NAV_MC_ALT_RAD of the target, then AUTO.LOITER climbs on
        # at `loiter_climb_m_s` (0: stays where it is, its own idea of the altitude reached).
        self.takeoff_acceptance_m = 0.01
        self.loiter_climb_m_s: float | None = None
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> ScriptedAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()

    @property
    def url(self) -> str:
        if self.transport == "tcp":
            return f"tcp:127.0.0.1:{self.port}"  # ArduCopter SITL style
        return f"udpout:127.0.0.1:{self.port}"

    def commands_of(self, command: int) -> list[tuple[int, int, tuple[float, ...]]]:
        with self.lock:
            return [c for c in self.commands if c[0] == command]

    def write_raw(self, data: bytes) -> None:
        self.conn.write(data)

    def set_mode_as_gcs(self, custom_mode: int) -> None:
        self.custom_mode = custom_mode

    # --- peer loop --------------------------------------------------------------------------

    def _run(self) -> None:
        next_hb = next_tel = 0.0
        last = time.monotonic()
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            now = time.monotonic()
            if msg is not None:
                self._handle(msg, now)
            dt, last = now - last, now
            step = self.climb_m_s * dt
            self.down_m += max(-step, min(step, self.target_down_m - self.down_m))
            self._auto_transitions()
            if now >= next_hb and self.send_heartbeats:
                next_hb = now + 0.2
                base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                if self.armed:
                    base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
                self.conn.mav.heartbeat_send(2, self.autopilot, base, self.custom_mode, 4)
            if now >= next_tel:
                next_tel = now + 0.05
                boot_ms = int(now * 1000) & 0xFFFFFFFF
                self.conn.mav.local_position_ned_send(boot_ms, 1.0, 2.0, self.down_m, 0, 0, 0)
                self.conn.mav.attitude_send(boot_ms, 0.0, self.pitch_rad, 0.5, 0, 0, 0)
                in_air = self.down_m < -0.05 or self.target_down_m < -0.05
                self.conn.mav.extended_sys_state_send(0, 2 if in_air else 1)

    def _auto_transitions(self) -> None:
        px4 = self.flavour == "px4"
        landing = codec.PX4_LAND.custom_mode if px4 else codec.ARDUCOPTER_MODES["LAND"]
        if self.custom_mode == landing:
            self.target_down_m = 0.0
            if self.down_m > -0.01 and self.armed:
                self.armed = False  # both autopilots disarm after landing
        if px4 and self.custom_mode == codec.PX4_TAKEOFF.custom_mode:
            if abs(self.down_m - self.target_down_m) < self.takeoff_acceptance_m:
                self.custom_mode = codec.PX4_LOITER.custom_mode
                if self.loiter_climb_m_s == 0.0:
                    self.target_down_m = self.down_m
                elif self.loiter_climb_m_s is not None:
                    self.climb_m_s = self.loiter_climb_m_s

    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            with self.lock:
                self.companion_heartbeats.append(msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            with self.lock:
                self.setpoints.append((now, msg))
        elif kind == "PARAM_REQUEST_READ":
            if msg.param_id in self.params:
                self.conn.mav.param_value_send(
                    msg.param_id.encode(), self.params[msg.param_id], 9, len(self.params), 0
                )
        elif kind == "PARAM_SET":
            self.params[msg.param_id] = msg.param_value
            self.conn.mav.param_value_send(
                msg.param_id.encode(), msg.param_value, msg.param_type, 1, 0
            )
        elif kind == "COMMAND_LONG":
            params = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.param5,
                msg.param6,
                msg.param7,
            )
            with self.lock:
                self.commands.append((msg.command, msg.confirmation, params))
            if self.ignore.get(msg.command, 0) > 0:
                self.ignore[msg.command] -= 1
                return
            result = self._execute(msg.command, params, now)
            if msg.command == 176 and self.double_mode_acks:
                # PX4 SIH answers DO_SET_MODE twice, a rejection and an acceptance.
                self.conn.mav.command_ack_send(
                    msg.command, mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
                )
            self.conn.mav.command_ack_send(msg.command, result)

    def _execute(self, command: int, p: tuple[float, ...], now: float) -> int:
        if command in self.deny:
            return mavlink2.MAV_RESULT_DENIED
        if command == 400:
            self.armed = p[0] == 1.0
        elif command == 176:
            if self.flavour == "px4":
                mode = codec.px4_encode_custom_mode(int(p[1]), int(p[2]))
                if mode == codec.PX4_OFFBOARD.custom_mode and not self._streaming(now):
                    return mavlink2.MAV_RESULT_DENIED  # PX4: no OFFBOARD without a stream
            else:
                mode = int(p[1])
            self.custom_mode = mode
        elif command == 22:
            if not self.armed:
                return mavlink2.MAV_RESULT_DENIED
            if self.flavour == "px4":
                altitude = self.params.get("MIS_TAKEOFF_ALT", 2.5) if math.isnan(p[6]) else p[6]
                self.custom_mode = codec.PX4_TAKEOFF.custom_mode
            else:
                if self.custom_mode != codec.ARDUCOPTER_MODES["GUIDED"]:
                    return mavlink2.MAV_RESULT_DENIED
                altitude = p[6]
            self.target_down_m = -altitude
        elif command == 21:
            self.custom_mode = codec.PX4_LAND.custom_mode
        elif command == 511:  # SET_MESSAGE_INTERVAL: accepted (the peer streams all anyway)
            self.intervals[int(p[0])] = p[1]
        else:
            return mavlink2.MAV_RESULT_UNSUPPORTED
        return mavlink2.MAV_RESULT_ACCEPTED

    def _streaming(self, now: float) -> bool:
        with self.lock:
            recent = [t for t, _ in self.setpoints if now - t < 1.0]
        return len(recent) >= 8 and now - recent[-1] < 0.2


@pytest.fixture
def px4_peer() -> Iterator[ScriptedAutopilot]:
    with ScriptedAutopilot("px4") as peer:
        yield peer


@pytest.fixture
def apm_peer() -> Iterator[ScriptedAutopilot]:
    with ScriptedAutopilot("ardupilot") as peer:
        yield peer


def make_vehicle(peer: ScriptedAutopilot, flavour: str, **kwargs: Any) -> MavlinkVehicle:
    options: dict[str, Any] = {
        "heartbeat_period_s": 0.2,
        "link_timeout_s": 2.0,
        "command_timeout_s": 0.3,
        "prestream_s": 0.6,
        "autopilot_system_id": PEER_SYSID,
    }
    options.update(kwargs)
    return MavlinkVehicle(peer.url, flavour, **options)


async def eventually(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.02)


@run_async
async def test_connect_identifies_px4_and_heartbeats_as_onboard_computer(
    px4_peer: ScriptedAutopilot,
) -> None:
    async with make_vehicle(px4_peer, "px4") as vehicle:
        assert vehicle.is_connected and vehicle.target == (PEER_SYSID, 1)
        # LOCAL_POSITION_NED and ATTITUDE arrive as separate datagrams: wait for both.
        telemetry = await vehicle.wait_until(
            lambda t: t.position_ned is not None and t.attitude is not None, 5.0
        )
        assert telemetry.mode == "AUTO.LOITER" and telemetry.custom_mode == 50593792
        assert telemetry.position_ned.north_m == 1.0 and telemetry.attitude is not None
        assert not vehicle.in_companion_mode
        await eventually(lambda: len(px4_peer.companion_heartbeats) >= 3)
        hb = px4_peer.companion_heartbeats[-1]
        assert (hb.type, hb.autopilot) == (18, 8)
        assert hb.get_srcComponent() == 191
        assert hb.get_srcSystem() == PEER_SYSID  # adopted the vehicle's system id
        assert vehicle.counters.messages_received > 0
    assert not vehicle.is_connected


@run_async
async def test_flavour_mismatch_is_a_config_error(apm_peer: ScriptedAutopilot) -> None:
    with pytest.raises(ConfigError, match=r"ArduPilot.*'ardupilot'"):
        async with make_vehicle(apm_peer, "px4"):
            pass


@run_async
async def test_connect_times_out_without_an_autopilot(px4_peer: ScriptedAutopilot) -> None:
    px4_peer.send_heartbeats = False
    with pytest.raises(LinkLostError, match="no px4 autopilot heartbeat"):
        await make_vehicle(px4_peer, "px4").connect(timeout_s=1.0)


@run_async
async def test_command_is_resent_with_confirmation_until_acked(
    px4_peer: ScriptedAutopilot,
) -> None:
    px4_peer.ignore[400] = 2
    async with make_vehicle(px4_peer, "px4") as vehicle:
        before = vehicle.counters  # connect()'s stream requests are commands too
        await vehicle.arm()
        assert vehicle.telemetry.armed
        arms = px4_peer.commands_of(400)
        assert [confirmation for _, confirmation, _ in arms] == [0, 1, 2]
        assert arms[-1][2][0] == 1.0
        counters = vehicle.counters
        assert counters.commands_sent - before.commands_sent == 3
        assert counters.commands_acked - before.commands_acked == 1


@run_async
async def test_denied_command_raises_vehicle_rejected(px4_peer: ScriptedAutopilot) -> None:
    px4_peer.deny.add(400)
    async with make_vehicle(px4_peer, "px4") as vehicle:
        with pytest.raises(VehicleRejected) as info:
            await vehicle.arm()
        assert (info.value.command, info.value.result) == (400, mavlink2.MAV_RESULT_DENIED)
        assert vehicle.counters.commands_rejected == 1
        assert len(px4_peer.commands_of(400)) == 1  # a rejection is final, not retried


@run_async
async def test_unanswered_command_raises_command_timeout(px4_peer: ScriptedAutopilot) -> None:
    px4_peer.ignore[400] = 100
    async with make_vehicle(px4_peer, "px4", command_attempts=3) as vehicle:
        with pytest.raises(CommandTimeout) as info:
            await vehicle.arm()
        assert info.value.attempts == 3 and vehicle.counters.command_timeouts == 1


@pytest.mark.parametrize(("flavour", "frame"), [("px4", 8), ("ardupilot", 9)])
@run_async
async def test_velocity_message_frame_mask_and_fields(flavour: str, frame: int) -> None:
    with ScriptedAutopilot(flavour) as peer:
        async with make_vehicle(peer, flavour) as vehicle:
            await vehicle.wait_until(lambda t: t.attitude is not None, 5.0)
            await vehicle.send_velocity(VelocityCommand(1.25, -0.5, 0.25, 0.2, time_s=0.0))
            await eventually(lambda: len(peer.setpoints) >= 1)
            msg = peer.setpoints[0][1]
            assert (msg.target_system, msg.target_component) == (PEER_SYSID, 1)
            assert (msg.coordinate_frame, msg.type_mask) == (frame, 1479)
            assert (msg.vx, msg.vy, msg.vz) == pytest.approx((1.25, -0.5, 0.25))
            assert msg.yaw_rate == pytest.approx(0.2)
            assert (msg.x, msg.y, msg.z, msg.afx, msg.afy, msg.afz, msg.yaw) == (0,) * 7

            # Tilted nose-down: both autopilots rotate body velocities by yaw only (PX4
            # BODY_NED included), so the command goes out as it is, with no vertical part.
            peer.pitch_rad = -0.2
            await vehicle.wait_until(
                lambda t: t.attitude is not None and t.attitude.pitch_rad < -0.1, 5.0
            )
            await vehicle.send_velocity(VelocityCommand(1.0, 0.0, 0.0, 0.0, time_s=0.0))
            await eventually(lambda: len(peer.setpoints) >= 2)
            tilted = peer.setpoints[1][1]
            assert (tilted.vx, tilted.vy, tilted.vz) == (1.0, 0.0, 0.0)
            assert vehicle.counters.setpoints_sent == 2


@run_async
async def test_garbage_bytes_are_counted_and_dropped(px4_peer: ScriptedAutopilot) -> None:
    async with make_vehicle(px4_peer, "px4") as vehicle:
        await vehicle.wait_until(lambda t: t.position_ned is not None, 5.0)
        px4_peer.write_raw(b"\x00garbage\xff" * 20)
        good = px4_peer.conn.mav.heartbeat_encode(2, 12, 0, 0, 4).pack(px4_peer.conn.mav)
        corrupted = bytearray(good)
        corrupted[-1] ^= 0xFF  # bad CRC
        px4_peer.write_raw(bytes(corrupted))
        px4_peer.write_raw(b"\xfd\x09\x00\x00")  # truncated v2 header
        await eventually(lambda: vehicle.counters.bad_packets >= 2)
        received = vehicle.counters.messages_received
        await eventually(lambda: vehicle.counters.messages_received > received + 5)
        assert vehicle.is_connected


@run_async
async def test_link_loss_is_detected_and_recovered(px4_peer: ScriptedAutopilot) -> None:
    async with make_vehicle(px4_peer, "px4", link_timeout_s=1.0) as vehicle:
        waiter = asyncio.ensure_future(vehicle.wait_until(lambda t: False, 30.0))
        await asyncio.sleep(0.2)
        px4_peer.send_heartbeats = False
        with pytest.raises(LinkLostError):
            await asyncio.wait_for(waiter, 5.0)
        assert not vehicle.is_connected and vehicle.counters.link_losses == 1
        with pytest.raises(LinkLostError):
            await vehicle.wait_until(lambda t: True, 1.0)
        px4_peer.send_heartbeats = True
        await eventually(lambda: vehicle.is_connected)


@run_async
async def test_px4_flight_and_gcs_takeover(px4_peer: ScriptedAutopilot) -> None:
    async with make_vehicle(px4_peer, "px4") as vehicle:
        changes: list[ModeChange] = []
        vehicle.on_mode_change(changes.append)
        await vehicle.arm()
        await vehicle.takeoff(1.5)
        assert vehicle.telemetry.position_ned.down_m <= -1.2
        assert px4_peer.params["MIS_TAKEOFF_ALT"] == pytest.approx(1.5)
        takeoff = px4_peer.commands_of(22)[-1]
        assert math.isnan(takeoff[2][6])  # altitude comes from MIS_TAKEOFF_ALT

        async with SetpointStreamer(vehicle, rate_hz=20.0) as streamer:
            await vehicle.start_velocity_control()  # pre-streams, then OFFBOARD
            assert vehicle.in_companion_mode and vehicle.telemetry.mode == "OFFBOARD"
            mode_cmd = px4_peer.commands_of(176)[-1]
            assert mode_cmd[2][:3] == (1.0, 6.0, 0.0)
            streamer.set(VelocityCommand(0.5, 0.0, 0.0, 0.0, time_s=time.monotonic()))
            await asyncio.sleep(0.3)
            assert not vehicle.operator_took_over.is_set()

            px4_peer.set_mode_as_gcs(codec.PX4_POSCTL.custom_mode)  # the pilot takes over
            await asyncio.wait_for(vehicle.operator_took_over.wait(), 5.0)
            await asyncio.wait_for(streamer.stopped.wait(), 2.0)
            assert vehicle.takeover_mode == "POSCTL" and not vehicle.in_companion_mode
            with pytest.raises(OperatorTookOver):
                await vehicle.send_velocity(VelocityCommand.hover(time.monotonic()))
            sent = len(px4_peer.setpoints)
            mode_commands = len(px4_peer.commands_of(176))
            await vehicle.hand_back()  # no-op: the operator owns it
            await asyncio.sleep(0.4)
            assert len(px4_peer.setpoints) == sent
            assert len(px4_peer.commands_of(176)) == mode_commands  # never took control back
            assert px4_peer.custom_mode == codec.PX4_POSCTL.custom_mode
        assert [c.new_mode for c in changes if not c.by_companion] == ["POSCTL"]


@run_async
async def test_px4_takeoff_ended_short_by_px4_is_not_a_takeover(
    px4_peer: ScriptedAutopilot,
) -> None:
    # Seen on PX4 SIH: AUTO.TAKEOFF ends 0.8 m short (NAV_MC_ALT_RAD), AUTO.LOITER climbs on.
    px4_peer.takeoff_acceptance_m, px4_peer.loiter_climb_m_s = 0.8, 0.3
    async with make_vehicle(px4_peer, "px4") as vehicle:
        await vehicle.arm()
        await vehicle.takeoff(1.5)
        assert vehicle.telemetry.position_ned.down_m <= -1.2
        assert not vehicle.operator_took_over.is_set()


@run_async
async def test_px4_takeoff_settling_within_its_altitude_radius_is_done(
    px4_peer: ScriptedAutopilot,
) -> None:
    # PX4's home and the arm point can disagree by tenths of a metre: its own "there" is lower.
    # Within NAV_MC_ALT_RAD (read at connect) of the altitude, AUTO.LOITER is PX4's own end.
    px4_peer.takeoff_acceptance_m, px4_peer.loiter_climb_m_s = 0.4, 0.0
    async with make_vehicle(px4_peer, "px4") as vehicle:
        await vehicle.arm()
        await vehicle.takeoff(1.0)
        assert -0.7 < vehicle.telemetry.position_ned.down_m <= -0.5
        assert not vehicle.operator_took_over.is_set()


@run_async
async def test_px4_hold_low_in_the_takeoff_unseen_as_a_mode_change_is_a_takeover(
    px4_peer: ScriptedAutopilot,
) -> None:
    # A pilot's Hold between two heartbeats, low in the climb: AUTO.LOITER, no height gained.
    px4_peer.climb_m_s = 0.5
    async with make_vehicle(px4_peer, "px4") as vehicle:
        await vehicle.arm()
        takeoff = asyncio.create_task(vehicle.takeoff(1.5))
        await eventually(lambda: vehicle.telemetry.position_ned.down_m <= -0.3)
        px4_peer.target_down_m = px4_peer.down_m
        px4_peer.set_mode_as_gcs(codec.PX4_LOITER.custom_mode)
        with pytest.raises(OperatorTookOver):
            await asyncio.wait_for(takeoff, 10.0)
        assert vehicle.operator_took_over.is_set() and vehicle.takeover_mode == "AUTO.LOITER"
        assert not px4_peer.commands_of(176)  # never asked for OFFBOARD over the pilot's Hold


@run_async
async def test_px4_reads_its_take_off_radius_and_limits_at_connect(
    px4_peer: ScriptedAutopilot,
) -> None:
    px4_peer.params.update(NAV_MC_ALT_RAD=0.5, MPC_XY_VEL_MAX=7.0, MPC_ACC_HOR=2.5)
    async with make_vehicle(px4_peer, "px4") as vehicle:
        assert vehicle.takeoff_alt_rad_m == pytest.approx(0.5)
        limits = vehicle.autopilot_limits
        assert limits.horizontal_speed_m_s == pytest.approx(7.0)
        assert limits.horizontal_accel_m_s2 == pytest.approx(2.5)
        assert limits.up_speed_m_s == pytest.approx(3.0)
        assert "MPC_ACC_HOR" in limits.source


@run_async
async def test_px4_pilot_hold_mid_climb_is_a_takeover_not_pxs_own_end(
    px4_peer: ScriptedAutopilot,
) -> None:
    """Issue 30 finding 3: an RC Hold at 3.0 m of a 5 m take-off (no ACK, only the heartbeat
    shows it). PX4 ends a take-off itself only within NAV_MC_ALT_RAD (0.8 m) of 5 m: this is
    the pilot's, and the companion never takes OFFBOARD from it."""
    px4_peer.climb_m_s = 2.0
    async with make_vehicle(px4_peer, "px4") as vehicle:
        await vehicle.arm()
        takeoff = asyncio.create_task(vehicle.takeoff(5.0))
        await eventually(lambda: vehicle.telemetry.position_ned.down_m <= -3.0)
        px4_peer.target_down_m = px4_peer.down_m  # hovers where the pilot switched
        px4_peer.set_mode_as_gcs(codec.PX4_LOITER.custom_mode)
        with pytest.raises(OperatorTookOver):
            await asyncio.wait_for(takeoff, 10.0)
        assert vehicle.operator_took_over.is_set()
        with pytest.raises(OperatorTookOver):
            await vehicle.start_velocity_control()
        assert not px4_peer.commands_of(176)


@run_async
async def test_px4_the_companions_own_land_during_the_climb_is_no_takeover(
    px4_peer: ScriptedAutopilot,
) -> None:
    """Issue 30 finding 3: the supervisor's LAND during a climb ends the take-off with
    SafetyTrip, never as a take-over (which would report operator_took_over)."""
    px4_peer.climb_m_s = 1.0
    async with make_vehicle(px4_peer, "px4") as vehicle:
        await vehicle.arm()
        takeoff = asyncio.create_task(vehicle.takeoff(5.0))
        await eventually(lambda: vehicle.telemetry.position_ned.down_m <= -1.5)
        vehicle.latch_hand_over("operator_land: land from the GCS")
        await vehicle.enter_safe_mode(SafeMode.LAND)
        with pytest.raises(SafetyTrip):
            await asyncio.wait_for(takeoff, 10.0)
        assert not vehicle.operator_took_over.is_set()
        with pytest.raises(SafetyTrip):
            await vehicle.start_velocity_control()
        await vehicle.wait_landed(20.0)
        assert not vehicle.telemetry.armed


@run_async
async def test_px4_hand_back_loiters_then_lands(px4_peer: ScriptedAutopilot) -> None:
    async with make_vehicle(px4_peer, "px4") as vehicle:
        await vehicle.arm()
        await vehicle.takeoff(1.0)
        async with SetpointStreamer(vehicle, rate_hz=20.0):
            await vehicle.start_velocity_control()
            await asyncio.sleep(0.2)
        await vehicle.hand_back()
        assert vehicle.telemetry.mode == "AUTO.LOITER"
        assert px4_peer.commands_of(176)[-1][2][:3] == (1.0, 4.0, 3.0)
        await vehicle.land()
        assert not vehicle.telemetry.in_air and not vehicle.telemetry.armed
        assert px4_peer.commands_of(21)
        assert not vehicle.operator_took_over.is_set()  # our own mode changes are not takeovers


@run_async
async def test_ardupilot_guided_flight(apm_peer: ScriptedAutopilot) -> None:
    async with make_vehicle(apm_peer, "ardupilot") as vehicle:
        assert vehicle.telemetry.mode == "LOITER"
        await vehicle.arm()  # GUIDED first, then arm
        assert apm_peer.commands_of(176)[0][2][:2] == (1.0, 4.0)
        assert apm_peer.commands_of(400)
        await vehicle.takeoff(1.2)  # NAV_TAKEOFF with param7 = altitude
        assert apm_peer.commands_of(22)[-1][2][6] == pytest.approx(1.2)
        await vehicle.start_velocity_control()
        assert vehicle.in_companion_mode and vehicle.telemetry.mode == "GUIDED"
        await vehicle.send_velocity(VelocityCommand(0.3, 0.1, 0.0, 0.05, time_s=0.0))
        await eventually(lambda: len(apm_peer.setpoints) >= 1)
        assert apm_peer.setpoints[-1][1].coordinate_frame == 9
        await vehicle.hand_back()
        assert vehicle.telemetry.mode == "BRAKE"  # the default hold: no pilot input needed
        await vehicle.land()
        assert vehicle.telemetry.mode == "LAND" and not vehicle.telemetry.armed
        assert not vehicle.operator_took_over.is_set()


@run_async
async def test_tcp_url_connects_like_arducopter_sitl() -> None:
    with ScriptedAutopilot("ardupilot", transport="tcp") as peer:
        async with make_vehicle(peer, "ardupilot") as vehicle:
            assert vehicle.target == (PEER_SYSID, 1)
            await vehicle.arm()  # ArduCopter: GUIDED first, then arm (its companion sequence)
            assert vehicle.telemetry.armed and vehicle.telemetry.mode == "GUIDED"
            await eventually(lambda: len(peer.companion_heartbeats) >= 1)
            assert peer.companion_heartbeats[-1].get_srcComponent() == 191


@run_async
async def test_subscribers_share_one_reader_and_drop_oldest(px4_peer: ScriptedAutopilot) -> None:
    async with make_vehicle(px4_peer, "px4") as vehicle:
        fast: list[float] = []

        async def consume_fast() -> None:
            async with contextlib.aclosing(vehicle.subscribe(maxsize=4)) as stream:
                async for telemetry in stream:
                    fast.append(telemetry.time_s)
                    if len(fast) >= 30:
                        return

        slow = vehicle.subscribe(maxsize=2)
        first = await anext(slow)  # the current snapshot comes first
        await asyncio.wait_for(consume_fast(), 10.0)
        # The slow consumer sat out ~30 updates; its queue kept only the 2 newest.
        a, b = await anext(slow), await anext(slow)
        assert first.time_s <= a.time_s <= b.time_s
        assert b.time_s >= fast[-1] - 0.5
        assert vehicle._hub.dropped > 0
        assert fast == sorted(fast)
        await slow.aclose()
        assert len(vehicle._hub._queues) == 0


@run_async
async def test_mode_is_confirmed_from_the_heartbeat_when_px4_acks_twice(
    px4_peer: ScriptedAutopilot,
) -> None:
    px4_peer.double_mode_acks = True
    async with make_vehicle(px4_peer, "px4") as vehicle:
        await vehicle.set_mode(codec.PX4_LAND.custom_mode)  # first ACK says rejected
        assert vehicle.telemetry.mode == "AUTO.LAND"
        px4_peer.deny.add(176)  # really refused: the heartbeat never shows it, so it raises
        with pytest.raises(VehicleRejected):
            await vehicle.set_mode(codec.PX4_LOITER.custom_mode)


@run_async
async def test_stream_requests_and_identity_pinning(px4_peer: ScriptedAutopilot) -> None:
    async with make_vehicle(px4_peer, "px4") as vehicle:
        # Every stream the companion reads was asked for (SET_MESSAGE_INTERVAL), accepted.
        assert set(vehicle.telemetry_requests.values()) == {"accepted"}
        assert {32, 30, 245, 1, 147, 242, 230} <= set(px4_peer.intervals)
        # Another system's heartbeat on the same link is counted, never believed.
        before = vehicle.counters.foreign_messages
        other = mavlink2.MAVLink(px4_peer.conn, srcSystem=PEER_SYSID + 1, srcComponent=1)
        for _ in range(3):
            other.heartbeat_send(2, 12, 1 | 128, codec.PX4_POSCTL.custom_mode, 4)
        await eventually(lambda: vehicle.counters.foreign_messages >= before + 3)
        assert vehicle.telemetry.mode == "AUTO.LOITER" and not vehicle.telemetry.armed
