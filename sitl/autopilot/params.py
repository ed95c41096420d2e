"""Parameter tables of the emulated autopilots and the MAVLink param-value encodings.

Why hand-written: pymavlink has the wire messages but no parameter store. The two autopilots
differ in how an integer travels in PARAM_VALUE.param_value (a float field): PX4 copies the
int32 bits into the float ("bytewise", MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) while
ArduPilot casts the number to float ("C cast"). MAVSDK and QGC pick the decoding from the
AUTOPILOT_VERSION capabilities, so the emulators must match.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum

# MAV_PARAM_TYPE values (from the MAVLink common dialect).
PARAM_TYPE_UINT8 = 1
PARAM_TYPE_INT8 = 2
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9


class ParamEncoding(Enum):
    BYTEWISE = "bytewise"  # PX4
    C_CAST = "c_cast"  # ArduPilot


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    param_type: int = PARAM_TYPE_REAL32
    min_value: float = -math.inf
    max_value: float = math.inf
    description: str = ""


class ParamError(ValueError):
    """A PARAM_SET that cannot be applied (unknown name, NaN, out of range)."""


class ParamStore:
    """Ordered parameters with typed values; the index order is the PARAM_VALUE index."""

    def __init__(self, specs: list[ParamSpec], encoding: ParamEncoding) -> None:
        self.encoding = encoding
        self._specs = {s.name: s for s in specs}
        self._order = [s.name for s in specs]
        self._values: dict[str, float] = {s.name: float(s.default) for s in specs}

    def __contains__(self, name: str) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> list[str]:
        return list(self._order)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def get(self, name: str) -> float:
        return self._values[name]

    def get_int(self, name: str) -> int:
        return round(self._values[name])

    def set(self, name: str, value: float) -> float:
        """Set a parameter; returns the value actually stored (integers rounded)."""
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite, got {value}")
        if not spec.min_value <= value <= spec.max_value:
            raise ParamError(f"{name}: {value} outside [{spec.min_value}, {spec.max_value}]")
        if spec.param_type != PARAM_TYPE_REAL32:
            value = float(round(value))
        self._values[name] = float(value)
        return self._values[name]

    def set_from_wire(self, name: str, wire_value: float, wire_type: int) -> float:
        """Apply a PARAM_SET: decode the wire float with this autopilot's encoding."""
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        return self.set(name, decode_wire_value(wire_value, wire_type, self.encoding))

    def wire_value(self, name: str) -> tuple[float, int]:
        """The (param_value, param_type) pair to put in PARAM_VALUE."""
        spec = self._specs[name]
        return encode_wire_value(self._values[name], spec.param_type, self.encoding), (
            spec.param_type
        )


def encode_wire_value(value: float, param_type: int, encoding: ParamEncoding) -> float:
    if param_type == PARAM_TYPE_REAL32 or encoding is ParamEncoding.C_CAST:
        return float(value)
    # Bytewise: the int32 bit pattern reinterpreted as a float (PX4).
    return struct.unpack("<f", struct.pack("<i", round(value)))[0]


def decode_wire_value(wire_value: float, param_type: int, encoding: ParamEncoding) -> float:
    if param_type == PARAM_TYPE_REAL32 or encoding is ParamEncoding.C_CAST:
        return float(wire_value)
    return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])


def px4_params() -> list[ParamSpec]:
    """PX4 1.15 parameters the emulator honours, with PX4's defaults."""
    i32 = PARAM_TYPE_INT32
    return [
        ParamSpec("COM_OF_LOSS_T", 1.0, min_value=0.0, max_value=60.0),
        ParamSpec("COM_OBL_RC_ACT", 0, i32, 0, 7),
        ParamSpec("COM_FAIL_ACT_T", 5.0, min_value=0.0, max_value=25.0),
        ParamSpec("COM_RC_OVERRIDE", 1, i32, 0, 3),
        ParamSpec("COM_RC_STICK_OV", 30.0, min_value=5.0, max_value=80.0),
        ParamSpec("COM_DISARM_LAND", 2.0, min_value=-1.0, max_value=20.0),
        ParamSpec("COM_DISARM_PRFLT", 10.0, min_value=-1.0, max_value=20.0),
        ParamSpec("MPC_XY_VEL_MAX", 12.0, min_value=0.0, max_value=20.0),
        ParamSpec("MPC_XY_CRUISE", 5.0, min_value=0.0, max_value=20.0),
        ParamSpec("MPC_XY_VEL_MAN", 10.0, min_value=0.0, max_value=20.0),
        ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, min_value=0.5, max_value=8.0),
        ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, min_value=0.5, max_value=4.0),
        ParamSpec("MPC_TKO_SPEED", 1.5, min_value=1.0, max_value=5.0),
        ParamSpec("MPC_LAND_SPEED", 0.7, min_value=0.6, max_value=5.0),
        ParamSpec("MPC_YAWRAUTO_MAX", 45.0, min_value=0.0, max_value=360.0),
        ParamSpec("MPC_ACC_HOR", 3.0, min_value=2.0, max_value=15.0),  # m/s2, auto modes
        ParamSpec("NAV_MC_ALT_RAD", 0.8, min_value=0.05, max_value=200.0),  # take-off ends within
        ParamSpec("MIS_TAKEOFF_ALT", 2.5, min_value=0.0, max_value=100.0),
        ParamSpec("RTL_RETURN_ALT", 60.0, min_value=0.0, max_value=150.0),
        ParamSpec("NAV_DLL_ACT", 0, i32, 0, 6),
        ParamSpec("MAV_SYS_ID", 1, i32, 1, 250),
        ParamSpec("SYS_AUTOSTART", 4001, i32, 0, 9_999_999),
        # Estimator and simulation (SIH) parameters the fault tests use, as on real PX4 SITL.
        ParamSpec("EKF2_NOAID_TOUT", 5_000_000, i32, 500_000, 10_000_000),  # us
        ParamSpec("SYS_FAILURE_EN", 0, i32, 0, 1),
        ParamSpec("SIM_GPS_USED", 10, i32, 0, 50),  # satellites; under 4: no fix
        ParamSpec("SIM_BAT_DRAIN", 60.0, min_value=1.0, max_value=86400.0),  # s, 100 % -> min
        ParamSpec("SIM_BAT_MIN_PCT", 50.0, min_value=0.0, max_value=100.0),
        ParamSpec("COM_LOW_BAT_ACT", 3, i32, 0, 3),  # 3 (SITL): hold at critical, land at emergency
        ParamSpec("SIM_MAV_FUZZ", 0, i32, 0, 1_000_000),  # emulator only: see sitl.autopilot.fuzz
        ParamSpec("SIM_MAV_LPOS", 1, i32, 0, 1),  # emulator only: 0 stops LOCAL_POSITION_NED
        ParamSpec("SIM_MAV_NOINT", 0, i32, 0, 1),  # emulator only: 1 ignores stream requests
        ParamSpec("SIM_MAV_GUST", 0.0, min_value=-10.0, max_value=10.0),  # emulator: m/s east
    ]


