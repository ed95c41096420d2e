"""Pose following: the camera rendered where a real SITL autopilot says the vehicle is.

PX4 users pair PX4 SITL with a renderer (Gazebo) so that a companion flies against the flight
stack it will fly on. Here the autopilot is external: a real PX4 (SIH) or ArduCopter SITL flies
its own physics; this side reads its pose over a MAVLink port of its own (PX4's SIH display
link on UDP 19410+N, an ArduCopter SERIALn, or a router), asks for LOCAL_POSITION_NED and
ATTITUDE at `rate_hz` (MAV_CMD_SET_MESSAGE_INTERVAL, repeated until they arrive at that rate:
stock ArduCopter sends nothing on a port until asked), puts the vehicle there in the layout,
checks it for contact and renders the egocentric camera at that pose.

Frames: the autopilot's local frame has its origin where its estimator started (about home),
north along true north. `PoseAnchor` maps it onto the layout: the first pose at rest is the
layout's start, and the autopilot's heading then is the layout's start yaw, so a companion
that reads the scene file's `local_frame_yaw_rad` knows where the goals are in its own frame.
The rendered pose is the autopilot's estimate (what it reports), not its physics' truth; in
SITL the two differ by the estimator's error (centimetres once it has settled).

Time: a frame carries the time of the pose it was rendered at, on this machine's clock.
`BootClock` maps the autopilot's time since boot to it (the least-delayed message in a sliding
window bounds the offset, as NTP's minimum-delay filter does), so the pose's age when its frame
is rendered is measured, not assumed. Written by hand: pymavlink parses messages but keeps no
pose, clock or stream bookkeeping; MAVSDK would own the link and hide the message times.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger("sitl.pose_follow")

MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_CAMERA = 100
MAV_TYPE_CAMERA = 30
MAV_AUTOPILOT_INVALID = 8
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_HIL_STATE_QUATERNION = 115
POSE_SOURCES = ("estimate", "truth")
EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial: flat-earth offsets over a room are exact enough


@dataclass(frozen=True)
class Pose:
    """One pose report, in the autopilot's local frame."""

    local_ned: tuple[float, float, float]
    velocity_ned: tuple[float, float, float]
    yaw_rad: float
    boot_time_s: float  # LOCAL_POSITION_NED.time_boot_ms, s
    wall_time_s: float  # the same instant on this machine's clock (`time.time()`), estimated
    received_wall_s: float  # when it arrived here


class BootClock:
    """The autopilot's time since boot -> this machine's wall clock.

    Every message's (arrival wall time - boot time) is the offset plus its transport delay; the
    smallest in a sliding window is the best bound on the offset. A window (not an all-time
    minimum) follows a simulation clock that runs at a slightly different rate, and a boot
    time that goes backwards (a reboot) starts afresh.
    """

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = window_s
        self._samples: deque[tuple[float, float]] = deque()  # (arrival wall s, offset s)
        self._last_boot_s = -math.inf

    def observe(self, boot_time_s: float, arrival_wall_s: float) -> float:
        """Record one message; returns its instant on the wall clock."""
        if boot_time_s < self._last_boot_s - 1.0:
            self._samples.clear()
        self._last_boot_s = boot_time_s
        offset = arrival_wall_s - boot_time_s
        samples = self._samples
        while samples and samples[-1][1] >= offset:  # a monotonic deque of window minima
            samples.pop()
        samples.append((arrival_wall_s, offset))
        while samples[0][0] < arrival_wall_s - self.window_s:
            samples.popleft()
        return boot_time_s + samples[0][1]


@dataclass(frozen=True)
class PoseAnchor:
    """The autopilot's local frame placed on the layout (see the module doc)."""

    local_origin_ned: tuple[float, float, float]  # the local pose taken as the layout's start
    start_ned: tuple[float, float, float]  # the layout's start in the world
    yaw_offset_rad: float  # world yaw = local yaw + this (also the local frame's world yaw)

    @classmethod
    def at_start(
        cls, pose: Pose, start_ned: tuple[float, float, float], start_yaw_rad: float
    ) -> PoseAnchor:
        offset = math.remainder(start_yaw_rad - pose.yaw_rad, 2 * math.pi)
        return cls(pose.local_ned, tuple(float(v) for v in start_ned), offset)  # type: ignore[arg-type]

    def _rotate(self, north: float, east: float) -> tuple[float, float]:
        c, s = math.cos(self.yaw_offset_rad), math.sin(self.yaw_offset_rad)
        return c * north - s * east, s * north + c * east

    def world_pose(self, pose: Pose) -> tuple[tuple[float, float, float], float]:
        """(world position NED, world yaw) of a local pose."""
        d = np.subtract(pose.local_ned, self.local_origin_ned)
        dn, de = self._rotate(float(d[0]), float(d[1]))
        n0, e0, d0 = self.start_ned
        yaw = math.remainder(pose.yaw_rad + self.yaw_offset_rad, 2 * math.pi)
        return (n0 + dn, e0 + de, d0 + float(d[2])), yaw

    def world_velocity(self, pose: Pose) -> tuple[float, float, float]:
        vn, ve = self._rotate(pose.velocity_ned[0], pose.velocity_ned[1])
        return vn, ve, pose.velocity_ned[2]


