"""The pure MAVLink telemetry decoder: pymavlink messages in, `Telemetry` out, no sockets.

Each message is built with pymavlink's own constructor and sent through a pack / decode round
trip, so the decoder sees what the reader thread hands it off the wire.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.types import PositionNed, Telemetry
from companion.vehicle import mavlink_codec as codec
from companion.vehicle.flavours import flavour_for
from companion.vehicle.mavlink.decoder import (
    READY_STEADY_S,
    STATUS_TEXTS_KEPT,
    InvalidMessage,
    TelemetryDecoder,
    missing_for_flight,
)

_CODEC = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


def wire(msg: Any) -> Any:
    """`msg` as the parser returns it: packed, then decoded."""
    return _CODEC.decode(bytearray(msg.pack(_CODEC)))


def local_position(x: float, y: float, z: float, vx: float = 0.0) -> Any:
    return wire(mavlink2.MAVLink_local_position_ned_message(0, x, y, z, vx, 0.0, 0.0))


def heartbeat(custom_mode: int, *, armed: bool, autopilot: int = mavlink2.MAV_AUTOPILOT_PX4) -> Any:
    base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        base_mode |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return wire(
        mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, autopilot, base_mode, custom_mode, 0, 3
        )
    )


def sys_status(millivolts: int, remaining: int) -> Any:
    return wire(
        mavlink2.MAVLink_sys_status_message(0, 0, 0, 0, millivolts, -1, remaining, 0, 0, 0, 0, 0, 0)
    )


def battery_status(battery_id: int, cells_mv: list[int], remaining: int) -> Any:
    voltages = [*cells_mv, *([0xFFFF] * (10 - len(cells_mv)))]
    return wire(
        mavlink2.MAVLink_battery_status_message(
            battery_id, 0, 0, 2500, voltages, -1, -1, -1, remaining
        )
    )


@pytest.fixture
def px4() -> TelemetryDecoder:
    return TelemetryDecoder(flavour_for("px4"))


@pytest.fixture
def ardupilot() -> TelemetryDecoder:
    return TelemetryDecoder(flavour_for("ardupilot"))


def test_heartbeat_gives_armed_mode_and_link(px4: TelemetryDecoder) -> None:
    offboard = codec.PX4_OFFBOARD.custom_mode
    t = px4.heartbeat(Telemetry(), heartbeat(offboard, armed=True), 12.5)
    assert t.armed and t.autopilot_connected
    assert (t.mode, t.custom_mode) == ("OFFBOARD", offboard)
    assert t.time_s == t.last_heartbeat_s == 12.5
    assert not t.in_air  # no position yet: not in the air by the guess


def test_heartbeat_names_arducopter_modes(ardupilot: TelemetryDecoder) -> None:
    guided = codec.ARDUCOPTER_MODES["GUIDED"]
    hb = heartbeat(guided, armed=False, autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA)
    t = ardupilot.heartbeat(Telemetry(), hb, 1.0)
    assert (t.mode, t.armed) == ("GUIDED", False)


def test_local_position_and_the_in_air_guess(px4: TelemetryDecoder) -> None:
    t = px4.decode(Telemetry(armed=True), local_position(1.0, 2.0, -1.5, vx=0.5), 3.0)
    assert t is not None
    assert (t.position_ned.north_m, t.position_ned.east_m, t.position_ned.down_m) == pytest.approx(
        (1.0, 2.0, -1.5)
    )
    assert t.velocity_ned.north_m_s == pytest.approx(0.5)
    assert t.position_time_s == 3.0
    assert t.in_air  # armed and 1.5 m above a home at 0 (no EXTENDED_SYS_STATE yet)
    home = PositionNed(0.0, 0.0, -1.4)
    low = px4.decode(Telemetry(armed=True), local_position(0.0, 0.0, -1.5), 3.1, home)
    assert low is not None and not low.in_air  # 0.1 m above this home


def test_extended_sys_state_overrides_the_guess(px4: TelemetryDecoder) -> None:
    state = wire(
        mavlink2.MAVLink_extended_sys_state_message(0, mavlink2.MAV_LANDED_STATE_ON_GROUND)
    )
    t = px4.decode(Telemetry(armed=True), state, 1.0)
    assert t is not None and not t.in_air and px4.have_landed_state
    t = px4.decode(t, local_position(0.0, 0.0, -5.0), 1.1)
    assert t is not None and not t.in_air  # the autopilot's word now, not the height
    taking_off = wire(
        mavlink2.MAVLink_extended_sys_state_message(0, mavlink2.MAV_LANDED_STATE_TAKEOFF)
    )
    t = px4.decode(t, taking_off, 1.2)
    assert t is not None and t.in_air


def test_a_nan_position_is_invalid(px4: TelemetryDecoder) -> None:
    with pytest.raises(InvalidMessage):
        px4.decode(Telemetry(), local_position(math.nan, 0.0, 0.0), 1.0)
    assert not px4.ground_samples


def test_steady_position_needs_samples_over_the_window(px4: TelemetryDecoder) -> None:
    t = Telemetry()
    for i in range(int(READY_STEADY_S * 10) + 1):
        t = px4.decode(t, local_position(0.0, 0.01 * (i % 2), 0.0), i * 0.1) or t
    now = READY_STEADY_S
    assert px4.position_steady(now)
    t = px4.decode(t, local_position(0.5, 0.0, 0.0), now + 0.1) or t
    assert not px4.position_steady(now + 0.1)  # it walked half a metre
    armed = px4.decode(Telemetry(armed=True), local_position(0.0, 0.0, 0.0), now + 0.2)
    assert armed is not None and not px4.ground_samples  # armed: the samples end


def test_attitude(px4: TelemetryDecoder) -> None:
    msg = wire(mavlink2.MAVLink_attitude_message(0, 0.1, -0.2, 1.5, 0.0, 0.0, 0.3))
    t = px4.decode(Telemetry(), msg, 2.0)
    assert t is not None and t.attitude_time_s == 2.0
    assert (t.attitude.roll_rad, t.attitude.pitch_rad, t.attitude.yaw_rad) == pytest.approx(
        (0.1, -0.2, 1.5)
    )
    bad = wire(mavlink2.MAVLink_attitude_message(0, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(InvalidMessage):
        px4.decode(Telemetry(), bad, 2.1)


def test_battery_from_sys_status_and_battery_status(px4: TelemetryDecoder) -> None:
    t = px4.decode(Telemetry(), sys_status(15800, 72), 1.0)
    assert t is not None
    assert (t.battery_voltage_v, t.battery_remaining_pct, t.battery_time_s) == (15.8, 72.0, 1.0)
    unknown = px4.decode(t, sys_status(0xFFFF, -1), 2.0)
    assert unknown is not None
    assert (unknown.battery_voltage_v, unknown.battery_remaining_pct) == (None, None)
    cells = px4.decode(t, battery_status(0, [4000, 4100, 4200], 60), 3.0)
    assert cells is not None
    assert cells.battery_voltage_v == pytest.approx(12.3)
    assert cells.battery_remaining_pct == 60.0
    assert px4.decode(t, battery_status(1, [3000], 10), 3.0) is None  # a second battery


def test_home_position_only_where_it_is_in_the_local_frame(
    px4: TelemetryDecoder, ardupilot: TelemetryDecoder
) -> None:
    msg = wire(
        mavlink2.MAVLink_home_position_message(0, 0, 0, 1.0, -2.0, 0.5, [1, 0, 0, 0], 0, 0, 0)
    )
    t = px4.decode(Telemetry(), msg, 1.0)
    assert t is not None and t.home_ned == PositionNed(1.0, -2.0, 0.5)
    assert ardupilot.decode(Telemetry(), msg, 1.0) is None


def test_estimator_verdicts(px4: TelemetryDecoder, ardupilot: TelemetryDecoder) -> None:
    good = (
        mavlink2.ESTIMATOR_ATTITUDE
        | mavlink2.ESTIMATOR_VELOCITY_HORIZ
        | mavlink2.ESTIMATOR_POS_HORIZ_REL
    )
    status = wire(mavlink2.MAVLink_estimator_status_message(0, good, 0, 0, 0, 0, 0, 0, 0, 0))
    t = px4.decode(Telemetry(), status, 1.0)
    assert t is not None and t.estimator_ok is True and t.estimator_time_s == 1.0
    no_position = wire(
        mavlink2.MAVLink_estimator_status_message(
            0, mavlink2.ESTIMATOR_ATTITUDE, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    t = px4.decode(Telemetry(), no_position, 1.0)
    assert t is not None and t.estimator_ok is False
    assert "relative horizontal position" in t.estimator_detail
    ekf = wire(
        mavlink2.MAVLink_ekf_status_report_message(good | mavlink2.EKF_UNINITIALIZED, 0, 0, 0, 0, 0)
    )
    t = ardupilot.decode(Telemetry(), ekf, 1.0)
    assert t is not None and (t.estimator_ok, t.estimator_detail) == (False, "EKF not initialised")


def test_status_texts_keep_the_last_ones(px4: TelemetryDecoder) -> None:
    t = Telemetry()
    for i in range(STATUS_TEXTS_KEPT + 3):
        msg = wire(mavlink2.MAVLink_statustext_message(6, f"text {i}".encode(), 0, 0))
        t = px4.decode(t, msg, float(i)) or t
    assert len(t.status_texts) == STATUS_TEXTS_KEPT
    assert t.status_texts[-1] == f"text {STATUS_TEXTS_KEPT + 2}"
    assert t.status_texts[0] == "text 3"


def test_rc_channels(px4: TelemetryDecoder) -> None:
    raw = [1500, 1100, 1900, 0xFFFF, *([1000] * 14)]
    msg = wire(mavlink2.MAVLink_rc_channels_message(0, 4, *raw, 255))
    t = px4.decode(Telemetry(), msg, 4.0)
    assert t is not None
    assert (t.rc_channels_us, t.rc_time_s) == ((1500, 1100, 1900, 0), 4.0)


def test_messages_that_are_not_telemetry_change_nothing(px4: TelemetryDecoder) -> None:
    ack = wire(mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 0, 0))
    assert not px4.handles("COMMAND_ACK")
    assert px4.decode(Telemetry(), ack, 1.0) is None


def test_missing_for_flight_names_what_is_missing() -> None:
    fresh = Telemetry(position_time_s=9.5, attitude_time_s=9.8, estimator_ok=True)
    assert missing_for_flight(fresh, 10.0, 1.0, position_steady=True) == []
    (settling,) = missing_for_flight(fresh, 10.0, 1.0, position_steady=False)
    assert settling.startswith("steady position")
    armed = Telemetry(position_time_s=9.5, attitude_time_s=9.8, armed=True)
    assert missing_for_flight(armed, 10.0, 1.0, position_steady=False) == []
    stale = Telemetry(attitude_time_s=9.8, estimator_ok=False, estimator_detail="no attitude")
    assert missing_for_flight(stale, 10.0, 1.0, position_steady=False) == [
        "LOCAL_POSITION_NED",
        "a usable position estimate (no attitude)",
    ]
