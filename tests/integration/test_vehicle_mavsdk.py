"""What only the MAVSDK backend has to defend against: MAVSDK resends the last offboard setpoint
by itself, so a hung event loop would keep the vehicle flying its last velocity. The backend's
watchdog thread hovers, then ends offboard (PX4 holds), as PX4 does when setpoints stop."""

from __future__ import annotations

import asyncio
import time

import pytest

from companion.streamer import SetpointStreamer
from companion.types import VelocityCommand
from tests.support.emulator import EmulatorProcess, free_udp_port

pytest.importorskip("mavsdk")
from companion.vehicle.mavsdk_vehicle import MavsdkVehicle

pytestmark = pytest.mark.sitl


def test_a_hung_event_loop_ends_in_hold_not_in_the_last_velocity():
    port = free_udp_port()
    args = ["--vehicle", "px4", "--link", f"udp:0:127.0.0.1:{port}@onboard", "--no-gcs"]

    async def mission() -> tuple[float, str, int, int]:
        async with MavsdkVehicle(f"udpin://127.0.0.1:{port}") as vehicle:
            await vehicle.wait_ready(20)
            await vehicle.arm()
            await vehicle.takeoff(1.5)
            async with SetpointStreamer(vehicle, rate_hz=20) as streamer:
                await vehicle.start_velocity_control()
                for _ in range(20):
                    streamer.set(VelocityCommand(1.0, 0.0, 0.0, 0.0, time.monotonic()))
                    await asyncio.sleep(0.1)
                assert vehicle.telemetry.velocity_ned.horizontal_speed_m_s > 0.8
                time.sleep(3.0)  # noqa: ASYNC251 -- the point: the event loop hangs
                await asyncio.sleep(0.5)  # what MAVSDK's threads saw meanwhile arrives
                speed = vehicle.telemetry.velocity_ned.horizontal_speed_m_s
                return (
                    speed,
                    vehicle.telemetry.mode,
                    vehicle.watchdog_hovers,
                    vehicle.watchdog_hand_backs,
                )

    with EmulatorProcess([*args, "--ready-delay", "0.5"]):
        speed, mode, hovers, hand_backs = asyncio.run(asyncio.wait_for(mission(), 90))
    assert hovers == 1 and hand_backs == 1
    assert mode == "AUTO.LOITER" and speed < 0.2