def ardupilot_params() -> list[ParamSpec]:
    """ArduCopter 4.5 parameters the emulator honours, with ArduPilot's defaults and units."""
    i8 = PARAM_TYPE_INT8
    return [
        ParamSpec("GUID_TIMEOUT", 3.0, min_value=0.1, max_value=5.0),
        ParamSpec("WPNAV_SPEED", 1000.0, min_value=20.0, max_value=2000.0),  # cm/s
        ParamSpec("WPNAV_SPEED_UP", 250.0, min_value=10.0, max_value=1000.0),  # cm/s
        ParamSpec("WPNAV_SPEED_DN", 150.0, min_value=10.0, max_value=500.0),  # cm/s
        ParamSpec("WPNAV_ACCEL", 250.0, min_value=50.0, max_value=500.0),  # cm/s/s
        ParamSpec("PILOT_SPEED_UP", 250.0, min_value=50.0, max_value=500.0),  # cm/s
        ParamSpec("PILOT_SPEED_DN", 0.0, min_value=0.0, max_value=500.0),  # 0: use UP
        ParamSpec("LOIT_SPEED", 1250.0, min_value=20.0, max_value=3500.0),  # cm/s
        ParamSpec("LAND_SPEED", 50.0, min_value=30.0, max_value=200.0),  # cm/s
        ParamSpec("RTL_ALT", 1500.0, min_value=200.0, max_value=300000.0),  # cm
        ParamSpec("FS_GCS_ENABLE", 0, i8, 0, 7),
        ParamSpec("FS_GCS_TIMEOUT", 5.0, min_value=2.0, max_value=120.0),
        ParamSpec("MAV_GCS_SYSID", 255, PARAM_TYPE_INT32, 1, 255),
        ParamSpec("FENCE_ENABLE", 0, i8, 0, 3),
        ParamSpec("FENCE_TYPE", 7, i8, 0, 15),
        ParamSpec("FENCE_ACTION", 1, i8, 0, 7),
        ParamSpec("FENCE_ALT_MAX", 100.0, min_value=10.0, max_value=1000.0),  # m
        ParamSpec("FENCE_RADIUS", 300.0, min_value=30.0, max_value=10000.0),  # m
        ParamSpec("DISARM_DELAY", 10, i8, 0, 127),
        ParamSpec("SYSID_THISMAV", 1, PARAM_TYPE_INT32, 1, 255),
        ParamSpec("FRAME_CLASS", 1, i8, 0, 20),
        # EKF, battery and SITL fault parameters, as on real ArduCopter SITL.
        ParamSpec("FS_EKF_ACTION", 1, i8, 0, 3),  # 1: LAND when the EKF fails in a GPS mode
        ParamSpec("BATT_CAPACITY", 3300.0, min_value=0.0, max_value=1e6),  # mAh
        ParamSpec("SIM_GPS1_ENABLE", 1, i8, 0, 1),
        ParamSpec("SIM_BATT_VOLTAGE", 12.6, min_value=0.0, max_value=100.0),
        ParamSpec("SIM_MAV_FUZZ", 0, PARAM_TYPE_INT32, 0, 1_000_000),  # emulator only
        ParamSpec("SIM_MAV_LPOS", 1, i8, 0, 1),  # emulator only: 0 stops LOCAL_POSITION_NED
        ParamSpec("SIM_MAV_NOINT", 0, i8, 0, 1),  # emulator only: 1 ignores stream requests
        ParamSpec("SIM_MAV_GUST", 0.0, min_value=-10.0, max_value=10.0),  # emulator: m/s east
        ParamSpec("BATT_LOW_VOLT", 10.5, min_value=0.0, max_value=100.0),
        ParamSpec("BATT_LOW_TIMER", 10, i8, 0, 120),
        ParamSpec("BATT_FS_LOW_ACT", 0, i8, 0, 7),  # 0 warn, 1 land, 2 RTL
    ]
