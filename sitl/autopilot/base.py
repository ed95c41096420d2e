"""Shared core of the emulated autopilots: message dispatch, commands, params, telemetry.

Functional core: nothing here touches a clock or steps the vehicle. The runner calls
`poll_links(now)` (read and `handle` input), `update(now)` (modes, failsafes, velocity target)
and `send_due(now)` (telemetry due at `now`). Subclasses (`px4.Px4Autopilot`,
`ardupilot.ArduCopterAutopilot`) supply modes, setpoint semantics and identity.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl.autopilot.fuzz import FuzzSender
from sitl.autopilot.params import ParamError, ParamStore
from sitl.autopilot.recorder import FlightRecorder
from sitl.autopilot.transport import Link

log = logging.getLogger(__name__)

M = mavlink2
Msg = mavlink2.MAVLink_message

# MAV_RESULT
ACCEPTED = M.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = M.MAV_RESULT_DENIED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FAILED = M.MAV_RESULT_FAILED

# STATUSTEXT severities
SEV_CRITICAL = M.MAV_SEVERITY_CRITICAL
SEV_WARNING = M.MAV_SEVERITY_WARNING
SEV_NOTICE = M.MAV_SEVERITY_NOTICE
SEV_INFO = M.MAV_SEVERITY_INFO

FORCE_ARM_MAGIC = 21196.0
EARTH_RADIUS_M = 6_378_137.0

# SET_POSITION_TARGET type_mask bits (POSITION_TARGET_TYPEMASK).
TM_X, TM_Y, TM_Z = 1, 2, 4
TM_VX, TM_VY, TM_VZ = 8, 16, 32
TM_AX, TM_AY, TM_AZ = 64, 128, 256
TM_FORCE = 512
TM_YAW = 1024
TM_YAW_RATE = 2048


class VehicleLike(Protocol):
    """What the autopilot needs from a vehicle (`sitl.dynamics.Multirotor`, the MuJoCo world)."""

    @property
    def state(self): ...  # MultirotorState-like: time_s, position_ned, velocity_ned, yaw_rad, ...

    def set_velocity_target_ned(
        self, north_m_s: float, east_m_s: float, down_m_s: float, yaw_rate_rad_s: float
    ) -> None: ...


@dataclass(frozen=True)
class GeoHome:
    """Fake GPS origin of the local frame (PX4 SITL's default Zurich home)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0


@dataclass(frozen=True)
class PositionSetpoint:
    """A decoded SET_POSITION_TARGET_LOCAL_NED in the local NED frame.

    Per-axis NaN means "not controlled" (the type_mask ignored it).
    """

    time_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float
    frame: int

    @property
    def has_position(self) -> bool:
        return bool(np.any(np.isfinite(self.position_ned_m)))

    @property
    def has_velocity(self) -> bool:
        return bool(np.any(np.isfinite(self.velocity_ned_m_s)))


class SetpointError(ValueError):
    """A setpoint that is well-framed MAVLink but unusable (NaN, nothing controlled)."""


def decode_local_setpoint(
    msg: Msg, now_s: float, position_ned_m: np.ndarray, yaw_rad: float, body_frames: set[int]
) -> PositionSetpoint:
    """Turn SET_POSITION_TARGET_LOCAL_NED into a local-NED setpoint.

    Body frames are rotated by yaw only (the kinematic vehicle has no roll or pitch, so this is
    also PX4's full-attitude rotation here); body-frame positions are offsets from the vehicle.
    Raises SetpointError when a used field is not finite or nothing is controlled.
    """
    mask = int(msg.type_mask)
    pos = np.array(
        [
            msg.x if not mask & TM_X else math.nan,
            msg.y if not mask & TM_Y else math.nan,
            msg.z if not mask & TM_Z else math.nan,
        ],
        dtype=float,
    )
    vel = np.array(
        [
            msg.vx if not mask & TM_VX else math.nan,
            msg.vy if not mask & TM_VY else math.nan,
            msg.vz if not mask & TM_VZ else math.nan,
        ],
        dtype=float,
    )
    yaw = float(msg.yaw) if not mask & TM_YAW else math.nan
    yaw_rate = float(msg.yaw_rate) if not mask & TM_YAW_RATE else math.nan
    used = [
        *(
            v
            for v, bit in zip((msg.x, msg.y, msg.z), (TM_X, TM_Y, TM_Z), strict=True)
            if not mask & bit
        ),
        *(
            v
            for v, bit in zip((msg.vx, msg.vy, msg.vz), (TM_VX, TM_VY, TM_VZ), strict=True)
            if not mask & bit
        ),
        *([msg.yaw] if not mask & TM_YAW else []),
        *([msg.yaw_rate] if not mask & TM_YAW_RATE else []),
    ]
    if not used:
        raise SetpointError("type_mask ignores every position, velocity and yaw field")
    if not all(math.isfinite(float(v)) for v in used):
        raise SetpointError("non-finite value in a used setpoint field")
    if any(abs(float(v)) > 1e4 for v in used):
        raise SetpointError("setpoint value out of range")
    frame = int(msg.coordinate_frame)
    if frame in body_frames:
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        if np.any(np.isfinite(vel)):
            vel = rot @ np.nan_to_num(vel) + np.where(np.isfinite(vel), 0.0, math.nan)
        if np.any(np.isfinite(pos)):
            offset = rot @ np.nan_to_num(pos)
            pos = np.where(np.isfinite(pos), position_ned_m + offset, math.nan)
        if math.isfinite(yaw):
            yaw = yaw_rad + yaw
    return PositionSetpoint(now_s, pos, vel, yaw, yaw_rate, frame)


def wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def limit_velocity(
    vel_ned: np.ndarray, max_xy_m_s: float, max_up_m_s: float, max_down_m_s: float
) -> np.ndarray:
    """Clip a velocity to an autopilot's horizontal norm and vertical limits."""
    out = np.array(vel_ned, dtype=float)
    norm = float(np.hypot(out[0], out[1]))
    if norm > max_xy_m_s > 0.0:
        out[:2] *= max_xy_m_s / norm
    out[2] = float(np.clip(out[2], -max_up_m_s, max_down_m_s))
    return out


@dataclass
class AutopilotStats:
    """Counters over all links, plus content-level rejections."""

    rejected_messages: int = 0
    ignored_setpoints: int = 0
    commands: int = 0


# Default stream sets: message name -> rate in Hz. PX4 "onboard" follows REFERENCE.md.
STREAM_PROFILES: dict[str, dict[str, float]] = {
    "onboard": {
        "HEARTBEAT": 1.0,
        "ATTITUDE": 100.0,
        "LOCAL_POSITION_NED": 30.0,
        "GLOBAL_POSITION_INT": 50.0,
        "GPS_RAW_INT": 5.0,
        "SYS_STATUS": 5.0,
        "EXTENDED_SYS_STATE": 5.0,
        "ALTITUDE": 10.0,
        "VFR_HUD": 10.0,
        "HOME_POSITION": 0.5,
        "BATTERY_STATUS": 0.5,
        "ESTIMATOR_STATUS": 1.0,
        "NAMED_VALUE_INT": 1.0,
    },
    "normal": {
        "HEARTBEAT": 1.0,
        "ATTITUDE": 20.0,
        "LOCAL_POSITION_NED": 1.0,
        "GLOBAL_POSITION_INT": 5.0,
        "GPS_RAW_INT": 1.0,
        "SYS_STATUS": 1.0,
        "EXTENDED_SYS_STATE": 1.0,
        "ALTITUDE": 1.0,
        "VFR_HUD": 4.0,
        "HOME_POSITION": 0.5,
        "BATTERY_STATUS": 0.5,
        "NAMED_VALUE_INT": 1.0,
    },
    # Stock ArduCopter on a port nobody configured (MAVn stream rates 0, SERIAL0 in SITL):
    # HEARTBEAT and SYS_STATUS only. A companion must ask for the rest.
    "ardupilot": {
        "HEARTBEAT": 1.0,
        "SYS_STATUS": 1.0,
    },
    # What a GCS gets from ArduCopter once it has asked (REQUEST_DATA_STREAM), as MAVProxy
    # and QGroundControl do on connecting.
    "ardupilot_gcs": {
        "HEARTBEAT": 1.0,
        "ATTITUDE": 10.0,
        "LOCAL_POSITION_NED": 10.0,
        "GLOBAL_POSITION_INT": 10.0,
        "GPS_RAW_INT": 2.0,
        "SYS_STATUS": 2.0,
        "EXTENDED_SYS_STATE": 2.0,
        "VFR_HUD": 4.0,
        "HOME_POSITION": 0.2,
        "BATTERY_STATUS": 1.0,
        "NAMED_VALUE_INT": 1.0,
    },
}

# ArduPilot REQUEST_DATA_STREAM groups (MAV_DATA_STREAM) -> messages.
DATA_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE"),
    M.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    M.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    M.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS",),
    M.MAV_DATA_STREAM_RC_CHANNELS: ("RC_CHANNELS",),
}

