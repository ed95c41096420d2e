"""The companion's real MAVLink backend against each emulated autopilot in its own process.

What is particular to each autopilot (its setpoint-loss behaviour, garbage on its links), over
real UDP/TCP sockets; what every backend must do alike is in `test_vehicle_conformance.py`.
The emulators fly the kinematic multirotor (no rendering) so the suite stays fast;
`test_sitl_demo.py` flies the full MuJoCo world with video.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from dataclasses import dataclass

import pytest

from companion.streamer import SetpointStreamer
from companion.types import VelocityCommand
from companion.vehicle.mavlink import MavlinkVehicle
from tests.support.emulator import EmulatorProcess, MavPeer, free_udp_port

pytestmark = pytest.mark.sitl

FLAVOURS = ("px4", "ardupilot")


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Sitl:
    flavour: str
    url: str
    companion_port: int | None  # UDP port the companion listens on (garbage goes there)
    gcs_port: int
    emulator: EmulatorProcess


@contextlib.contextmanager
def sitl(flavour: str, transport: str | None = None):
    """Start an emulator with the companion link (UDP for PX4, TCP or UDP for ArduPilot)."""
    gcs_port = free_udp_port()
    profile = "onboard" if flavour == "px4" else "ardupilot"
    gcs_profile = "normal" if flavour == "px4" else "ardupilot_gcs"  # a GCS that asked
    transport = transport or ("udp" if flavour == "px4" else "tcp")
    if transport == "udp":
        port = free_udp_port()
        link, url, companion_port = (
            f"udp:0:127.0.0.1:{port}@{profile}",
            f"udpin:127.0.0.1:{port}",
            port,
        )
    else:
        port = free_tcp_port()
        link, url, companion_port = f"tcp:{port}@{profile}", f"tcp:127.0.0.1:{port}", None
    gcs_link = f"udp:0:127.0.0.1:{gcs_port}@{gcs_profile}"
    args = ["--vehicle", flavour, "--link", link, "--link", gcs_link, "--ready-delay", "0.3"]
    with EmulatorProcess(args) as emulator:
        yield Sitl(flavour, url, companion_port, gcs_port, emulator)


def run(coro, timeout_s: float = 90.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def airborne(vehicle: MavlinkVehicle, altitude_m: float = 1.5) -> None:
    await vehicle.arm()
    await vehicle.takeoff(altitude_m)


def position(vehicle: MavlinkVehicle):
    p = vehicle.telemetry.position_ned
    assert p is not None
    return p


def speed(vehicle: MavlinkVehicle) -> float:
    v = vehicle.telemetry.velocity_ned
    assert v is not None
    return v.horizontal_speed_m_s


def test_px4_setpoint_loss_triggers_px4_failsafe_after_about_one_second():
    async def mission(env: Sitl) -> tuple[float, str]:
        async with MavlinkVehicle(env.url, "px4") as vehicle:
            await airborne(vehicle)
            async with SetpointStreamer(vehicle, rate_hz=20) as streamer:
                await vehicle.start_velocity_control()
                streamer.set(VelocityCommand(1.0, 0.0, 0.0, 0.0, time.monotonic()))
                for _ in range(30):  # keep it fresh for 3 s so we fly at 1 m/s
                    streamer.set(VelocityCommand(1.0, 0.0, 0.0, 0.0, time.monotonic()))
                    await asyncio.sleep(0.1)
                assert speed(vehicle) > 0.8
            stopped = time.monotonic()  # the streamer is gone: no more setpoints
            await vehicle.wait_until(lambda t: t.mode != "OFFBOARD", timeout_s=5)
            failsafe_after = time.monotonic() - stopped
            assert vehicle.operator_took_over.is_set()  # a mode change we did not ask for
            await vehicle.wait_until(lambda t: t.velocity_ned.horizontal_speed_m_s < 0.1, 5)
            return failsafe_after, vehicle.telemetry.mode

    with sitl("px4") as env:
        failsafe_after, mode = run(mission(env))
    assert 0.8 <= failsafe_after <= 2.5  # COM_OF_LOSS_T = 1 s, plus heartbeat/telemetry latency
    # Hold first, then (no RC) COM_OBL_RC_ACT's Return half a second later, as PX4 SIH does.
    assert mode in ("AUTO.LOITER", "AUTO.RTL")


def test_ardupilot_setpoint_loss_holds_velocity_for_guid_timeout_then_stops():
    async def mission(env: Sitl) -> tuple[float, float, str]:
        async with MavlinkVehicle(env.url, "ardupilot") as vehicle:
            await airborne(vehicle)
            async with SetpointStreamer(vehicle, rate_hz=20) as streamer:
                await vehicle.start_velocity_control()
                for _ in range(30):
                    streamer.set(VelocityCommand(1.0, 0.0, 0.0, 0.0, time.monotonic()))
                    await asyncio.sleep(0.1)
            stopped = time.monotonic()
            still_moving_until = stopped
            while time.monotonic() - stopped < 6.0:
                if speed(vehicle) > 0.8:
                    still_moving_until = time.monotonic()
                if speed(vehicle) < 0.1:
                    break
                await asyncio.sleep(0.05)
            return still_moving_until - stopped, time.monotonic() - stopped, vehicle.telemetry.mode

    with sitl("ardupilot") as env:
        held_s, stopped_s, mode = run(mission(env))
    assert 2.5 <= held_s <= 3.6  # GUID_TIMEOUT 3 s: the last command is held
    assert stopped_s <= 5.0  # then it decelerates to a stop
    assert mode == "GUIDED"  # no mode change: ArduPilot just stops


def corrupted_frames() -> list[bytes]:
    """Garbage, a MAVLink 2 frame with a broken CRC, a truncated frame, an unknown message id."""
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=7, srcComponent=7)
    good = common.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    unknown = bytearray(good)
    unknown[7:10] = (0xEE, 0xEE, 0x00)  # msgid 61166: not in the dialect
    return [b"\x00garbage\xff" * 20, bad_crc, good[: len(good) // 2], bytes(unknown), b"\xfd" * 3]


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_garbage_to_either_side_is_dropped_and_counted(flavour):
    frames = corrupted_frames()

    async def mission(env: Sitl, autopilot_port: int) -> tuple[int, int]:
        async with MavlinkVehicle(env.url, flavour) as vehicle:
            await airborne(vehicle, 1.0)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
                for _ in range(5):
                    for frame in frames:
                        attacker.sendto(frame, ("127.0.0.1", env.companion_port))  # companion
                        attacker.sendto(frame, ("127.0.0.1", autopilot_port))  # autopilot
                    await asyncio.sleep(0.05)
            await asyncio.sleep(1.5)  # the autopilot reports its counters at 1 Hz
            # Both sides keep working: the vehicle still answers and flies.
            before = vehicle.telemetry.time_s
            await vehicle.wait_until(lambda t: t.time_s > before, timeout_s=2)
            await vehicle.land()
            return vehicle.counters.foreign_datagrams, vehicle.counters.messages_received

    with sitl(flavour, transport="udp") as env:
        autopilot_port = env.emulator.port(0)
        with MavPeer(f"udpin:127.0.0.1:{env.gcs_port}") as gcs:
            companion_foreign, received = run(mission(env, autopilot_port))
            counter = gcs.recv(
                "NAMED_VALUE_INT", 5, cond=lambda m: m.name == "BAD_ALL" and m.value > 0
            )
        stats = env.emulator.stop()
    # The companion drops (and counts) every datagram not from the autopilot's address before
    # parsing it; the autopilot parses what it gets and counts the bad ones.
    assert companion_foreign == 5 * len(frames) and received > 100
    assert counter is not None and counter.value >= 5
    assert stats is not None and env.emulator.proc is None  # exited cleanly, printed its stats
