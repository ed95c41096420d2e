"""Emulated ArduCopter as a separate process: TCP like SITL's SERIAL0, raw pymavlink peer."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest

from tests.support.emulator import MAV_MSG as M
from tests.support.emulator import EmulatorProcess, MavPeer

pytestmark = pytest.mark.sitl

STABILIZE, GUIDED, LOITER, LAND, BRAKE = 0, 4, 5, 9, 17


@pytest.fixture
def ardupilot() -> Iterator[EmulatorProcess]:
    args = ["--vehicle", "ardupilot", "--link", "tcp:0@ardupilot", "--ready-delay", "1.0"]
    with EmulatorProcess(args) as emu:
        yield emu


@pytest.fixture
def companion(ardupilot: EmulatorProcess) -> Iterator[MavPeer]:
    with MavPeer(f"tcp:127.0.0.1:{ardupilot.port(0)}") as peer:
        assert peer.wait_heartbeat(10) is not None
        peer.request_streams(10)
        yield peer


def test_serial0_streams_nothing_but_heartbeat_and_status_until_asked(
    ardupilot: EmulatorProcess,
) -> None:
    # Real ArduCopter SITL: MAVn stream rates are 0; a companion must ask (issue 22, point 8).
    with MavPeer(f"tcp:127.0.0.1:{ardupilot.port(0)}") as peer:
        assert peer.wait_heartbeat(10) is not None
        peer.latest.clear()
        peer.pump(2.5)
        assert {"HEARTBEAT", "SYS_STATUS"} <= set(peer.latest)
        assert set(peer.latest) <= {"HEARTBEAT", "SYS_STATUS", "STATUSTEXT"}
        interval_us = 1e5  # 10 Hz
        assert peer.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, interval_us) == 0
        assert peer.recv("LOCAL_POSITION_NED", 3) is not None


def set_mode(peer: MavPeer, mode: int) -> int | None:
    return peer.command(M.MAV_CMD_DO_SET_MODE, 1, mode)


def until_accepted(peer: MavPeer, command: int, *params: float, timeout_s: float = 10.0):
    deadline = time.monotonic() + timeout_s
    result = None
    while time.monotonic() < deadline:
        result = peer.command(command, *params)
        if result == M.MAV_RESULT_ACCEPTED:
            break
        time.sleep(0.3)
    return result


def speed(msg) -> float:
    return math.sqrt(msg.vx**2 + msg.vy**2 + msg.vz**2)


def test_identity_modes_params(ardupilot: EmulatorProcess, companion: MavPeer) -> None:
    hb = companion.wait_heartbeat(5)
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == STABILIZE
    companion.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    version = companion.recv("AUTOPILOT_VERSION", 5)
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert (version.flight_sw_version >> 24, (version.flight_sw_version >> 16) & 0xFF) == (4, 5)
    assert companion.command(31010) == M.MAV_RESULT_UNSUPPORTED
    assert set_mode(companion, 3) == M.MAV_RESULT_FAILED  # AUTO without a mission
    assert set_mode(companion, 99) == M.MAV_RESULT_FAILED
    # SET_MODE message (what MAVProxy's "mode guided" sends) also works.
    assert until_accepted(companion, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    companion.mav.set_mode_send(1, 1, LOITER)
    assert companion.wait_heartbeat(3, cond=lambda m: m.custom_mode == LOITER)

    # Params: C-cast encoding (an INT8 travels as its float value); set changes behaviour.
    companion.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
    value = companion.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "GUID_TIMEOUT")
    assert value.param_value == pytest.approx(3.0)
    companion.mav.param_set_send(1, 1, b"FS_GCS_ENABLE", 5.0, M.MAV_PARAM_TYPE_INT8)
    echo = companion.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "FS_GCS_ENABLE")
    assert echo.param_value == 5.0 and echo.param_type == M.MAV_PARAM_TYPE_INT8
    # REQUEST_DATA_STREAM / SET_MESSAGE_INTERVAL: ask for ATTITUDE at 50 Hz.
    assert companion.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 20_000) == M.MAV_RESULT_ACCEPTED
    companion.pump(0.2)
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < 2.0:
        if companion.recv("ATTITUDE", 1.0):
            n += 1
    assert n > 50, n  # well above the default 10 Hz even on a loaded machine


def test_guided_flight_timeout_and_land(ardupilot: EmulatorProcess, companion: MavPeer) -> None:
    # Setpoints are ignored (the vehicle never reacts) outside GUIDED, e.g. in STABILIZE.
    assert until_accepted(companion, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    assert until_accepted(companion, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert companion.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == 0
    assert companion.recv("LOCAL_POSITION_NED", 15, cond=lambda m: m.z < -1.9) is not None
    companion.pump(1.0)
    assert companion.latest["LOCAL_POSITION_NED"].z == pytest.approx(-2.0, abs=0.15)

    assert set_mode(companion, BRAKE) == M.MAV_RESULT_ACCEPTED
    before = companion.latest["LOCAL_POSITION_NED"]
    companion.stream_velocity(1.5, vn=1.0, frame=M.MAV_FRAME_BODY_OFFSET_NED)
    after = companion.latest["LOCAL_POSITION_NED"]
    assert math.hypot(after.x - before.x, after.y - before.y) < 0.15
    assert after.z == pytest.approx(before.z, abs=0.1)  # BRAKE holds without a pilot
    assert companion.latest["HEARTBEAT"].custom_mode == BRAKE

    # LOITER takes its throttle from the pilot: with none (SITL's throttle at 1000) it sinks,
    # as seen on ArduCopter SITL; an RC override at mid stick holds it.
    assert set_mode(companion, LOITER) == M.MAV_RESULT_ACCEPTED
    companion.pump(0.8)
    assert companion.latest["LOCAL_POSITION_NED"].z > before.z + 0.5
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        companion.mav.rc_channels_override_send(1, 1, 1500, 1500, 1500, 1500, 0, 0, 0, 0)
        companion.pump(0.05)
    held = companion.latest["LOCAL_POSITION_NED"].z
    companion.pump(0.3)
    assert companion.latest["LOCAL_POSITION_NED"].z == pytest.approx(held, abs=0.15)

    # GUIDED: body-frame (9) velocity + yaw rate flies forward while turning.
    assert set_mode(companion, GUIDED) == M.MAV_RESULT_ACCEPTED
    yaw0 = companion.recv("ATTITUDE", 3).yaw
    start = companion.latest["LOCAL_POSITION_NED"]
    last = companion.stream_velocity(3.0, vn=1.0, yaw_rate=0.2, frame=9, rate_hz=10)
    moved = companion.latest["LOCAL_POSITION_NED"]
    assert math.hypot(moved.x - start.x, moved.y - start.y) > 2.0
    assert companion.latest["ATTITUDE"].yaw - yaw0 == pytest.approx(0.6, abs=0.2)
    assert moved.y - start.y > 0.1  # turning right (positive yaw) bends the path east

    # Stream stops: velocity held for GUID_TIMEOUT (3 s), then it decelerates to a stop.
    samples = []
    while time.monotonic() - last < 5.0:
        msg = companion.recv("LOCAL_POSITION_NED", 1.0)
        if msg is not None:
            samples.append((time.monotonic() - last, speed(msg)))
    held = [s for t, s in samples if 0.5 <= t <= 2.6]
    stopped = [s for t, s in samples if t >= 4.5]
    assert held and min(held) > 0.85, held
    assert stopped and max(stopped) < 0.1, samples

    # LAND: descends and disarms on the ground.
    assert set_mode(companion, LAND) == M.MAV_RESULT_ACCEPTED
    assert companion.wait_heartbeat(20, cond=lambda m: not m.base_mode & 128) is not None
    assert companion.latest["LOCAL_POSITION_NED"].z == pytest.approx(0.0, abs=0.05)


def test_other_frames_stop_and_takeoff_rules(
    ardupilot: EmulatorProcess, companion: MavPeer
) -> None:
    # Takeoff is refused unless GUIDED and armed.
    assert until_accepted(companion, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    assert companion.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == 4  # FAILED
    assert until_accepted(companion, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert companion.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5) == 0
    assert companion.recv("LOCAL_POSITION_NED", 15, cond=lambda m: m.z < -1.4) is not None
    companion.pump(0.5)
    companion.stream_velocity(1.5, vn=1.0, frame=M.MAV_FRAME_LOCAL_NED)
    assert companion.latest["LOCAL_POSITION_NED"].vx > 0.8
    # An unsupported frame (GLOBAL = 0) stops the vehicle instead of being flown.
    companion.stream_velocity(2.0, vn=1.0, frame=M.MAV_FRAME_GLOBAL)
    assert speed(companion.recv("LOCAL_POSITION_NED", 3)) < 0.1
