"""The autopilot cores in lockstep (simulated clock, no process): encodings and exact timings."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl.autopilot import ardupilot, px4
from sitl.autopilot.params import (
    PARAM_TYPE_INT32,
    PARAM_TYPE_REAL32,
    ParamEncoding,
    ParamError,
    ParamStore,
    decode_wire_value,
    encode_wire_value,
    px4_params,
)
from sitl.autopilot.setpoints import SetpointError, decode_local_setpoint, limit_velocity
from sitl.autopilot.transport import LinkSpec, UdpLink
from sitl.dynamics import Multirotor

M = mavlink2
DT = 0.01


def setpoint(vn=0.0, ve=0.0, vd=0.0, yaw_rate=0.0, frame=1, mask=1479):
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, yaw_rate
    )


@pytest.fixture
def link() -> Iterator[UdpLink]:
    # A real link with no peer: it parses and counts, and sends nowhere.
    lk = UdpLink(LinkSpec("udp", 0, bind_host="127.0.0.1"), 1, 1)
    yield lk
    lk.close()


class Sim:
    """Lockstep driver: vehicle physics at 200 Hz, autopilot at 100 Hz, simulated time."""

    def __init__(self, autopilot, vehicle: Multirotor) -> None:
        self.ap, self.vehicle, self.t = autopilot, vehicle, 0.0

    def run(self, seconds: float, each=None) -> None:
        for _ in range(round(seconds / DT)):
            if each is not None:
                each(self.t)
            self.ap.update(self.t)
            self.vehicle.step(DT / 2)
            self.vehicle.step(DT / 2)
            self.t += DT

    def speed(self) -> float:
        return float(np.linalg.norm(self.vehicle.state.velocity_ned))


def test_px4_custom_mode_encodings() -> None:
    assert px4.OFFBOARD.custom_mode == 393216
    assert px4.POSCTL.custom_mode == 196608
    assert px4.LOITER.custom_mode == 50593792
    assert px4.LAND.custom_mode == 100925440
    assert px4.TAKEOFF.custom_mode == 33816576
    assert px4.RTL.custom_mode == 84148224
    assert px4.Px4Mode.from_custom_mode(84148224) == px4.RTL


def test_setpoint_decoding_frames_masks_and_nan() -> None:
    here = np.zeros(3)
    sp = decode_local_setpoint(setpoint(1.0, 0.0, 0.0, 0.3, frame=8), 0.0, here, math.pi / 2, {8})
    assert sp.velocity_ned_m_s == pytest.approx([0.0, 1.0, 0.0], abs=1e-9)  # forward = east
    assert sp.yaw_rate_rad_s == pytest.approx(0.3) and not sp.has_position
    vel_only = decode_local_setpoint(setpoint(1.0, mask=3527), 0.0, here, 0.0, set())
    assert math.isnan(vel_only.yaw_rate_rad_s) and math.isnan(vel_only.yaw_rad)
    with pytest.raises(SetpointError):
        decode_local_setpoint(setpoint(math.nan), 0.0, here, 0.0, set())
    with pytest.raises(SetpointError):
        decode_local_setpoint(setpoint(mask=0xFFFF), 0.0, here, 0.0, set())
    # An ignored NaN field is fine (MAVSDK and others leave ignored fields as NaN).
    ok = setpoint(1.0)
    ok.x = math.nan
    assert decode_local_setpoint(ok, 0.0, here, 0.0, set()).has_velocity
    assert limit_velocity(np.array([3.0, 4.0, -9.0]), 2.5, 3.0, 1.5) == pytest.approx(
        [1.5, 2.0, -3.0]
    )


def test_param_encodings() -> None:
    # PX4 sends int32 bits inside the float; ArduPilot casts.
    wire = encode_wire_value(4, PARAM_TYPE_INT32, ParamEncoding.BYTEWISE)
    assert wire != 4.0 and decode_wire_value(wire, PARAM_TYPE_INT32, ParamEncoding.BYTEWISE) == 4
    assert encode_wire_value(4, PARAM_TYPE_INT32, ParamEncoding.C_CAST) == 4.0
    assert encode_wire_value(2.5, PARAM_TYPE_REAL32, ParamEncoding.BYTEWISE) == 2.5
    store = ParamStore(px4_params(), ParamEncoding.BYTEWISE)
    with pytest.raises(ParamError):
        store.set("COM_OBL_RC_ACT", 99)
    with pytest.raises(ParamError):
        store.set("COM_OF_LOSS_T", math.nan)
    with pytest.raises(ParamError):
        store.set("NOPE", 1.0)


def test_link_spec_parsing() -> None:
    assert LinkSpec.parse("udp:14580:127.0.0.1:14540@onboard") == LinkSpec(
        "udp",
        14580,
        "127.0.0.1",
        14540,
        profile="onboard",
        name="udp:14580:127.0.0.1:14540@onboard",
    )
    assert LinkSpec.parse("tcp:5760").kind == "tcp"
    for bad in ("udp", "serial:/dev/ttyS0", "udp:x", "tcp:1:2"):
        with pytest.raises(ValueError):
            LinkSpec.parse(bad)


def px4_in_air(link: UdpLink) -> Sim:
    vehicle = Multirotor()
    ap = px4.Px4Autopilot(vehicle, [link], ready_delay_s=0.0, boot_time_s=0.0)
    sim = Sim(ap, vehicle)
    assert ap.arm(0.0) == M.MAV_RESULT_ACCEPTED
    assert ap.takeoff(0.0, math.nan) == M.MAV_RESULT_ACCEPTED
    sim.run(6.0)
    assert ap.mode == px4.LOITER and -vehicle.state.position_ned[2] == pytest.approx(2.5, abs=0.1)
    return sim


def test_px4_offboard_loss_then_configured_action(link: UdpLink) -> None:
    sim = px4_in_air(link)
    ap = sim.ap
    ap.params.set("COM_OBL_RC_ACT", 4)  # Land
    stream = {"until": math.inf}

    def feed(t: float) -> None:
        if t < stream["until"] and round(t / DT) % 5 == 0:  # 20 Hz
            ap.handle(setpoint(1.0), link, t)

    assert ap.request_mode(px4.OFFBOARD, sim.t) == M.MAV_RESULT_TEMPORARILY_REJECTED
    sim.run(1.2, feed)
    assert ap.request_mode(px4.OFFBOARD, sim.t) == M.MAV_RESULT_ACCEPTED
    sim.run(2.0, feed)
    assert sim.vehicle.state.velocity_ned[0] == pytest.approx(1.0, abs=0.05)
    stream["until"] = sim.t
    last = sim.t - DT * (round(sim.t / DT) % 5)
    sim.run(0.9, feed)
    assert ap.mode == px4.OFFBOARD  # not yet: COM_OF_LOSS_T is 1 s
    sim.run(0.25, feed)
    assert ap.mode == px4.LOITER and ap.system_status() == M.MAV_STATE_CRITICAL
    # Without an RC to take over, PX4 holds only briefly before its action (SIH: Failsafe at
    # 1.0 s, the action at 1.5 s), not the COM_FAIL_ACT_T a pilot would get.
    sim.run(0.5 - (sim.t - last - 1.0) + 0.05, feed)
    assert ap.mode == px4.LAND
    sim.run(8.0, feed)
    assert not ap.armed and sim.vehicle.state.on_ground


def test_px4_regained_signal_during_hold_returns_to_offboard(link: UdpLink) -> None:
    sim = px4_in_air(link)
    ap = sim.ap
    gap = {"from": math.inf, "to": math.inf}

    def feed(t: float) -> None:
        if not gap["from"] <= t < gap["to"] and round(t / DT) % 5 == 0:
            ap.handle(setpoint(0.5), link, t)

    sim.run(1.2, feed)
    assert ap.request_mode(px4.OFFBOARD, sim.t) == M.MAV_RESULT_ACCEPTED
    gap.update({"from": sim.t, "to": sim.t + 1.1})  # back within the half-second hold
    sim.run(1.2, feed)
    assert ap.mode == px4.LOITER
    sim.run(2.0, feed)
    assert ap.mode == px4.OFFBOARD


def test_px4_stick_override_follows_com_rc_override(link: UdpLink) -> None:
    sim = px4_in_air(link)
    ap = sim.ap
    sticks = M.MAVLink_manual_control_message(1, 800, 0, 500, 0, 0)

    def feed(t: float) -> None:
        if round(t / DT) % 5 == 0:
            ap.handle(setpoint(0.5), link, t)
            ap.handle(sticks, link, t)

    sim.run(1.2, feed)
    assert ap.request_mode(px4.OFFBOARD, sim.t) == M.MAV_RESULT_ACCEPTED
    sim.run(1.0, feed)
    assert ap.mode == px4.OFFBOARD  # default COM_RC_OVERRIDE=1: sticks don't take offboard
    ap.params.set("COM_RC_OVERRIDE", 3)
    sim.run(0.2, feed)
    assert ap.mode == px4.POSCTL


def test_arducopter_guided_timeout_exact(link: UdpLink) -> None:
    vehicle = Multirotor()
    ap = ardupilot.ArduCopterAutopilot(vehicle, [link], ready_delay_s=0.0, boot_time_s=0.0)
    sim = Sim(ap, vehicle)
    assert ap.request_mode(ardupilot.GUIDED, 0.0) == M.MAV_RESULT_ACCEPTED
    assert ap.arm(0.0) == M.MAV_RESULT_ACCEPTED
    assert ap.takeoff(0.0, 2.0) == M.MAV_RESULT_ACCEPTED
    sim.run(4.0)
    ap.handle(setpoint(1.0, frame=9), link, sim.t)
    t_cmd = sim.t
    speeds = []
    sim.run(5.0, lambda t: speeds.append((t - t_cmd, sim.speed())))
    held = [s for t, s in speeds if 1.0 <= t <= 3.0]  # after the 0.2 s velocity lag settles
    assert min(held) > 0.98
    assert max(s for t, s in speeds if t >= 4.0) < 0.1
    assert ap.stats.ignored_setpoints == 0

    ap.request_mode(ardupilot.LOITER, sim.t)
    ap.handle(setpoint(1.0), link, sim.t)
    assert ap.stats.ignored_setpoints == 1
    ap.handle(setpoint(1.0, frame=0), link, sim.t)  # ignored outside GUIDED, not "rejected"
    assert link.stats.rejected_messages == 0


def test_arducopter_gcs_failsafe_counts_only_gcs_heartbeats(link: UdpLink) -> None:
    vehicle = Multirotor()
    ap = ardupilot.ArduCopterAutopilot(vehicle, [link], ready_delay_s=0.0, boot_time_s=0.0)
    sim = Sim(ap, vehicle)
    ap.params.set("FS_GCS_ENABLE", 5)  # Land
    ap.request_mode(ardupilot.GUIDED, 0.0)
    ap.arm(0.0)
    ap.takeoff(0.0, 3.0)
    companion_hb = M.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3)
    companion_hb._header.srcSystem = 1
    gcs_hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    gcs_hb._header.srcSystem = 255
    ap.handle(gcs_hb, link, 0.0)

    def companion_only(t: float) -> None:
        if round(t / DT) % 100 == 0:
            ap.handle(companion_hb, link, t)

    sim.run(4.9, companion_only)
    assert ap.mode == ardupilot.GUIDED
    sim.run(0.3, companion_only)
    assert ap.mode == ardupilot.LAND


def _fly_rtl(sim: Sim, request_rtl, home_alt_m: float) -> None:
    """Move 3 m north, switch to RTL: climb to home_alt_m, return over home, land, disarm."""
    sim.vehicle.state.position_ned[0] = 3.0  # the kinematic model lets a test teleport it
    assert request_rtl(sim.t) == M.MAV_RESULT_ACCEPTED
    peak = []
    sim.run(40.0, lambda t: peak.append(-sim.vehicle.state.position_ned[2]))
    assert max(peak) == pytest.approx(home_alt_m, abs=0.3)  # climbed to the return altitude
    assert abs(sim.vehicle.state.position_ned[0]) < 0.35  # back over home
    assert sim.vehicle.state.on_ground and not sim.ap.armed  # landed and disarmed


def test_px4_rtl_climbs_returns_and_lands(link: UdpLink) -> None:
    sim = px4_in_air(link)
    sim.ap.params.set("RTL_RETURN_ALT", 4.0)
    _fly_rtl(sim, lambda t: sim.ap.request_mode(px4.RTL, t), 4.0)


def test_arducopter_rtl_climbs_returns_and_lands(link: UdpLink) -> None:
    vehicle = Multirotor()
    ap = ardupilot.ArduCopterAutopilot(vehicle, [link], ready_delay_s=0.0, boot_time_s=0.0)
    sim = Sim(ap, vehicle)
    assert ap.request_mode(ardupilot.GUIDED, 0.0) == M.MAV_RESULT_ACCEPTED
    assert ap.arm(0.0) == M.MAV_RESULT_ACCEPTED
    assert ap.takeoff(0.0, 2.0) == M.MAV_RESULT_ACCEPTED
    sim.run(5.0)
    ap.params.set("RTL_ALT", 400.0)  # centimetres
    _fly_rtl(sim, lambda t: ap.request_mode(ardupilot.RTL, t), 4.0)
