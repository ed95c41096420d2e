"""Mode encodings, type masks, frames and body->message mapping, per autopilot flavour."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from companion.errors import ConfigError
from companion.types import VelocityCommand
from companion.vehicle import mavlink_codec as codec
from companion.vehicle.flavours import ArduCopterFlavour, Px4Flavour, flavour_for

PX4_CUSTOM_MODES = {
    "OFFBOARD": 393216,
    "POSCTL": 196608,
    "AUTO.LOITER": 50593792,
    "AUTO.LAND": 100925440,
    "AUTO.TAKEOFF": 33816576,
    "AUTO.RTL": 84148224,
}


@pytest.mark.parametrize(("name", "custom_mode"), PX4_CUSTOM_MODES.items())
def test_px4_custom_mode_round_trip(name: str, custom_mode: int) -> None:
    mode = codec.px4_mode_from_name(name)
    assert mode.custom_mode == custom_mode
    assert codec.px4_decode_custom_mode(custom_mode) == mode
    assert codec.px4_decode_custom_mode(custom_mode).name == name
    assert Px4Flavour().mode_name(custom_mode) == name


def test_px4_modes_agree_with_pymavlink_table() -> None:
    # pymavlink's px4_map: name -> (base_mode flags, main, sub)
    for ours, theirs in [
        ("OFFBOARD", "OFFBOARD"),
        ("POSCTL", "POSCTL"),
        ("AUTO.LOITER", "LOITER"),
        ("AUTO.LAND", "LAND"),
        ("AUTO.TAKEOFF", "TAKEOFF"),
        ("AUTO.RTL", "RTL"),
    ]:
        _, main, sub = mavutil.px4_map[theirs]
        assert codec.px4_mode_from_name(ours) == codec.Px4Mode(main, sub)


def test_px4_unknown_names_are_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="OFFBOARD"):
        codec.px4_mode_from_name("HOVER")
    with pytest.raises(ValueError, match=r"AUTO\.LOITER"):
        codec.px4_mode_from_name("POSCTL.LOITER")
    with pytest.raises(ValueError):
        codec.px4_encode_custom_mode(256, 0)
    assert codec.px4_decode_custom_mode(99 << 16).name == "MAIN99"


def test_arducopter_mode_numbers() -> None:
    expected = {
        "STABILIZE": 0,
        "ALT_HOLD": 2,
        "AUTO": 3,
        "GUIDED": 4,
        "LOITER": 5,
        "RTL": 6,
        "LAND": 9,
        "BRAKE": 17,
        "GUIDED_NOGPS": 20,
    }
    for name, number in expected.items():
        assert codec.arducopter_mode_number(name) == number
        assert codec.arducopter_mode_name(number) == name
        assert mavutil.mode_mapping_acm[number] == name  # pymavlink's own table agrees
    assert codec.arducopter_mode_name(250) == "MODE250"
    with pytest.raises(ValueError, match="GUIDED"):
        codec.arducopter_mode_number("OFFBOARD")


def test_velocity_yaw_rate_type_mask_bits() -> None:
    mask = codec.TYPE_MASK_VELOCITY_YAW_RATE
    assert mask == 1479 == 0x05C7 == 0b0000_0101_1100_0111
    assert codec.type_mask_uses(mask) == {"velocity", "yaw_rate"}
    ignored = {
        entry.name
        for bit, entry in mavlink.enums["POSITION_TARGET_TYPEMASK"].items()
        if bit & mask and bit & (bit - 1) == 0  # single bits only (skips ENUM_END)
    }
    assert ignored == {
        "POSITION_TARGET_TYPEMASK_X_IGNORE",
        "POSITION_TARGET_TYPEMASK_Y_IGNORE",
        "POSITION_TARGET_TYPEMASK_Z_IGNORE",
        "POSITION_TARGET_TYPEMASK_AX_IGNORE",
        "POSITION_TARGET_TYPEMASK_AY_IGNORE",
        "POSITION_TARGET_TYPEMASK_AZ_IGNORE",
        "POSITION_TARGET_TYPEMASK_YAW_IGNORE",
    }
    assert not mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
    assert codec.TYPE_MASK_VELOCITY_ONLY == 3527 == 0x0DC7
    assert codec.type_mask_uses(codec.TYPE_MASK_VELOCITY_ONLY) == {"velocity"}
    assert codec.type_mask_uses(0) == {"position", "velocity", "acceleration", "yaw", "yaw_rate"}


def test_body_frd_command_maps_to_message_fields_level() -> None:
    command = VelocityCommand(1.5, -0.5, 0.25, 0.3, time_s=12.0)
    for frame in (codec.MAV_FRAME_BODY_NED, codec.MAV_FRAME_BODY_OFFSET_NED):
        fields = codec.velocity_setpoint_fields(command, frame)
        assert fields.coordinate_frame == frame
        assert fields.type_mask == 1479
        assert (fields.vx_m_s, fields.vy_m_s, fields.vz_m_s) == (1.5, -0.5, 0.25)
        assert fields.yaw_rate_rad_s == 0.3


def _px4_body_ned(vx: float, vy: float, vz: float, yaw: float) -> np.ndarray:
    """PX4 main `mavlink_receiver.cpp` for BODY_NED velocity: vx, vy rotated by the yaw of the
    attitude, vz passed through (whatever the roll and pitch)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * vx - s * vy, s * vx + c * vy, vz])