MSG_IDS = {
    name: getattr(M, f"MAVLINK_MSG_ID_{name}")
    for name in (
        "HEARTBEAT",
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "GPS_RAW_INT",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "ALTITUDE",
        "VFR_HUD",
        "HOME_POSITION",
        "BATTERY_STATUS",
        "NAMED_VALUE_INT",
        "AUTOPILOT_VERSION",
        "ESTIMATOR_STATUS",
        "EKF_STATUS_REPORT",
        "RC_CHANNELS",
    )
}
MSG_NAMES = {v: k for k, v in MSG_IDS.items()}


class _LinkStreams:
    """Per-link telemetry schedule: message name -> (interval_s, next_due_s)."""

    def __init__(self, rates_hz: dict[str, float]) -> None:
        self.defaults = dict(rates_hz)
        self.interval: dict[str, float] = {k: 1.0 / v for k, v in rates_hz.items() if v > 0.0}
        self.next_due: dict[str, float] = {}

    def set_rate(self, name: str, interval_s: float | None) -> None:
        """interval None: disable; the value is seconds between messages."""
        if interval_s is None:
            self.interval.pop(name, None)
        else:
            self.interval[name] = interval_s
        self.next_due.pop(name, None)

    def reset_default(self, name: str) -> None:
        rate = self.defaults.get(name, 0.0)
        self.set_rate(name, 1.0 / rate if rate > 0 else None)

    def due(self, now_s: float) -> list[str]:
        out = []
        for name, interval in self.interval.items():
            nxt = self.next_due.get(name)
            if nxt is None or now_s >= nxt:
                out.append(name)
                # Catch up at most one period: a late tick must not cause a burst.
                base = now_s if nxt is None or now_s - nxt > interval else nxt
                self.next_due[name] = base + interval
        return out


