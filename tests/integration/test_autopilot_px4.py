"""Emulated PX4 as a separate process over real UDP, driven by a raw pymavlink peer."""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Iterator

import numpy as np
import pytest

from tests.support.emulator import MAV_MSG as M
from tests.support.emulator import EmulatorProcess, MavPeer

pytestmark = pytest.mark.sitl

LOITER = 50593792
OFFBOARD = 393216
LAND = 100925440
RTL = 84148224


@pytest.fixture
def companion() -> Iterator[MavPeer]:
    # Heartbeats as a GCS: PX4 sends STATUSTEXT only on links where a GCS is heard.
    with MavPeer.udp_listener(heartbeat_as=M.MAV_TYPE_GCS) as peer:
        yield peer


@pytest.fixture
def px4(companion: MavPeer) -> Iterator[EmulatorProcess]:
    args = ["--vehicle", "px4", "--link", f"udp:0:127.0.0.1:{companion.local_port}@onboard"]
    with EmulatorProcess([*args, "--ready-delay", "0.5"]) as emu:
        assert companion.wait_heartbeat(10) is not None
        yield emu


def read_param(peer: MavPeer, name: str):
    peer.mav.param_request_read_send(1, 1, name.encode(), -1)
    return peer.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == name)


def arm_when_ready(peer: MavPeer, timeout_s: float = 10.0) -> int | None:
    deadline = time.monotonic() + timeout_s
    result = None
    while time.monotonic() < deadline:
        result = peer.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if result == M.MAV_RESULT_ACCEPTED:
            return result
        time.sleep(0.3)
    return result


def local_position(peer: MavPeer):
    return peer.recv("LOCAL_POSITION_NED", 5)


def test_identity_version_and_acks(px4: EmulatorProcess, companion: MavPeer) -> None:
    hb = companion.wait_heartbeat(5)
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == LOITER  # boots in Hold: main 4, sub 3
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED

    for request in (
        (M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
        (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1),
    ):
        companion.mav.command_long_send(1, 1, request[0], 0, request[1], 0, 0, 0, 0, 0, 0)
        version = companion.recv("AUTOPILOT_VERSION", 5)
        assert version is not None
        assert companion.recv("COMMAND_ACK", 5, cond=lambda m, c=request[0]: m.command == c)
    for bit in (
        M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    ):
        assert version.capabilities & bit
    assert (version.flight_sw_version >> 24, (version.flight_sw_version >> 16) & 0xFF) == (1, 15)

    assert companion.command(31010) == M.MAV_RESULT_UNSUPPORTED  # MAV_CMD_USER_1
    # COMMAND_INT is handled like COMMAND_LONG (HOME_POSITION on request).
    companion.mav.command_int_send(1, 1, 0, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 242, 0, 0, 0, 0, 0, 0)
    assert companion.recv("HOME_POSITION", 5) is not None
    ack = companion.recv("COMMAND_ACK", 5, cond=lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    # Unknown main mode: denied; OFFBOARD with no setpoint stream: temporarily rejected.
    assert companion.command(M.MAV_CMD_DO_SET_MODE, 1, 42) == M.MAV_RESULT_DENIED
    assert companion.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    # Telemetry the offboard API expects, at roughly the onboard-link rates.
    companion.pump(2.0)
    for name in ("ATTITUDE", "LOCAL_POSITION_NED", "SYS_STATUS", "EXTENDED_SYS_STATE",
                 "GLOBAL_POSITION_INT", "GPS_RAW_INT"):  # fmt: skip
        assert name in companion.latest, name
    gpi = companion.latest["GLOBAL_POSITION_INT"]
    assert abs(gpi.lat / 1e7 - 47.397742) < 1e-4 and abs(gpi.lon / 1e7 - 8.545594) < 1e-4


def test_param_protocol_round_trip(px4: EmulatorProcess, companion: MavPeer) -> None:
    value = read_param(companion, "COM_OF_LOSS_T")
    assert value is not None and value.param_value == pytest.approx(1.0)
    assert value.param_type == M.MAV_PARAM_TYPE_REAL32

    companion.mav.param_request_list_send(1, 1)
    names = set()
    first = companion.recv("PARAM_VALUE", 5)
    names.add(first.param_id)
    while len(names) < first.param_count:
        msg = companion.recv("PARAM_VALUE", 5)
        assert msg is not None, f"only got {sorted(names)}"
        names.add(msg.param_id)
    assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_FAIL_ACT_T", "COM_RC_OVERRIDE",
            "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MIS_TAKEOFF_ALT"} <= names  # fmt: skip

    # INT32 params travel bytewise (PX4): the int's bits inside the float field.
    wire = struct.unpack("<f", struct.pack("<i", 4))[0]
    companion.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", wire, M.MAV_PARAM_TYPE_INT32)
    echo = companion.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 4
    companion.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 2.5, M.MAV_PARAM_TYPE_REAL32)
    assert companion.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert read_param(companion, "COM_OF_LOSS_T").param_value == pytest.approx(2.5)