@pytest.mark.parametrize("yaw", [0.7, -2.0])
def test_px4_body_ned_setpoint_means_what_the_command_means(yaw: float) -> None:
    # Forward flight must not gain a vertical component (it used to be pre-rotated by roll and
    # pitch, which real PX4 does not undo: the climb then ignored the altitude band).
    command = VelocityCommand(1.0, 0.4, -0.2, 0.0, time_s=0.0)
    fields = codec.velocity_setpoint_fields(command, codec.MAV_FRAME_BODY_NED)
    assert fields.vz_m_s == -0.2
    px4_ned = _px4_body_ned(fields.vx_m_s, fields.vy_m_s, fields.vz_m_s, yaw)
    north, east = codec.heading_frame_to_ned(1.0, 0.4, yaw)
    np.testing.assert_allclose(px4_ned, [north, east, -0.2], atol=1e-12)


def test_heading_frame_to_ned_quarter_turns() -> None:
    assert codec.heading_frame_to_ned(1.0, 0.0, math.pi / 2) == pytest.approx((0.0, 1.0))
    assert codec.heading_frame_to_ned(0.0, 1.0, math.pi / 2) == pytest.approx((-1.0, 0.0))


def test_flavour_differences() -> None:
    px4, apm = flavour_for("px4"), flavour_for("ardupilot")
    assert isinstance(px4, Px4Flavour) and isinstance(apm, ArduCopterFlavour)
    assert (px4.autopilot, apm.autopilot) == (12, 3)
    assert (px4.velocity_frame, apm.velocity_frame) == (8, 9)
    assert px4.home_in_local_frame and not apm.home_in_local_frame
    assert px4.needs_prestream and not apm.needs_prestream
    assert px4.companion_mode() == 393216 and apm.companion_mode() == 4
    assert px4.hold_mode() == 50593792 and apm.hold_mode() == 17  # BRAKE: no pilot needed
    assert flavour_for("ardupilot", ardupilot_hold="loiter").hold_mode() == 5

    # DO_SET_MODE: param1 custom-mode flag, PX4 param2 main / param3 sub, ArduPilot param2 number
    offboard = px4.set_mode_command(px4.companion_mode())
    assert offboard.command == 176 and offboard.params[:3] == (1.0, 6.0, 0.0)
    loiter = px4.set_mode_command(px4.hold_mode())
    assert loiter.params[:3] == (1.0, 4.0, 3.0)
    guided = apm.set_mode_command(apm.companion_mode())
    assert guided.command == 176 and guided.params[:2] == (1.0, 4.0)

    # Takeoff: PX4 sets MIS_TAKEOFF_ALT and sends NaN; ArduPilot puts the altitude in param7.
    param, cmd = px4.takeoff_commands(5.0)
    assert param == ("MIS_TAKEOFF_ALT", 5.0) and cmd.command == 22 and math.isnan(cmd.params[6])
    param, cmd = apm.takeoff_commands(5.0)
    assert param is None and cmd.command == 22 and cmd.params[6] == 5.0

    # Land: PX4 NAV_LAND; ArduPilot LAND mode. Arm is the same command for both.
    assert px4.land_command().command == 21
    assert apm.land_command().command == 176 and apm.land_command().params[1] == 9.0
    assert px4.arm_command().command == apm.arm_command().command == 400
    assert px4.arm_command().params[0] == 1.0 and px4.arm_command(False).params[0] == 0.0


def test_unknown_flavour_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="'px4', 'ardupilot'"):
        flavour_for("betaflight")
    with pytest.raises(ConfigError, match="LOITER, BRAKE"):
        flavour_for("ardupilot", ardupilot_hold="RTL")