class EmulatedAutopilot:
    """Common behaviour; subclasses set the identity and the mode machine."""

    autopilot_type: int = M.MAV_AUTOPILOT_GENERIC
    vehicle_type: int = M.MAV_TYPE_QUADROTOR
    default_profile: str = "normal"
    # PX4 publishes every COMMAND_ACK on every MAVLink instance (addressed to the sender);
    # ArduPilot answers on the channel the command came in on.
    ack_on_every_link: bool = False

    def __init__(
        self,
        vehicle: VehicleLike,
        links: Sequence[Link],
        params: ParamStore,
        *,
        system_id: int = 1,
        component_id: int = 1,
        home: GeoHome | None = None,
        ready_delay_s: float = 1.0,
        boot_time_s: float | None = None,
        origin_offset_ned: Sequence[float] = (0.0, 0.0, 0.0),
        recorder: FlightRecorder | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.links = list(links)
        self.params = params
        self.system_id = system_id
        self.component_id = component_id
        self.geo_home = home or GeoHome()
        self.ready_delay_s = ready_delay_s
        self.boot_time_s = boot_time_s
        self.stats = AutopilotStats()
        self.armed = False
        self.recorder = recorder
        # Home = where the vehicle started. The local frame's origin (the EKF origin) is set
        # at power-on and need not be home: PX4's home sits wherever the estimate was at
        # arming. `origin_offset_ned` puts the origin that far from home (world NED), so
        # that altitudes "above the origin" and "above home" differ, as on a real vehicle.
        self.home_ned = np.array(vehicle.state.position_ned, dtype=float)
        self.origin_ned = self.home_ned + np.asarray(origin_offset_ned, dtype=float)
        if signing_key is not None:
            for index, link in enumerate(self.links):
                link.enable_signing(
                    signing_key, link_id=index, accept_unsigned=self.accepts_unsigned(index)
                )
        self._last_now_s = 0.0
        self._recorded_mode: int | None = None
        self._recorded_armed = False
        self._fuzz: FuzzSender | None = None
        self.fuzz_sent: dict[str, int] = {}
        self._streams = {id(link): self._make_streams(link) for link in self.links}
        self._tick_cache: dict[str, list[Msg]] = {}
        self._tick_cache_time: float | None = None
        self._text_last: dict[str, float] = {}
        self.peer_heartbeats: dict[tuple[int, int], float] = {}
        self.manual_control: tuple[float, float, float, float, float] | None = None
        self.rc_override: tuple[float, list[int]] | None = None  # (time, 18 channels; 0: none)
        self._generators: dict[str, Callable[[float], list[Msg]]] = {
            "HEARTBEAT": lambda t: [self._heartbeat()],
            "ATTITUDE": lambda t: [self._attitude(t)],
            "LOCAL_POSITION_NED": lambda t: [self._local_position(t)],
            "GLOBAL_POSITION_INT": lambda t: [self._global_position(t)],
            "GPS_RAW_INT": lambda t: [self._gps_raw(t)],
            "SYS_STATUS": lambda t: [self._sys_status(t)],
            "EXTENDED_SYS_STATE": lambda t: [self._extended_sys_state()],
            "ALTITUDE": lambda t: [self._altitude(t)],
            "VFR_HUD": lambda t: [self._vfr_hud()],
            "HOME_POSITION": lambda t: [self._home_position(t)],
            "BATTERY_STATUS": lambda t: [self._battery_status(t)],
            "ESTIMATOR_STATUS": self._estimator_status,
            "EKF_STATUS_REPORT": self._ekf_status_report,
            "NAMED_VALUE_INT": self._debug_counters,
            "AUTOPILOT_VERSION": lambda t: [self.autopilot_version()],
            "RC_CHANNELS": self._rc_channels,
        }

    # ------------------------------------------------------------------ subclass hooks
    def custom_mode(self) -> int:
        raise NotImplementedError

    def base_mode(self) -> int:
        raise NotImplementedError

    def system_status(self) -> int:
        return M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY

    def landed_state(self) -> int:
        raise NotImplementedError

    def autopilot_version(self) -> Msg:
        raise NotImplementedError

    def handle_setpoint(self, msg: Msg, link: Link, now_s: float) -> None:
        raise NotImplementedError

    def handle_set_mode(self, msg: Msg, link: Link, now_s: float) -> None:
        raise NotImplementedError

    def handle_command(self, cmd: int, p: list[float], link: Link, now_s: float) -> int | None:
        """Vehicle-specific commands; return a MAV_RESULT, or None if not handled."""
        return None

    def control(self, now_s: float) -> tuple[np.ndarray, float]:
        """The (velocity NED, yaw rate) the vehicle should track now; runs the mode machine."""
        raise NotImplementedError

    def on_param_changed(self, name: str, now_s: float) -> None:
        """Hook for parameters whose change has side effects."""
        if name == "SIM_MAV_FUZZ" and self.params.get_int(name) > 0:
            self._fuzz = FuzzSender(self, self.params.get_int(name), seed=int(now_s * 1000))
            self.params.set(name, 0)

    def accepts_unsigned(self, link_index: int) -> Callable[[int], bool] | None:
        """With signing on, which unsigned messages a link still takes (None: none). Both
        autopilots take RADIO_STATUS unsigned (a radio cannot sign)."""
        return lambda msg_id: msg_id == M.MAVLINK_MSG_ID_RADIO_STATUS

    def position_valid(self, now_s: float) -> bool:
        """Whether the estimator has a local position (its flags say so)."""
        return self.is_ready(now_s)

    def local_position_streamed(self, now_s: float) -> bool:
        """Whether LOCAL_POSITION_NED goes out now: while there is a position, unless the
        emulator-only SIM_MAV_LPOS is 0 (the stream stops, heartbeats go on)."""
        return self.position_valid(now_s) and self.params.get_int("SIM_MAV_LPOS") != 0

    def published_position_error(self, now_s: float) -> np.ndarray:
        """What the estimate is off by (dead reckoning without GPS); zero by default."""
        return np.zeros(3)

    def estimator_flags(self, now_s: float) -> int:
        """ESTIMATOR_STATUS_FLAGS / EKF_STATUS_FLAGS (the same low bits) for the estimate now."""
        if not self.is_ready(now_s):
            return M.ESTIMATOR_ATTITUDE
        flags = (
            M.ESTIMATOR_ATTITUDE
            | M.ESTIMATOR_VELOCITY_VERT
            | M.ESTIMATOR_POS_VERT_ABS
            | M.ESTIMATOR_POS_VERT_AGL
        )
        if self.position_valid(now_s):
            flags |= (
                M.ESTIMATOR_VELOCITY_HORIZ
                | M.ESTIMATOR_POS_HORIZ_REL
                | M.ESTIMATOR_PRED_POS_HORIZ_REL
            )
        if self.gps_fix(now_s):
            flags |= M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_PRED_POS_HORIZ_ABS
        return flags

    def gps_fix(self, now_s: float) -> bool:
        return self.is_ready(now_s)

    def home_position_local(self) -> np.ndarray:
        """What HOME_POSITION.x/y/z says (PX4: home in the local frame; ArduPilot: zeros)."""
        return self.home_local()

    def battery(self, now_s: float) -> tuple[float, float]:
        """(remaining %, voltage V) of the simulated battery."""
        return 100.0, 16.2

    # ------------------------------------------------------------------ runner entry points
    def poll_links(self, now_s: float) -> int:
        """Read and handle every pending message on every link; returns how many."""
        self._start_clock(now_s)
        count = 0
        for link in self.links:
            for msg in link.poll():
                count += 1
                try:
                    self.handle(msg, link, now_s)
                except Exception:  # a bug in one handler must not take the vehicle down
                    self.stats.rejected_messages += 1
                    link.stats.rejected_messages += 1
                    log.exception("error handling %s on %s", msg.get_type(), link.name)
                self._forward(msg, link)
        return count

    def _forward(self, msg: Msg, origin: Link) -> None:
        """Route a message to the other links unless it was for this autopilot alone, as PX4
        (MAV_x_FORWARD, on for the SITL links) and ArduPilot's router do: a companion's
        STATUSTEXT reaches the GCS, a GCS command for the companion reaches the companion."""
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if target_system == self.system_id and target_component == self.component_id:
            return
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK"):
            # For the fault and operator tests: when a command for someone else passed here.
            self.record(
                "forwarded",
                self._last_now_s,
                type=msg.get_type(),
                src=[msg.get_srcSystem(), msg.get_srcComponent()],
                target=[target_system, target_component],
                command=int(msg.command),
                **({"result": int(msg.result)} if msg.get_type() == "COMMAND_ACK" else {}),
            )
        raw = msg.get_msgbuf()
        for link in self.links:
            if link is not origin and link.has_peer:
                link.send_raw(raw)

    def update(self, now_s: float) -> None:
        """Run modes and failsafes, and hand the resulting velocity target to the vehicle."""
        self._start_clock(now_s)
        vel, yaw_rate = self.control(now_s)
        if not all(math.isfinite(v) for v in (*vel, yaw_rate)):  # never feed NaN downstream
            log.error("non-finite control output %s %s; holding", vel, yaw_rate)
            vel, yaw_rate = np.zeros(3), 0.0
        gust = self.params.get("SIM_MAV_GUST") if "SIM_MAV_GUST" in self.params else 0.0
        if gust and not self.vehicle.state.on_ground:
            # Emulator-only: an eastward drift the velocity loop does not fight (a gust past
            # its authority, a weak motor), so the vehicle no longer follows its setpoints.
            vel = np.array([vel[0], vel[1] + gust, vel[2]])
        self.vehicle.set_velocity_target_ned(
            float(vel[0]), float(vel[1]), float(vel[2]), float(yaw_rate)
        )
        if self.recorder is not None:
            self._record_state(now_s)
        if self._fuzz is not None and self._fuzz.send_due(now_s):
            self._fuzz = None

    def _record_state(self, now_s: float) -> None:
        rec = self.recorder
        assert rec is not None
        mode = self.custom_mode()
        if mode != self._recorded_mode:
            rec.write("mode", now_s, mode=self.mode_name(), custom_mode=mode)
            self._recorded_mode = mode
        if self.armed != self._recorded_armed:
            rec.write("armed", now_s, armed=self.armed)
            self._recorded_armed = self.armed
        if rec.pose_due(now_s):
            st = self.vehicle.state
            rel = self.relative_to_home()
            rec.write(
                "pose",
                now_s,
                ned=[round(float(v), 3) for v in rel],
                vel=[round(float(v), 3) for v in st.velocity_ned],
                yaw=round(float(st.yaw_rad), 3),
                on_ground=bool(st.on_ground),
                battery=round(self.battery(now_s)[0], 1),
            )

    def mode_name(self) -> str:
        return str(self.custom_mode())

    def record(self, kind: str, now_s: float, **fields: object) -> None:
        if self.recorder is not None:
            self.recorder.write(kind, now_s, **fields)

    def send_due(self, now_s: float) -> None:
        """Send the telemetry due at now_s on every link."""
        self._start_clock(now_s)
        if self._tick_cache_time != now_s:
            self._tick_cache = {}
            self._tick_cache_time = now_s
        position_ok = self.local_position_streamed(now_s)
        for link in self.links:
            if not link.has_peer:
                continue
            for name in self._streams[id(link)].due(now_s):
                if name == "LOCAL_POSITION_NED" and not position_ok:
                    continue  # both autopilots stop it when the estimator has no position
                for msg in self._message(name, now_s):
                    link.send(msg)

    def close(self) -> None:
        for link in self.links:
            link.close()
        if self.recorder is not None:
            self.recorder.close()

    # ------------------------------------------------------------------ dispatch
    def handle(self, msg: Msg, link: Link, now_s: float) -> None:
        """Handle one received message (already parsed and CRC-checked)."""
        self._start_clock(now_s)
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self.peer_heartbeats[(msg.get_srcSystem(), msg.get_srcComponent())] = now_s
            if msg.type == M.MAV_TYPE_GCS:
                link.last_gcs_heartbeat_s = now_s
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_me(msg.target_system):
                self.record(
                    "setpoint",
                    now_s,
                    link=link.name,
                    src=[msg.get_srcSystem(), msg.get_srcComponent()],
                    frame=int(msg.coordinate_frame),
                    mask=int(msg.type_mask),
                    v=[float(msg.vx), float(msg.vy), float(msg.vz)],
                    yaw_rate=float(msg.yaw_rate),
                    signed=msg.get_signed(),
                )
                self.handle_setpoint(msg, link, now_s)
        elif mtype == "STATUSTEXT":
            self.record(
                "statustext",
                now_s,
                link=link.name,
                src=[msg.get_srcSystem(), msg.get_srcComponent()],
                severity=int(msg.severity),
                text=str(msg.text),
            )
        elif mtype == "COMMAND_LONG":
            if self._for_me(msg.target_system, msg.target_component):
                params = [
                    msg.param1, msg.param2, msg.param3, msg.param4,
                    msg.param5, msg.param6, msg.param7,
                ]  # fmt: skip
                self._command(msg, int(msg.command), params, link, now_s)
        elif mtype == "COMMAND_INT":
            if self._for_me(msg.target_system, msg.target_component):
                params = [
                    msg.param1, msg.param2, msg.param3, msg.param4,
                    float(msg.x), float(msg.y), msg.z,
                ]  # fmt: skip
                self._command(msg, int(msg.command), params, link, now_s)
        elif mtype == "SET_MODE":
            if self._for_me(msg.target_system):
                self.handle_set_mode(msg, link, now_s)
        elif mtype == "PARAM_REQUEST_LIST":
            if self._for_me(msg.target_system, msg.target_component):
                for name in self.params.names():
                    link.send(self._param_value(name))
        elif mtype == "PARAM_REQUEST_READ":
            if self._for_me(msg.target_system, msg.target_component):
                self._param_read(msg, link)
        elif mtype == "PARAM_SET":
            if self._for_me(msg.target_system, msg.target_component):
                self._param_set(msg, link, now_s)
        elif mtype == "REQUEST_DATA_STREAM":
            if self._for_me(msg.target_system, msg.target_component):
                self._request_data_stream(msg, link)
        elif mtype == "TIMESYNC":
            if msg.tc1 == 0:
                link.send(M.MAVLink_timesync_message(int(now_s * 1e9), msg.ts1))
        elif mtype == "RC_CHANNELS_OVERRIDE":
            if self._for_me(msg.target_system, msg.target_component):
                # Sticks as a GCS overrides them (MAVProxy's rc, a joystick in QGC): channels
                # 1-4 as roll, pitch, throttle, yaw, 1000-2000 us, kept as MANUAL_CONTROL.
                self._note_rc_override(msg, now_s)
                raw = (msg.chan2_raw, msg.chan1_raw, msg.chan3_raw, msg.chan4_raw)
                if all(900 <= v <= 2100 for v in raw):
                    pitch, roll, throttle, yaw = ((v - 1500) * 2 for v in raw)
                    self.manual_control = (now_s, -pitch, roll, (throttle + 1000) / 2, yaw)
        elif mtype == "MANUAL_CONTROL":
            if self._for_me(msg.target):
                vals = (msg.x, msg.y, msg.z, msg.r)
                if all(-1000 <= v <= 1000 for v in vals):
                    self.manual_control = (now_s, *(float(v) for v in vals))
                else:
                    self._reject(link, "MANUAL_CONTROL out of range")
        elif mtype == "MISSION_REQUEST_LIST":
            if self._for_me(msg.target_system, msg.target_component):
                link.send(
                    M.MAVLink_mission_count_message(
                        msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
                    )
                )

    # RC: what the sticks read with no pilot (None: no receiver, so no RC_CHANNELS at all),
    # and how long an RC_CHANNELS_OVERRIDE channel holds without being resent.
    rc_idle_us: tuple[int, ...] | None = None
    rc_override_timeout_s = 3.0

    def _note_rc_override(self, msg: Msg, now_s: float) -> None:
        """RC_CHANNELS_OVERRIDE: per MAVLink, 0 and UINT16_MAX leave a channel as it was
        (0 releases it to the radio); channels 9-18 use 0 / UINT16_MAX-1 the other way round."""
        old = self.rc_override[1] if self.rc_override is not None else [0] * 18
        new = list(old)
        for i in range(18):
            v = int(getattr(msg, f"chan{i + 1}_raw", 0))
            if i < 8:
                if v == 0:
                    new[i] = 0
                elif v != 0xFFFF:
                    new[i] = v
            elif v not in (0, 0xFFFE):
                new[i] = v if v != 0xFFFF else 0
        self.rc_override = (now_s, new)

    def rc_channels_us(self, now_s: float) -> list[int] | None:
        """The 18 channel values the receiver reads now (0: not present), None: no RC."""
        idle = self.rc_idle_us
        override = self.rc_override
        if override is not None and now_s - override[0] > self.rc_override_timeout_s:
            override = self.rc_override = None
        if idle is None and override is None:
            return None
        base = list(idle or (1500,) * 8) + [0] * (18 - len(idle or (1500,) * 8))
        if override is not None:
            base = [o if 900 <= o <= 2100 else b for o, b in zip(override[1], base, strict=True)]
        return base

    def _rc_channels(self, now_s: float) -> list[Msg]:
        channels = self.rc_channels_us(now_s)
        if channels is None:
            return []
        count = max((i + 1 for i, v in enumerate(channels) if v), default=0)
        raw = [v if v else 0xFFFF for v in channels]
        return [M.MAVLink_rc_channels_message(self.time_boot_ms(now_s), count, *raw, 255)]

    def _for_me(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.system_id):
            return False
        return target_component is None or target_component in (0, self.component_id)

    def _reject(self, link: Link, why: str) -> None:
        self.stats.rejected_messages += 1
        link.stats.rejected_messages += 1
        log.info("%s: rejected message: %s", link.name, why)
        self.record("rejected", self._last_now_s, link=link.name, why=why)

    # ------------------------------------------------------------------ commands
    def _command(self, msg: Msg, cmd: int, p: list[float], link: Link, now_s: float) -> None:
        self.stats.commands += 1
        try:
            result = self._common_command(cmd, p, link, now_s)
            if result is None:
                result = self.handle_command(cmd, p, link, now_s)
        except (ValueError, OverflowError) as exc:  # e.g. int(NaN) from a bad param
            log.info("command %d with bad params %s: %s", cmd, p, exc)
            self._reject(link, f"command {cmd}: bad params")
            result = DENIED
        if result is None:
            result = UNSUPPORTED
        self.record(
            "command",
            now_s,
            link=link.name,
            src=[msg.get_srcSystem(), msg.get_srcComponent()],
            command=cmd,
            params=[float(v) if math.isfinite(v) else str(v) for v in p],
            result=int(result),
        )
        ack = M.MAVLink_command_ack_message(
            cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        for out in self.links if self.ack_on_every_link else [link]:
            out.send(ack)

    def _common_command(self, cmd: int, p: list[float], link: Link, now_s: float) -> int | None:
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p[0]), p, link, now_s)
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if p[0] != 1:
                return DENIED
            link.send(self.autopilot_version())
            return ACCEPTED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if self.params.get_int("SIM_MAV_NOINT"):
                return UNSUPPORTED  # emulator-only: firmware that streams what it likes
            return self._set_message_interval(int(p[0]), p[1], link)
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = MSG_NAMES.get(int(p[0]))
            if name is None:
                return DENIED
            interval = self._streams[id(link)].interval.get(name)
            us = -1 if interval is None else int(interval * 1e6)
            link.send(M.MAVLink_message_interval_message(int(p[0]), us))
            return ACCEPTED
        return None

    def _request_message(self, msg_id: int, p: list[float], link: Link, now_s: float) -> int:
        if msg_id == M.MAVLINK_MSG_ID_PARAM_VALUE:
            name = self.params.name_at(int(p[1]))
            if name is None:
                return DENIED
            link.send(self._param_value(name))
            return ACCEPTED
        name = MSG_NAMES.get(msg_id)
        if name is None:
            return UNSUPPORTED
        for m in self._message(name, now_s):
            link.send(m)
        return ACCEPTED

    def _set_message_interval(self, msg_id: int, interval_us: float, link: Link) -> int:
        name = MSG_NAMES.get(msg_id)
        if name is None or not math.isfinite(interval_us):
            return DENIED
        streams = self._streams[id(link)]
        if interval_us == 0:
            streams.reset_default(name)
        elif interval_us < 0:
            streams.set_rate(name, None)
        else:
            streams.set_rate(name, max(interval_us * 1e-6, 0.005))  # at most 200 Hz
        return ACCEPTED

    def _request_data_stream(self, msg: Msg, link: Link) -> None:
        if self.params.get_int("SIM_MAV_NOINT"):
            return
        ids = DATA_STREAM_GROUPS.keys() if msg.req_stream_id == 0 else [msg.req_stream_id]
        streams = self._streams[id(link)]
        for sid in ids:
            for name in DATA_STREAM_GROUPS.get(sid, ()):
                if msg.start_stop and msg.req_message_rate > 0:
                    streams.set_rate(name, 1.0 / msg.req_message_rate)
                else:
                    streams.set_rate(name, None)

    # ------------------------------------------------------------------ params
    def _param_value(self, name: str) -> Msg:
        value, ptype = self.params.wire_value(name)
        return M.MAVLink_param_value_message(
            name.encode(), value, ptype, len(self.params), self.params.index(name)
        )

    def _param_read(self, msg: Msg, link: Link) -> None:
        if msg.param_index >= 0:
            name = self.params.name_at(msg.param_index)
        else:
            name = msg.param_id if msg.param_id in self.params else None
        if name is not None:
            link.send(self._param_value(name))

    def _param_set(self, msg: Msg, link: Link, now_s: float) -> None:
        name = msg.param_id
        if name not in self.params:
            self._reject(link, f"PARAM_SET of unknown parameter {name!r}")
            return
        try:
            self.params.set_from_wire(name, msg.param_value, msg.param_type)
        except ParamError as exc:
            self._reject(link, str(exc))
            self.send_statustext(SEV_WARNING, f"Param {name} rejected", link=link)
            link.send(self._param_value(name))  # reply with the value kept
            return
        log.info("param %s = %s", name, self.params.get(name))
        self.on_param_changed(name, now_s)
        reply = self._param_value(name)
        for out in self.links:  # autopilots broadcast a changed value on every link
            out.send(reply)

    # ------------------------------------------------------------------ statustext
    def send_statustext(
        self,
        severity: int,
        text: str,
        *,
        link: Link | None = None,
        throttle_key: str | None = None,
        now_s: float | None = None,
        min_interval_s: float = 1.0,
    ) -> None:
        if throttle_key is not None and now_s is not None:
            last = self._text_last.get(throttle_key)
            if last is not None and now_s - last < min_interval_s:
                return
            self._text_last[throttle_key] = now_s
        log.info("STATUSTEXT[%d] %s", severity, text)
        self.record("statustext_out", now_s if now_s is not None else -1.0, text=text)
        msg = M.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0)
        for out in [link] if link is not None else self.links:
            if self.statustext_to(out):
                out.send(msg)

    def statustext_to(self, link: Link) -> bool:
        """Whether STATUSTEXT goes out on `link` (PX4: only where a GCS heartbeat arrived)."""
        return True

    # ------------------------------------------------------------------ state helpers
    def _start_clock(self, now_s: float) -> None:
        self._last_now_s = now_s
        if self.boot_time_s is None:
            self.boot_time_s = now_s

    def time_boot_ms(self, now_s: float) -> int:
        return max(0, int((now_s - (self.boot_time_s or now_s)) * 1000.0)) & 0xFFFFFFFF

    def is_ready(self, now_s: float) -> bool:
        """EKF/GPS ready (home set): arming and position modes need it."""
        return now_s - (self.boot_time_s or now_s) >= self.ready_delay_s

    def local_position(self) -> np.ndarray:
        """Position in the local frame: relative to the EKF origin (not necessarily home)."""
        return np.asarray(self.vehicle.state.position_ned, dtype=float) - self.origin_ned

    def home_local(self) -> np.ndarray:
        """Home in the local frame."""
        return self.home_ned - self.origin_ned

    def relative_to_home(self) -> np.ndarray:
        return np.asarray(self.vehicle.state.position_ned, dtype=float) - self.home_ned

    def altitude_above_home(self) -> float:
        return float(-self.relative_to_home()[2])

    def manual_input(self, now_s: float, timeout_s: float = 0.5) -> tuple[float, ...] | None:
        """Latest MANUAL_CONTROL as fractions (x, y, z, r) in [-1, 1] (z: 0.5 = centre)."""
        if self.manual_control is None or now_s - self.manual_control[0] > timeout_s:
            return None
        _, x, y, z, r = self.manual_control
        return x / 1000.0, y / 1000.0, z / 1000.0, r / 1000.0

    def hold_velocity(
        self, target_local_ned: np.ndarray, max_xy_m_s: float, max_up: float, max_down: float
    ) -> np.ndarray:
        """P position controller (what a position-hold mode looks like from outside)."""
        err = target_local_ned - self.local_position()
        return limit_velocity(1.0 * err, max_xy_m_s, max_up, max_down)

    def rtl_velocity(
        self,
        return_alt_m: float,
        max_xy: float,
        max_up: float,
        max_dn: float,
        land_velocity: Callable[[np.ndarray], np.ndarray],
    ) -> np.ndarray:
        """Return-to-launch as both autopilots fly it: climb to the return altitude, fly home
        at it, then land with the autopilot's own landing law (phase in ``self._rtl_phase``)."""
        pos, home = self.local_position(), self.home_local()
        alt = self.altitude_above_home()
        return_down = home[2] - max(alt, return_alt_m)
        if self._rtl_phase == "climb":
            if alt >= return_alt_m - 0.2:
                self._rtl_phase = "return"
            target = np.array([pos[0], pos[1], return_down])
            return self.hold_velocity(target, max_xy, max_up, max_dn)
        if self._rtl_phase == "return":
            if float(np.hypot(pos[0] - home[0], pos[1] - home[1])) < 0.3:
                self._rtl_phase = "land"
            target = np.array([home[0], home[1], return_down])
            return self.hold_velocity(target, max_xy, max_up, max_dn)
        return land_velocity(np.array([home[0], home[1], pos[2]]))

    def version_message(
        self,
        extra_capabilities: int,
        version: tuple[int, int, int],
        middleware_sw_version: int,
        vendor_id: int,
        product_id: int,
        uid: int,
    ) -> Msg:
        """AUTOPILOT_VERSION with the capabilities both autopilots declare plus their own."""
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
            | extra_capabilities
        )
        major, minor, patch = version
        sw = (major << 24) | (minor << 16) | (patch << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
        middleware = sw if middleware_sw_version < 0 else middleware_sw_version
        return M.MAVLink_autopilot_version_message(
            caps, sw, middleware, 0, 0, list(b"vlflysim"), [0] * 8, [0] * 8,
            vendor_id, product_id, uid, [0] * 18,
        )  # fmt: skip

    def yaw_rate_towards(self, yaw_target_rad: float, max_rate: float = 1.0) -> float:
        err = wrap_pi(yaw_target_rad - float(self.vehicle.state.yaw_rad))
        return float(np.clip(2.0 * err, -max_rate, max_rate))

    def stopping_point(self) -> np.ndarray:
        """Where a hold entered now would settle (a brief brake, not a snap back)."""
        vel = np.asarray(self.vehicle.state.velocity_ned, dtype=float)
        return self.local_position() + 0.3 * vel

    # ------------------------------------------------------------------ telemetry
    def _message(self, name: str, now_s: float) -> list[Msg]:
        cached = self._tick_cache.get(name) if self._tick_cache_time == now_s else None
        if cached is None:
            cached = self._generators[name](now_s)
            if self._tick_cache_time == now_s:
                self._tick_cache[name] = cached
        return cached

    def _make_streams(self, link: Link) -> _LinkStreams:
        profile = link.profile if link.profile in STREAM_PROFILES else self.default_profile
        return _LinkStreams(STREAM_PROFILES[profile])

    def _heartbeat(self) -> Msg:
        return M.MAVLink_heartbeat_message(
            self.vehicle_type,
            self.autopilot_type,
            self.base_mode(),
            self.custom_mode(),
            self.system_status(),
            3,
        )

    def _geodetic(self) -> tuple[float, float, float]:
        """Flat-earth lat/lon/alt of the vehicle around the fake home (fine for a room)."""
        north, east, down = self.relative_to_home()
        lat = self.geo_home.lat_deg + math.degrees(north / EARTH_RADIUS_M)
        lon = self.geo_home.lon_deg + math.degrees(
            east / (EARTH_RADIUS_M * math.cos(math.radians(self.geo_home.lat_deg)))
        )
        return lat, lon, self.geo_home.alt_amsl_m - down

    def _attitude(self, now_s: float) -> Msg:
        st = self.vehicle.state
        return M.MAVLink_attitude_message(
            self.time_boot_ms(now_s),
            0.0,
            0.0,
            float(st.yaw_rad),
            0.0,
            0.0,
            float(st.yaw_rate_rad_s),
        )

    def _local_position(self, now_s: float) -> Msg:
        pos = self.local_position() + self.published_position_error(now_s)
        vel = np.asarray(self.vehicle.state.velocity_ned, dtype=float)
        return M.MAVLink_local_position_ned_message(
            self.time_boot_ms(now_s), *(float(v) for v in pos), *(float(v) for v in vel)
        )

    def _global_position(self, now_s: float) -> Msg:
        lat, lon, alt = self._geodetic()
        vel = np.asarray(self.vehicle.state.velocity_ned, dtype=float)
        hdg = int(math.degrees(float(self.vehicle.state.yaw_rad)) % 360.0 * 100) % 36000
        return M.MAVLink_global_position_int_message(
            self.time_boot_ms(now_s),
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1000),
            int(self.altitude_above_home() * 1000),
            *(int(np.clip(v * 100, -32767, 32767)) for v in vel),
            hdg,
        )

    def _gps_raw(self, now_s: float) -> Msg:
        lat, lon, alt = self._geodetic()
        vel = np.asarray(self.vehicle.state.velocity_ned, dtype=float)
        ground = float(np.hypot(vel[0], vel[1]))
        cog = int(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100) if ground > 0.1 else 0
        fix = M.GPS_FIX_TYPE_3D_FIX if self.is_ready(now_s) else M.GPS_FIX_TYPE_NO_FIX
        return M.MAVLink_gps_raw_int_message(
            int((now_s - (self.boot_time_s or now_s)) * 1e6),
            fix,
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1000),
            80,
            120,
            int(ground * 100),
            cog,
            12 if fix == M.GPS_FIX_TYPE_3D_FIX else 0,
        )

    def _sys_status(self, now_s: float) -> Msg:
        sensors = (
            M.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | M.MAV_SYS_STATUS_AHRS
            | M.MAV_SYS_STATUS_PREARM_CHECK
        )
        healthy = (
            sensors
            if self.is_ready(now_s)
            else sensors & ~(M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_PREARM_CHECK)
        )
        drops = sum(link.stats.dropped for link in self.links)
        pct, volts = self.battery(now_s)
        return M.MAVLink_sys_status_message(
            sensors, sensors, healthy, 200, int(volts * 1000), 500, round(pct), 0,
            min(drops, 65535), 0, 0, 0, 0,
        )  # fmt: skip

    def _extended_sys_state(self) -> Msg:
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, self.landed_state())

    def _altitude(self, now_s: float) -> Msg:
        rel = self.altitude_above_home()
        amsl = self.geo_home.alt_amsl_m + rel
        return M.MAVLink_altitude_message(
            int((now_s - (self.boot_time_s or now_s)) * 1e6), amsl, amsl, rel, rel, math.nan, -1.0
        )

    def _vfr_hud(self) -> Msg:
        vel = np.asarray(self.vehicle.state.velocity_ned, dtype=float)
        ground = float(np.hypot(vel[0], vel[1]))
        hdg = int(math.degrees(float(self.vehicle.state.yaw_rad)) % 360.0)
        alt = self.geo_home.alt_amsl_m + self.altitude_above_home()
        return M.MAVLink_vfr_hud_message(
            ground, ground, hdg, 50 if self.armed else 0, alt, float(-vel[2])
        )

    def _home_position(self, now_s: float) -> Msg:
        h = self.geo_home
        x, y, z = (float(v) for v in self.home_position_local())
        return M.MAVLink_home_position_message(
            int(h.lat_deg * 1e7),
            int(h.lon_deg * 1e7),
            int(h.alt_amsl_m * 1000),
            x,
            y,
            z,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int((now_s - (self.boot_time_s or now_s)) * 1e6),
        )

    def _battery_status(self, now_s: float) -> Msg:
        pct, volts = self.battery(now_s)
        cell_mv = int(volts * 1000 / 4)
        return M.MAVLink_battery_status_message(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            2500,
            [cell_mv] * 4 + [65535] * 6,
            500,
            -1,
            -1,
            round(pct),
        )

    def _estimator_status(self, now_s: float) -> list[Msg]:
        flags = self.estimator_flags(now_s)
        usec = int((now_s - (self.boot_time_s or now_s)) * 1e6)
        return [
            M.MAVLink_estimator_status_message(usec, flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, 0.5, 0.8)
        ]

    def _ekf_status_report(self, now_s: float) -> list[Msg]:
        flags = self.estimator_flags(now_s)
        if not self.is_ready(now_s):
            flags |= M.EKF_CONST_POS_MODE  # no aiding yet: ArduPilot's EKF at boot
        return [M.MAVLink_ekf_status_report_message(flags, 0.05, 0.05, 0.05, 0.05, 0.0, 0.0)]

    def _debug_counters(self, now_s: float) -> list[Msg]:
        """Drop counters as NAMED_VALUE_INT (a debug channel tests and operators can read).

        BAD_ALL: malformed frames and unknown ids over all links; REJ_ALL: well-formed
        messages rejected for their content (NaN, bad frame, bad params).
        """
        t = self.time_boot_ms(now_s)
        bad = sum(link.stats.dropped for link in self.links)
        return [
            M.MAVLink_named_value_int_message(t, b"BAD_ALL", min(bad, 2**31 - 1)),
            M.MAVLink_named_value_int_message(
                t, b"REJ_ALL", min(self.stats.rejected_messages, 2**31 - 1)
            ),
        ]

    def stats_dict(self) -> dict:
        """All counters, for logs and the STATS line printed on exit."""
        return {
            "rejected_messages": self.stats.rejected_messages,
            "ignored_setpoints": self.stats.ignored_setpoints,
            "commands": self.stats.commands,
            "bad_packets": sum(link.stats.bad_packets for link in self.links),
            "unsigned_rejected": sum(link.stats.unsigned_rejected for link in self.links),
            "fuzz_sent": dict(self.fuzz_sent),
            "unknown_packets": sum(link.stats.unknown_packets for link in self.links),
            "links": {
                link.name: {
                    "port": link.local_port,
                    "rx": link.stats.rx_packets,
                    "tx": link.stats.tx_packets,
                    "bad": link.stats.bad_packets,
                    "unknown": link.stats.unknown_packets,
                    "rejected": link.stats.rejected_messages,
                    "unsigned_rejected": link.stats.unsigned_rejected,
                    "bad_reasons": dict(link.stats.bad_reasons),
                }
                for link in self.links
            },
        }