def test_offboard_flight_failsafe_and_land(px4: EmulatorProcess, companion: MavPeer) -> None:
    companion.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 2.0, M.MAV_PARAM_TYPE_REAL32)
    assert companion.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert arm_when_ready(companion) == M.MAV_RESULT_ACCEPTED
    assert companion.wait_heartbeat(3, cond=lambda m: m.base_mode & 128) is not None
    assert companion.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == M.MAV_RESULT_ACCEPTED

    # Climbs to MIS_TAKEOFF_ALT (the param's effect), then holds in AUTO.LOITER.
    assert companion.recv("LOCAL_POSITION_NED", 15, cond=lambda m: m.z < -1.9) is not None
    assert companion.wait_heartbeat(5, cond=lambda m: m.custom_mode == LOITER) is not None
    companion.pump(1.0)
    assert companion.latest["LOCAL_POSITION_NED"].z == pytest.approx(-2.0, abs=0.15)

    # Frame 7 (LOCAL_OFFSET_NED) is not PX4's: dropped with a critical STATUSTEXT.
    companion.velocity_ned(1.0, 0.0, 0.0, frame=M.MAV_FRAME_LOCAL_OFFSET_NED)
    text = companion.recv("STATUSTEXT", 5, cond=lambda m: "frame 7" in m.text)
    assert text is not None and text.severity == M.MAV_SEVERITY_CRITICAL

    # Pre-stream hover setpoints, then OFFBOARD is accepted.
    companion.stream_velocity(1.3)
    companion.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    companion.stream_velocity(0.3)
    ack = [m for m in [companion.latest.get("COMMAND_ACK")] if m is not None]
    assert ack and ack[0].command == M.MAV_CMD_DO_SET_MODE
    assert ack[0].result == M.MAV_RESULT_ACCEPTED
    start = companion.latest["LOCAL_POSITION_NED"]
    companion.stream_velocity(3.0, vn=1.0)
    assert companion.latest["HEARTBEAT"].custom_mode == OFFBOARD
    end = companion.latest["LOCAL_POSITION_NED"]
    assert end.x - start.x > 1.8
    assert abs(end.y - start.y) < 0.2 and end.z == pytest.approx(-2.0, abs=0.3)
    assert end.vx == pytest.approx(1.0, abs=0.15)

    # Stop the stream: failsafe after ~COM_OF_LOSS_T (1 s), vehicle holds.
    last_sent = time.monotonic()
    companion.statustexts.clear()
    text = companion.recv("STATUSTEXT", 5, cond=lambda m: "Failsafe" in m.text)
    assert text is not None
    delay = companion.statustexts[-1][0] - last_sent
    assert 0.8 <= delay <= 2.5, delay
    assert companion.wait_heartbeat(3, cond=lambda m: m.custom_mode == LOITER) is not None
    companion.pump(1.5)
    held = companion.latest["LOCAL_POSITION_NED"]
    assert math.hypot(held.vx, held.vy) < 0.1
    companion.pump(1.0)
    later = companion.latest["LOCAL_POSITION_NED"]
    assert math.hypot(later.x - held.x, later.y - held.y) < 0.1

    # Land: descends, touches down, auto-disarms.
    assert companion.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert companion.wait_heartbeat(5, cond=lambda m: m.custom_mode == LAND) is not None
    disarmed = companion.wait_heartbeat(20, cond=lambda m: not m.base_mode & 128)
    assert disarmed is not None
    state = companion.recv("EXTENDED_SYS_STATE", 3)
    assert state.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert companion.latest["LOCAL_POSITION_NED"].z == pytest.approx(0.0, abs=0.05)


