"""The Tello backend's own behaviour: sticks, dead reckoning, and the SDK's rough edges (no reply
ids, the 15 s auto-land, garbage on the state port) against the emulated Tello over UDP."""

from __future__ import annotations

import asyncio
import itertools
import math
import socket
import time

import pytest

from companion.errors import LinkLostError
from companion.types import Telemetry, VelocityCommand
from companion.vehicle.dead_reckoning import DeadReckoning
from companion.vehicle.tello import TelloVehicle
from companion.vehicle.tello_link import TelloRejected
from companion.vehicle.tello_sticks import StickCalibration
from tests.support.emulator import EmulatorProcess, free_udp_port


def command(forward=0.0, right=0.0, down=0.0, yaw_rate=0.0) -> VelocityCommand:
    return VelocityCommand(forward, right, down, yaw_rate, 0.0)


# --- pure parts ----------------------------------------------------------------------------


def test_sticks_are_right_forward_up_clockwise_and_saturate():
    cal = StickCalibration(rc_per_m_s=100, rc_per_m_s_vertical=50, rc_per_rad_s=60, dead_band=5)
    assert cal.to_rc(command(forward=0.3, right=-0.2, down=-0.4, yaw_rate=0.5)) == (-20, 30, 20, 30)
    assert cal.to_rc(command(forward=3.0)) == (0, 100, 0, 0)  # saturated
    assert cal.to_rc(command()) == (0, 0, 0, 0)
    # Inside the dead band the drone would not move: the smallest stick that does.
    assert cal.to_rc(command(forward=0.02, right=-0.03)) == (-6, 6, 0, 0)
    assert cal.to_rc(command(forward=0.004)) == (0, 0, 0, 0)  # rounds to nothing
    assert cal.to_rc(command(forward=math.nan)) == (0, 0, 0, 0)


def test_dead_reckoning_follows_velocity_and_its_uncertainty_only_grows_in_flight():
    dr = DeadReckoning()
    sigmas = []
    for k in range(1, 201):  # 20 s at 0.5 m/s north, 10 Hz
        dr.update(0.5, 0.0, k * 0.1)
        sigmas.append(dr.position_sigma_m)
    north, east = dr.position_ne
    assert north == pytest.approx(10.0, abs=0.1) and east == pytest.approx(0.0, abs=1e-6)
    assert all(b >= a for a, b in itertools.pairwise(sigmas))
    assert 0.1 < sigmas[-1] < 0.5
    landed = dr.position_sigma_m
    for k in range(201, 301):  # 10 s on the ground: neither position nor uncertainty grow
        dr.update(0.3, 0.3, k * 0.1, moving=False)
    assert 0.95 * landed <= dr.position_sigma_m <= landed
    assert dr.position_ne[0] == pytest.approx(north, abs=0.05)
    dr.reset()
    assert dr.position_ne == (0.0, 0.0) and dr.position_sigma_m == 0.0


# --- against the emulated Tello ------------------------------------------------------------


class TelloRig:
    def __init__(self, *extra: str) -> None:
        self.state_port = free_udp_port()
        self.emulator = EmulatorProcess(
            ["--command-port", "0", "--state-port", str(self.state_port), *extra],
            module="sitl.tello",
        )

    def __enter__(self) -> TelloRig:
        self.emulator.__enter__()
        self.command_port = self.emulator.ready["command_port"]
        return self

    def __exit__(self, *exc: object) -> None:
        self.emulator.__exit__(*exc)

    def vehicle(self, **kw) -> TelloVehicle:
        return TelloVehicle(
            "127.0.0.1",
            command_port=self.command_port,
            state_port=self.state_port,
            bind_host="127.0.0.1",
            **kw,
        )


