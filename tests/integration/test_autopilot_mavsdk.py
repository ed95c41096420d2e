"""Fidelity check: MAVSDK (a real C++ MAVLink implementation, mavsdk 4.x native binding)
flies the emulated PX4 the way it flies a real PX4 SITL: udpin on the offboard API port."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from tests.support.emulator import EmulatorProcess, free_udp_port

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, OffboardError, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

pytestmark = pytest.mark.sitl


@pytest.fixture
def system() -> Iterator[object]:
    port = free_udp_port()  # MAVSDK binds it (udpin), the emulator sends to it, like 14540
    args = ["--vehicle", "px4", "--link", f"udp:0:127.0.0.1:{port}@onboard", "--no-gcs"]
    with EmulatorProcess([*args, "--ready-delay", "0.5"]):
        sdk = mavsdk.Mavsdk(
            mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.COMPANION_COMPUTER)
        )
        try:
            assert sdk.add_any_connection(f"udpin://127.0.0.1:{port}") == (
                mavsdk.ConnectionResult.SUCCESS
            )
            found = sdk.first_autopilot(15.0)
            assert found is not None, "MAVSDK saw no autopilot"
            yield found
        finally:
            sdk.destroy()


def wait_for(predicate, timeout_s: float, poll_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return False


def test_mavsdk_arms_takes_off_and_flies_offboard(system) -> None:
    assert system.autopilot_type() == mavsdk.Autopilot.PX4
    assert system.is_connected()
    telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)

    action.set_takeoff_altitude(2.0)  # PARAM_SET MIS_TAKEOFF_ALT, echoed PARAM_VALUE
    assert action.get_takeoff_altitude() == pytest.approx(2.0)
    # Offboard start without a setpoint is refused by MAVSDK itself.
    with pytest.raises(OffboardError):
        offboard.start()

    assert wait_for(lambda: telemetry.health().is_home_position_ok, 10)
    action.arm()
    assert wait_for(telemetry.armed, 5)
    action.takeoff()
    assert wait_for(lambda: telemetry.position_velocity_ned().position.down_m < -1.9, 20)
    assert wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 5)
    # EXTENDED_SYS_STATE (landed state) and HEARTBEAT (mode) are separate streams: one may
    # show the end of the take-off a message period before the other (seen in CI under load).
    assert wait_for(lambda: telemetry.landed_state() == LandedState.IN_AIR, 2)

    offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    time.sleep(1.5)  # MAVSDK streams the setpoint at 20 Hz; PX4 wants ~1 s of it
    offboard.start()
    assert wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 5)
    north0 = telemetry.position_velocity_ned().position.north_m
    assert wait_for(lambda: telemetry.position_velocity_ned().position.north_m > north0 + 1.5, 10)
    assert telemetry.position_velocity_ned().velocity.north_m_s == pytest.approx(1.0, abs=0.2)
    offboard.stop()  # back to Hold
    assert wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 5)

    action.land()
    assert wait_for(lambda: not telemetry.armed(), 20)
    assert telemetry.landed_state() == LandedState.ON_GROUND