def test_offboard_loss_time_follows_param(px4: EmulatorProcess, companion: MavPeer) -> None:
    """COM_OF_LOSS_T = 2.5 s delays the failsafe; COM_FAIL_ACT_T 1 s then COM_OBL_RC_ACT Land."""
    for name, value in (("COM_OF_LOSS_T", 2.5), ("COM_FAIL_ACT_T", 1.0)):
        companion.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        assert companion.recv("PARAM_VALUE", 5, cond=lambda m, n=name: m.param_id == n)
    land = struct.unpack("<f", struct.pack("<i", 4))[0]
    companion.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", land, M.MAV_PARAM_TYPE_INT32)
    assert companion.recv("PARAM_VALUE", 5, cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert arm_when_ready(companion) == M.MAV_RESULT_ACCEPTED
    assert companion.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == M.MAV_RESULT_ACCEPTED
    assert companion.recv("LOCAL_POSITION_NED", 15, cond=lambda m: m.z < -2.3) is not None
    companion.stream_velocity(1.2)
    companion.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0)
    last_sent = companion.stream_velocity(0.5)
    assert companion.latest["COMMAND_ACK"].result == M.MAV_RESULT_ACCEPTED
    companion.statustexts.clear()
    assert companion.recv("STATUSTEXT", 6, cond=lambda m: "Failsafe activated" in m.text)
    delay = companion.statustexts[-1][0] - last_sent
    assert 2.2 <= delay <= 4.0, delay
    # After COM_FAIL_ACT_T the configured action (4 = Land) follows.
    assert companion.wait_heartbeat(6, cond=lambda m: m.custom_mode == LAND) is not None


def test_body_frame_and_bad_setpoints(px4: EmulatorProcess, companion: MavPeer) -> None:
    assert arm_when_ready(companion) == M.MAV_RESULT_ACCEPTED
    assert companion.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == M.MAV_RESULT_ACCEPTED
    assert companion.recv("LOCAL_POSITION_NED", 15, cond=lambda m: m.z < -2.3) is not None
    companion.stream_velocity(1.2, frame=M.MAV_FRAME_BODY_NED)
    assert companion.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_ACCEPTED
    # Yaw to about +90 deg, then "forward" in BODY_NED must fly east.
    companion.stream_velocity(2.0, yaw_rate=math.pi / 4, frame=M.MAV_FRAME_BODY_NED)
    companion.stream_velocity(0.5, frame=M.MAV_FRAME_BODY_NED)
    yaw = companion.latest["ATTITUDE"].yaw
    assert yaw == pytest.approx(math.pi / 2, abs=0.35)
    start = companion.latest["LOCAL_POSITION_NED"]
    # A NaN setpoint in between is rejected, not flown.
    companion.mav.set_position_target_local_ned_send(
        0, 1, 1, 8, 1479, 0, 0, 0, math.nan, 0, 0, 0, 0, 0, 0, 0
    )
    companion.stream_velocity(2.0, vn=1.0, frame=M.MAV_FRAME_BODY_NED)
    end = companion.latest["LOCAL_POSITION_NED"]
    moved = np.array([end.x - start.x, end.y - start.y])
    assert np.linalg.norm(moved) > 1.2
    heading = math.atan2(moved[1], moved[0])
    assert heading == pytest.approx(yaw, abs=0.3)
    assert companion.latest["HEARTBEAT"].custom_mode == OFFBOARD


def test_statustext_goes_only_to_links_where_a_gcs_is_heard() -> None:
    # Real PX4 SIH: a companion heartbeating as an onboard computer gets no STATUSTEXT.
    with MavPeer.udp_listener(heartbeat_as=M.MAV_TYPE_ONBOARD_CONTROLLER) as onboard:
        args = ["--vehicle", "px4", "--link", f"udp:0:127.0.0.1:{onboard.local_port}@onboard"]
        with EmulatorProcess([*args, "--ready-delay", "0.2"]):
            assert onboard.wait_heartbeat(10) is not None
            onboard.velocity_ned(1.0, 0.0, 0.0, frame=M.MAV_FRAME_LOCAL_OFFSET_NED)
            assert onboard.recv("STATUSTEXT", 2.0) is None
            onboard.heartbeat_as = M.MAV_TYPE_GCS
            onboard.pump(1.2)  # past the 1 s throttle of that text
            onboard.velocity_ned(1.0, 0.0, 0.0, frame=M.MAV_FRAME_LOCAL_OFFSET_NED)
            assert onboard.recv("STATUSTEXT", 3.0, cond=lambda m: "frame 7" in m.text)
