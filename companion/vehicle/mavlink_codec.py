"""Pure MAVLink encodings the companion needs: flight modes, frames, type masks, setpoint fields.

No sockets and no state here, so every rule about what PX4 or ArduCopter expects on the wire is
a plain function with a unit test. MAVLink enum values come from pymavlink's generated `common`
dialect (the spec, not our own copy); PX4 and ArduCopter mode numbers are not in the MAVLink
spec, so they are written out here from the autopilots' sources (PX4 `px4_custom_mode.h`,
ArduCopter `mode.h`) and cross-checked against pymavlink's own tables in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from companion.types import VelocityCommand, heading_frame_to_ned

__all__ = ["heading_frame_to_ned"]  # kept here too: the frame the wire fields are in

# --- PX4 custom modes: HEARTBEAT.custom_mode = main << 16 | sub << 24 -------------------------

PX4_MAIN_MODES: dict[str, int] = {
    "MANUAL": 1,
    "ALTCTL": 2,
    "POSCTL": 3,
    "AUTO": 4,
    "ACRO": 5,
    "OFFBOARD": 6,
    "STABILIZED": 7,
    "RATTITUDE": 8,
    "SIMPLE": 9,
    "TERMINATION": 10,
}
PX4_AUTO_SUB_MODES: dict[str, int] = {
    "READY": 1,
    "TAKEOFF": 2,
    "LOITER": 3,
    "MISSION": 4,
    "RTL": 5,
    "LAND": 6,
    "RTGS": 7,
    "FOLLOW_TARGET": 8,
    "PRECLAND": 9,
    "VTOL_TAKEOFF": 10,
}
_PX4_MAIN_NAMES = {v: k for k, v in PX4_MAIN_MODES.items()}
_PX4_SUB_NAMES = {v: k for k, v in PX4_AUTO_SUB_MODES.items()}


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 flight mode as (main, sub); `name` is PX4's dotted form, e.g. 'AUTO.LOITER'."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        return px4_encode_custom_mode(self.main, self.sub)

    @property
    def name(self) -> str:
        main = _PX4_MAIN_NAMES.get(self.main, f"MAIN{self.main}")
        if self.main == PX4_MAIN_MODES["AUTO"]:
            sub = _PX4_SUB_NAMES.get(self.sub, f"SUB{self.sub}")
            return f"{main}.{sub}"
        return main


def px4_encode_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 packs main mode into byte 2 and sub mode into byte 3 of the 32-bit custom_mode."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main/sub mode out of range: {main}/{sub}")
    return (main << 16) | (sub << 24)


def px4_decode_custom_mode(custom_mode: int) -> Px4Mode:
    return Px4Mode(main=(custom_mode >> 16) & 0xFF, sub=(custom_mode >> 24) & 0xFF)


def px4_mode_from_name(name: str) -> Px4Mode:
    """'OFFBOARD', 'POSCTL', 'AUTO.LOITER', ... -> Px4Mode; ValueError names the allowed forms."""
    main_name, _, sub_name = name.upper().partition(".")
    if main_name not in PX4_MAIN_MODES:
        raise ValueError(f"unknown PX4 main mode {name!r}; allowed: {sorted(PX4_MAIN_MODES)}")
    main = PX4_MAIN_MODES[main_name]
    if not sub_name:
        return Px4Mode(main)
    if main != PX4_MAIN_MODES["AUTO"] or sub_name not in PX4_AUTO_SUB_MODES:
        raise ValueError(
            f"unknown PX4 mode {name!r}; sub modes exist only for AUTO: "
            f"{['AUTO.' + s for s in PX4_AUTO_SUB_MODES]}"
        )
    return Px4Mode(main, PX4_AUTO_SUB_MODES[sub_name])


PX4_OFFBOARD = px4_mode_from_name("OFFBOARD")  # custom_mode 393216
PX4_POSCTL = px4_mode_from_name("POSCTL")  # 196608
PX4_LOITER = px4_mode_from_name("AUTO.LOITER")  # 50593792
PX4_LAND = px4_mode_from_name("AUTO.LAND")  # 100925440
PX4_TAKEOFF = px4_mode_from_name("AUTO.TAKEOFF")  # 33816576
PX4_RTL = px4_mode_from_name("AUTO.RTL")  # 84148224

# --- ArduCopter modes: HEARTBEAT.custom_mode = the mode number --------------------------------

ARDUCOPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
    "FLOWHOLD": 22,
    "FOLLOW": 23,
    "ZIGZAG": 24,
    "SYSTEMID": 25,
    "AUTOROTATE": 26,
    "AUTO_RTL": 27,
}
_ARDUCOPTER_NAMES = {v: k for k, v in ARDUCOPTER_MODES.items()}


def arducopter_mode_name(custom_mode: int) -> str:
    return _ARDUCOPTER_NAMES.get(custom_mode, f"MODE{custom_mode}")


def arducopter_mode_number(name: str) -> int:
    try:
        return ARDUCOPTER_MODES[name.upper()]
    except KeyError:
        raise ValueError(
            f"unknown ArduCopter mode {name!r}; allowed: {sorted(ARDUCOPTER_MODES)}"
        ) from None


# --- Frames and type masks ---------------------------------------------------------------------

MAV_FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED  # 1
MAV_FRAME_LOCAL_OFFSET_NED = mavlink.MAV_FRAME_LOCAL_OFFSET_NED  # 7
MAV_FRAME_BODY_NED = mavlink.MAV_FRAME_BODY_NED  # 8: PX4 rotates velocity by yaw only
MAV_FRAME_BODY_OFFSET_NED = mavlink.MAV_FRAME_BODY_OFFSET_NED  # 9: ArduCopter rotates by yaw only
MAV_FRAME_BODY_FRD = mavlink.MAV_FRAME_BODY_FRD  # 12

# A set bit in POSITION_TARGET_TYPEMASK means "ignore this field".
_IGNORE_POSITION = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE  # bit 0 (1)
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE  # bit 1 (2)
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE  # bit 2 (4)
)
_IGNORE_VELOCITY = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE  # bit 3 (8)
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE  # bit 4 (16)
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE  # bit 5 (32)
)
_IGNORE_ACCEL = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE  # bit 6 (64)
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE  # bit 7 (128)
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE  # bit 8 (256)
)
# bit 9 (512) FORCE_SET stays clear: acceleration fields are setpoints, not forces.
_IGNORE_YAW = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE  # bit 10 (1024)
_IGNORE_YAW_RATE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE  # bit 11 (2048)

#: Use velocity (vx, vy, vz) and yaw rate; ignore position, acceleration and yaw. 1479 = 0x05C7.
#: The same mask means the same thing to PX4 and ArduCopter (both follow the MAVLink enum).
TYPE_MASK_VELOCITY_YAW_RATE = _IGNORE_POSITION | _IGNORE_ACCEL | _IGNORE_YAW
#: Velocity only (yaw rate ignored too): 3527 = 0x0DC7.
TYPE_MASK_VELOCITY_ONLY = TYPE_MASK_VELOCITY_YAW_RATE | _IGNORE_YAW_RATE


def type_mask_uses(type_mask: int) -> frozenset[str]:
    """The field groups a type mask tells the autopilot to use (a clear bit = use it)."""
    groups = {
        "position": _IGNORE_POSITION,
        "velocity": _IGNORE_VELOCITY,
        "acceleration": _IGNORE_ACCEL,
        "yaw": _IGNORE_YAW,
        "yaw_rate": _IGNORE_YAW_RATE,
    }
    return frozenset(name for name, bits in groups.items() if not type_mask & bits)


# --- Body FRD command -> SET_POSITION_TARGET_LOCAL_NED fields ---------------------------------


@dataclass(frozen=True)
class SetpointFields:
    """The SET_POSITION_TARGET_LOCAL_NED fields that carry a velocity + yaw-rate setpoint.

    Unused fields (position, acceleration, yaw) are zero; the type mask tells the autopilot to
    ignore them.
    """

    coordinate_frame: int
    type_mask: int
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    yaw_rate_rad_s: float


def velocity_setpoint_fields(command: VelocityCommand, frame: int) -> SetpointFields:
    """Map our body command to message fields: forward->vx, right->vy, down->vz, unrotated.

    Both autopilots rotate body-frame velocities by yaw only (PX4 BODY_NED in
    `mavlink_receiver.cpp`, vz passed through; ArduCopter BODY_OFFSET_NED by
    `body_to_earth2D`), which is exactly what `VelocityCommand` means: no roll or pitch
    compensation, or forward flight would gain a vertical component past the altitude band.
    """
    return SetpointFields(
        coordinate_frame=frame,
        type_mask=TYPE_MASK_VELOCITY_YAW_RATE,
        vx_m_s=command.forward_m_s,
        vy_m_s=command.right_m_s,
        vz_m_s=command.down_m_s,
        yaw_rate_rad_s=command.yaw_rate_rad_s,
    )
