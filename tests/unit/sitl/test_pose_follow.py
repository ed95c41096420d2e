"""Pose following: the boot clock, the local frame on the layout, contacts at observed poses and
the pose link's reading of MAVLink (over real UDP, from a pymavlink peer)."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sitl.pose_follow import BootClock, MavlinkPoseLink, Pose, PoseAnchor
from sitl.world import World, generate_layout


def _pose(n: float, e: float, d: float, yaw: float, v=(0.0, 0.0, 0.0)) -> Pose:
    return Pose((n, e, d), v, yaw, 0.0, 0.0, 0.0)


def test_boot_clock_takes_the_least_delayed_message_in_its_window() -> None:
    clock = BootClock(window_s=5.0)
    offset = 1000.0  # wall = boot + 1000 s
    rng = np.random.default_rng(0)
    estimates = []
    for k in range(200):
        boot = 10.0 + 0.02 * k
        delay = 0.002 + float(rng.exponential(0.01))
        estimates.append(clock.observe(boot, boot + offset + delay) - boot)
    # After the first few messages, the estimate is the true offset plus the smallest delay.
    assert all(offset <= e <= offset + 0.01 for e in estimates[20:])


def test_boot_clock_starts_afresh_when_the_autopilot_reboots() -> None:
    clock = BootClock()
    clock.observe(100.0, 1100.0)
    # Rebooted: boot time back to 1 s; the old offset (1000 s) must not be kept.
    assert clock.observe(1.0, 1200.0) == pytest.approx(1200.0)


def test_boot_clock_forgets_offsets_older_than_its_window() -> None:
    clock = BootClock(window_s=1.0)
    clock.observe(0.0, 1000.0)  # offset 1000
    for k in range(1, 40):  # the autopilot's clock slips 50 ms: offsets now 1000.05
        clock.observe(0.1 * k, 1000.05 + 0.1 * k)
    assert clock.observe(4.0, 1004.05) == pytest.approx(1004.05)


def test_anchor_puts_the_first_pose_on_the_layout_start_and_turns_the_local_frame() -> None:
    # The autopilot booted at local (0.3, -0.2, 0.05) facing east; the layout starts at
    # (1, 2) facing north: the local frame is turned by -90 degrees onto the world.
    first = _pose(0.3, -0.2, 0.05, math.pi / 2)
    anchor = PoseAnchor.at_start(first, (1.0, 2.0, 0.0), 0.0)
    assert anchor.yaw_offset_rad == pytest.approx(-math.pi / 2)
    position, yaw = anchor.world_pose(first)
    assert position == pytest.approx((1.0, 2.0, 0.0)) and yaw == pytest.approx(0.0)
    # 2 m east and 1 m up in the autopilot's frame: straight ahead of the start, 1 m up.
    moved = _pose(0.3, 1.8, -0.95, math.pi / 2, v=(0.0, 1.0, 0.0))
    position, yaw = anchor.world_pose(moved)
    assert position == pytest.approx((3.0, 2.0, -1.0)) and yaw == pytest.approx(0.0)
    assert anchor.world_velocity(moved) == pytest.approx((1.0, 0.0, 0.0))


@pytest.mark.render
def test_follow_pose_counts_one_contact_event_and_never_moves_the_vehicle_back() -> None:
    layout = generate_layout("box", 3)
    box = layout.obstacles[0]
    with World("box", 3, camera=None, layout=layout) as world:
        assert not world.follow_pose(layout.start_ned, layout.start_yaw_rad, 0.0).collided
        inside = (box.north_m, box.east_m, -0.5)
        first = world.follow_pose(inside, 0.0, 1.0)
        again = world.follow_pose(inside, 0.0, 1.1)
        assert first.collided and first.new_collision and again.collided
        assert not again.new_collision and world.collisions == 1
        assert tuple(world.state.position_ned) == pytest.approx(inside)  # not undone
        world.follow_pose(layout.start_ned, 0.0, 2.0)
        assert world.follow_pose(inside, 0.0, 3.0).new_collision and world.collisions == 2


class _Autopilot:
    """A MAVLink peer that sends what an autopilot sends, over real UDP, and reads requests."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.0)
        self.dest = ("127.0.0.1", port)
        self.mav = mavlink2.MAVLink(None, srcSystem=8, srcComponent=1)
        self.requests: list[tuple[int, float]] = []

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def read_requests(self) -> None:
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                return
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_LONG" and msg.command == 511:
                    self.requests.append((int(msg.param1), float(msg.param2)))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_pose_link_reads_poses_drops_garbage_and_asks_for_its_rate() -> None:
    port = _free_port()
    link = MavlinkPoseLink(f"udpin:127.0.0.1:{port}", rate_hz=50.0, request_period_s=0.2)
    autopilot = _Autopilot(port)
    link.start()
    try:
        boot0 = time.monotonic()
        for k in range(60):
            boot_ms = int((time.monotonic() - boot0) * 1000) + 5000
            autopilot.send(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3))
            autopilot.send(mavlink2.MAVLink_attitude_message(boot_ms, 0, 0, 0.5, 0, 0, 0))
            pos = mavlink2.MAVLink_local_position_ned_message(boot_ms, 0.01 * k, 0, -1, 0.5, 0, 0)
            autopilot.send(pos)
            if k == 30:
                autopilot.sock.sendto(b"\xfd\x09garbage-not-mavlink", autopilot.dest)
            autopilot.read_requests()
            time.sleep(0.02)
        pose = link.wait_for_pose(1.0)
    finally:
        link.close()
    assert pose is not None and pose.yaw_rad == pytest.approx(0.5)
    assert pose.local_ned == pytest.approx((0.59, 0.0, -1.0), abs=0.02)
    assert abs(pose.wall_time_s - pose.received_wall_s) < 0.5  # on this machine's clock
    stats = link.stats
    assert stats.autopilot_system == 8 and stats.positions >= 55 and stats.attitudes >= 55
    assert stats.bad_messages >= 1  # the garbage datagram, dropped and counted
    asked = {msg_id for msg_id, interval_us in autopilot.requests if interval_us == 20000}
    assert asked == {30, 32}  # ATTITUDE and LOCAL_POSITION_NED at 50 Hz