@dataclass
class PoseLinkStats:
    """What the link saw (the run summary's `pose_link`)."""

    positions: int = 0
    attitudes: int = 0
    truths: int = 0  # HIL_STATE_QUATERNION (the simulator's own state)
    bad_messages: int = 0  # malformed or undecodable: dropped and counted
    other_messages: int = 0
    interval_requests: int = 0
    interval_acks: dict[str, int] = field(default_factory=dict)  # message name -> MAV_RESULT
    autopilot_system: int | None = None

    def as_dict(self) -> dict[str, object]:
        return dict(vars(self))


class MavlinkPoseLink:
    """A background reader of an autopilot's pose (see the module doc).

    ``url`` is a pymavlink connection string: ``udpin:0.0.0.0:19417`` (PX4's SIH display link
    of instance 7 sends there), ``tcp:127.0.0.1:5832`` (an ArduCopter SERIALn), ...
    """

    def __init__(
        self,
        url: str,
        rate_hz: float = 50.0,
        source_system: int = 1,
        source_component: int = MAV_COMP_ID_CAMERA,
        request_period_s: float = 1.0,
        source: str = "estimate",
    ) -> None:
        from pymavlink import mavutil  # the simulator's link; imported when following

        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if source not in POSE_SOURCES:
            raise ValueError(f"pose source must be one of {POSE_SOURCES}, got {source!r}")
        self.source = source
        self._truth_origin: tuple[float, float, float] | None = None  # lat, lon (deg), alt (m)
        self.url, self.rate_hz = url, rate_hz
        self.request_period_s = request_period_s
        self.conn = mavutil.mavlink_connection(
            url,
            source_system=source_system,
            source_component=source_component,
            dialect="common",
            autoreconnect=True,
        )
        self.stats = PoseLinkStats()
        self.clock = BootClock()
        self._lock = threading.Lock()
        self._latest: Pose | None = None
        self._yaw: float | None = None
        self._new = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._recent: dict[int, deque[float]] = {
            MSG_LOCAL_POSITION_NED: deque(maxlen=64),
            MSG_ATTITUDE: deque(maxlen=64),
            MSG_HIL_STATE_QUATERNION: deque(maxlen=64),
        }
        self._thread = threading.Thread(target=self._run, name="pose-link", daemon=True)

    def start(self) -> MavlinkPoseLink:
        self._thread.start()
        return self

    def latest(self) -> Pose | None:
        with self._lock:
            return self._latest

    def wait_for_pose(self, timeout_s: float, newer_than: Pose | None = None) -> Pose | None:
        """The latest pose once there is one (newer than ``newer_than``), or None at timeout."""
        deadline = time.monotonic() + timeout_s
        with self._new:
            while self._latest is None or self._latest is newer_than:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._new.wait(left)
            return self._latest

    def measured_rate_hz(self, msg_id: int) -> float:
        """Arrival rate of a message over its last 64 arrivals (0 before two)."""
        times = self._recent[msg_id]
        if len(times) < 2 or times[-1] <= times[0]:
            return 0.0
        if time.monotonic() - times[-1] > 1.0:  # stopped arriving
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def close(self) -> None:
        self._stop.set()
        with self._new:
            self._new.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.conn.close()

    # --- the reader thread ----------------------------------------------------------------

    def _run(self) -> None:
        next_request = next_heartbeat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_heartbeat:
                next_heartbeat = now + 1.0
                self._send(
                    lambda m: m.heartbeat_send(MAV_TYPE_CAMERA, MAV_AUTOPILOT_INVALID, 0, 0, 0)
                )
            if now >= next_request and self.stats.autopilot_system is not None:
                next_request = now + self.request_period_s
                self._request_streams()
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except Exception as error:
                self.stats.bad_messages += 1
                log.debug("pose link: undecodable data dropped (%s)", error)
                continue
            if msg is not None:
                self._handle(msg)

    def _send(self, send) -> None:
        try:
            send(self.conn.mav)
        except OSError as error:  # udpin before the first datagram has no peer yet
            log.debug("pose link: cannot send yet (%s)", error)

    def _request_streams(self) -> None:
        """Ask again for each pose message that does not yet arrive at 80 % of the rate."""
        system = int(self.stats.autopilot_system or 1)
        wanted = (
            (MSG_HIL_STATE_QUATERNION,)
            if self.source == "truth"
            else (MSG_LOCAL_POSITION_NED, MSG_ATTITUDE)
        )
        for msg_id in wanted:
            if self.measured_rate_hz(msg_id) >= 0.8 * self.rate_hz:
                continue
            self.stats.interval_requests += 1
            self._send_interval_request(system, msg_id, 1e6 / self.rate_hz)

    def _send_interval_request(self, system: int, msg_id: int, interval_us: float) -> None:
        command = (MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(msg_id), interval_us, 0, 0, 0, 0, 0)
        self._send(lambda m: m.command_long_send(system, MAV_COMP_ID_AUTOPILOT1, *command))

    def _from_autopilot(self, msg) -> bool:
        if msg.get_srcComponent() != MAV_COMP_ID_AUTOPILOT1:
            return False
        if self.stats.autopilot_system is None:
            self.stats.autopilot_system = msg.get_srcSystem()
        return msg.get_srcSystem() == self.stats.autopilot_system

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.stats.bad_messages += 1
            return
        if not self._from_autopilot(msg):
            self.stats.other_messages += 1
            return
        now_mono, now_wall = time.monotonic(), time.time()
        if kind in ("ATTITUDE", "LOCAL_POSITION_NED") and self.source == "truth":
            self.stats.attitudes += kind == "ATTITUDE"
            self.stats.positions += kind == "LOCAL_POSITION_NED"
        elif kind == "ATTITUDE":
            self.stats.attitudes += 1
            self._recent[MSG_ATTITUDE].append(now_mono)
            if math.isfinite(msg.yaw):
                self._yaw = float(msg.yaw)
            self.clock.observe(msg.time_boot_ms / 1000.0, now_wall)
        elif kind == "LOCAL_POSITION_NED":
            self.stats.positions += 1
            self._recent[MSG_LOCAL_POSITION_NED].append(now_mono)
            values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            if self._yaw is None or not all(math.isfinite(v) for v in values):
                return
            boot_s = msg.time_boot_ms / 1000.0
            pose = Pose(
                (float(msg.x), float(msg.y), float(msg.z)),
                (float(msg.vx), float(msg.vy), float(msg.vz)),
                self._yaw,
                boot_s,
                self.clock.observe(boot_s, now_wall),
                now_wall,
            )
            with self._new:
                self._latest = pose
                self._new.notify_all()
        elif kind == "HIL_STATE_QUATERNION":
            self.stats.truths += 1
            self._recent[MSG_HIL_STATE_QUATERNION].append(now_mono)
            if self.source == "truth":
                self._handle_truth(msg, now_wall)
        elif kind == "COMMAND_ACK" and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            self.stats.interval_acks["SET_MESSAGE_INTERVAL"] = int(msg.result)
        else:
            self.stats.other_messages += 1

    def _handle_truth(self, msg, now_wall: float) -> None:
        """HIL_STATE_QUATERNION: the simulator's own state (PX4 SIH sends it on its display
        link), as metres north/east/down of its first position, and the yaw of its quaternion."""
        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
        q = msg.attitude_quaternion
        if not all(math.isfinite(v) for v in (lat, lon, alt, *q)):
            return
        if self._truth_origin is None:
            self._truth_origin = (lat, lon, alt)
        lat0, lon0, alt0 = self._truth_origin
        north = math.radians(lat - lat0) * EARTH_RADIUS_M
        east = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        w, x, y, z = (float(v) for v in q)
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        if msg.time_usec:
            boot_s = msg.time_usec / 1e6
            wall_s = self.clock.observe(boot_s, now_wall)
        else:  # PX4 SIH leaves time_usec 0: stamped on arrival (localhost: well under 1 ms)
            boot_s, wall_s = time.monotonic(), now_wall
        pose = Pose(
            (north, east, alt0 - alt),
            (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0),
            yaw,
            boot_s,
            wall_s,
            now_wall,
        )
        with self._new:
            self._latest = pose
            self._new.notify_all()


def percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None