def run(coro, timeout_s: float = 60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def test_connect_to_nothing_names_the_address_and_what_to_check():
    async def go() -> None:
        vehicle = TelloVehicle(
            "127.0.0.1", command_port=free_udp_port(), state_port=0, bind_host="127.0.0.1"
        )
        try:
            with pytest.raises(LinkLostError, match=r"127\.0\.0\.1:\d+ to 'command' in 1 s"):
                await vehicle.connect(timeout_s=1.0)
        finally:
            await vehicle.close()

    run(go())


@pytest.mark.sitl
def test_keepalive_keeps_it_flying_past_the_auto_land_and_without_it_it_lands_itself():
    """With a 3 s auto-land: hovering 5 s on the keep-alive alone, then silence lands it, and
    the backend reports that as the drone taking itself out of the companion's hands."""

    async def go(rig: TelloRig) -> tuple[float, str | None, bool]:
        async with rig.vehicle(keepalive_s=1.0) as vehicle:
            await vehicle.arm()
            await vehicle.takeoff(1.0)
            await vehicle.start_velocity_control()
            await asyncio.sleep(5.0)  # no rc at all: only `battery?` every second
            height = -vehicle.telemetry.position_ned.down_m
            vehicle.keepalive_s = 1e9  # now nothing more goes out
            await asyncio.wait_for(vehicle.operator_took_over.wait(), 8.0)
            await vehicle.wait_landed(10.0)
            return height, vehicle.takeover_mode, vehicle.telemetry.in_air

    with TelloRig("--auto-land-s", "3") as rig:
        height, takeover, in_air = run(go(rig))
        stats = rig.emulator.stop()
    assert height == pytest.approx(1.0, abs=0.2)  # still up after 5 s > 3 s
    assert takeover == "AUTO_LAND" and not in_air
    assert stats["auto_landed"] == 1 and stats["flying"] is False


@pytest.mark.sitl
@pytest.mark.loose_timing
def test_garbage_on_the_state_port_and_stray_replies_are_counted_not_fatal():
    async def go(rig: TelloRig) -> dict[str, int]:
        async with rig.vehicle() as vehicle:
            before: Telemetry = vehicle.telemetry
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
                for payload in (b"\xff\xfe garbage", b"pitch:x;roll:0;", b"yaw:nan;" * 3, b""):
                    junk.sendto(payload, ("127.0.0.1", rig.state_port))
                port = vehicle._link.transport.get_extra_info("sockname")[1]
                junk.sendto(b"ok", ("127.0.0.1", port))  # a reply nobody asked for
            await asyncio.sleep(0.5)
            assert vehicle.is_connected and vehicle.telemetry.time_s > before.time_s
            battery = await vehicle._link.exchange("battery?")
            assert battery.isdigit()  # the stray `ok` was not taken for this answer
            with pytest.raises(TelloRejected, match="error"):
                await vehicle._link.exchange("land")  # not flying: the drone says error
            return {**vars(vehicle.counters), **vehicle.extra_counters}

    with TelloRig() as rig:
        counts = run(go(rig))
    assert counts["bad_packets"] + counts["invalid_values"] == 4
    assert counts["late_replies"] == 1
    assert counts["commands_rejected"] == 1


@pytest.mark.sitl
@pytest.mark.loose_timing
def test_take_off_refused_on_a_flat_battery_with_the_reason():
    async def go(rig: TelloRig) -> None:
        async with rig.vehicle() as vehicle:
            await vehicle.wait_ready(5)
            with pytest.raises(TelloRejected, match="battery 8 %"):
                await vehicle.arm()
            assert not vehicle.telemetry.in_air

    with TelloRig("--battery", "8") as rig:
        run(go(rig))


@pytest.mark.sitl
def test_return_lands_where_it_is_and_hold_hovers_on_stop():
    from companion.vehicle.base import SafeMode

    async def go(rig: TelloRig) -> tuple[str, str]:
        async with rig.vehicle() as vehicle:
            await vehicle.arm()
            await vehicle.takeoff(1.0)
            await vehicle.start_velocity_control()
            for _ in range(10):
                await vehicle.send_velocity(command(forward=0.6))
                await asyncio.sleep(0.05)
            await vehicle.enter_safe_mode(SafeMode.HOLD)
            hold_mode = vehicle.telemetry.mode
            await vehicle.send_velocity(command(forward=0.6))  # not ours to fly now: dropped
            assert vehicle.extra_counters["setpoints_dropped"] == 1
            await vehicle.wait_until(lambda t: t.velocity_ned.horizontal_speed_m_s < 0.05, 3)
            started = time.monotonic()
            await vehicle.enter_safe_mode(SafeMode.RETURN)
            assert time.monotonic() - started < 1.0  # returns once the landing has begun
            landing_mode = vehicle.telemetry.mode
            await vehicle.wait_landed(15)
            return hold_mode, landing_mode

    with TelloRig() as rig:
        hold_mode, landing_mode = run(go(rig))
        stats = rig.emulator.stop()
    assert (hold_mode, landing_mode) == ("HOVER", "LANDING")
    assert stats["flying"] is False


def test_the_stick_fit_finds_the_dead_band_and_the_gain():
    from companion.vehicle.tello_calibrate import fit_axis

    # A drone at 0.5 m/s full stick, dead band 10, a little noise; both directions.
    samples = [(s, 0.0 if abs(s) <= 10 else s / 200 + 0.004 * (-1) ** s) for s in
               (4, -4, 8, -8, 10, -10, 15, -15, 30, -30, 50, -50)]  # fmt: skip
    fit = fit_axis(samples, moving=0.03)
    assert fit.dead_band == 10 and fit.gain == pytest.approx(200, rel=0.03)
    with pytest.raises(ValueError, match="too few moving samples"):
        fit_axis([(5, 0.0), (10, 0.0), (20, 0.1)], moving=0.03)


@pytest.mark.sitl
@pytest.mark.loose_timing
def test_calibrate_measures_the_emulators_stick_response():
    from companion.vehicle.tello_calibrate import calibrate

    async def go(rig: TelloRig) -> dict:
        async with rig.vehicle() as vehicle:
            return await calibrate(vehicle, hold_s=1.5, sticks=(8, 100))

    # Not the defaults: 0.5 m/s at full stick (200 rc per m/s), a dead band of 10.
    with TelloRig("--stick-max-m-s", "0.5", "--stick-dead-band", "10") as rig:
        fits = run(go(rig), timeout_s=120)
        stats = rig.emulator.stop()
    assert fits["horizontal"].gain == pytest.approx(200, rel=0.1)
    assert fits["vertical"].gain == pytest.approx(200, rel=0.1)
    assert fits["yaw"].gain == pytest.approx(57.3, rel=0.1)  # yaw is not changed
    assert all(f.dead_band == 8 for f in fits.values())  # the largest still stick sampled
    assert stats["flying"] is False


def _state(height_cm: float, vgz_dm_s: float = 0.0) -> bytes:
    from companion.vehicle.tello_protocol import TelloState, format_state

    tof = max(10.0, height_cm)
    return format_state(TelloState(vgz_cm_s=10 * vgz_dm_s, height_cm=height_cm, tof_cm=tof))


def test_replies_touchdown_and_landing_by_itself_are_read_right_without_sockets():
    """No reply ids: a late value is never a control command's answer. Touchdown comes from
    the state, not from the `land` reply. A descent nobody commanded is the drone's own."""

    async def go() -> None:
        now = [0.0]
        v = TelloVehicle("127.0.0.1", clock=lambda: now[0])
        address = ("127.0.0.1", 8889)
        loop = asyncio.get_running_loop()
        v._link.reply, v._link.reply_is_read = loop.create_future(), False  # `stop` waiting
        v._link.on_reply(b"87", address)  # the late answer to a `battery?` that timed out
        assert not v._link.reply.done() and v.extra_counters["late_replies"] == 1
        v._link.on_reply(b"ok", address)
        assert v._link.reply.result() == "ok"
        v._link.reply = None

        def feed(height_cm: float, vgz: float, seconds: float) -> None:
            for _ in range(round(seconds / 0.1)):
                now[0] += 0.1
                v._on_state(_state(height_cm, vgz), address)

        v._flying = v._armed = v._commanding = True
        v._set_mode("LANDING")
        feed(0.0, 0.0, 0.3)
        assert v.telemetry.in_air  # not yet LANDED_AFTER_S on the ground
        feed(0.0, 0.0, 0.4)
        assert not v.telemetry.in_air and v.telemetry.mode == "GROUND"
        assert not v.operator_took_over.is_set()  # our own landing

        v._flying = v._armed = True
        v._set_mode("SDK")
        feed(100.0, 5.0, 0.3)  # sinking at 0.5 m/s with the up stick at 0
        assert not v.operator_took_over.is_set()
        feed(80.0, 5.0, 0.4)
        assert v.operator_took_over.is_set() and v.takeover_mode == "AUTO_LAND"
        feed(0.0, 0.0, 0.7)
        assert not v.telemetry.in_air

    asyncio.run(go())