def test_the_truth_source_reads_the_simulators_state_in_metres_from_its_first_fix() -> None:
    port = _free_port()
    link = MavlinkPoseLink(f"udpin:127.0.0.1:{port}", rate_hz=50.0, source="truth")
    autopilot = _Autopilot(port)
    link.start()
    lat0, lon0 = 473977420, 85455940  # 1e-7 degrees
    yaw = 0.8
    quaternion = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    try:
        for k in range(30):
            # 0.1 m north a frame (1e-7 deg units); PX4 SIH sends time_usec 0
            lat = lat0 + round(k / 10 * 1e7 / 111319.49)
            msg = mavlink2.MAVLink_hil_state_quaternion_message(
                0, quaternion, 0, 0, 0, lat, lon0, 500000 + 10 * k, 100, 0, -5, 0, 0, 0, 0, 0
            )
            autopilot.send(msg)
            autopilot.read_requests()
            time.sleep(0.02)
        pose = link.wait_for_pose(1.0)
    finally:
        link.close()
    assert pose is not None and pose.yaw_rad == pytest.approx(yaw, abs=1e-6)
    assert pose.local_ned == pytest.approx((2.9, 0.0, -0.29), abs=0.02)  # up is minus down
    assert pose.velocity_ned == pytest.approx((1.0, 0.0, -0.05))
    assert abs(pose.wall_time_s - pose.received_wall_s) < 1e-6  # stamped on arrival
    assert link.stats.truths >= 25 and {m for m, _ in autopilot.requests} == {115}
