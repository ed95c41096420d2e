"""One conformance suite for every `Vehicle` backend, each against its emulator in real time,
and the MAVLink backends again against the real PX4 SIH and ArduCopter SITL (`real_sitl`).

The same checks run on pymavlink-PX4, pymavlink-ArduPilot, MAVSDK-PX4 and the Tello: connect,
arm, take off, fly a velocity plan to a target, hover on stale commands, land, an operator
take-over, link loss, and the safety supervisor's signal exit with `vlfly fly` as a separate
process (here for MAVSDK and the Tello; the pymavlink backends' in `test_fault_injection.py`
and, on the real autopilots, `test_real_sitl.py`). Each emulator or autopilot runs in its own
process over real sockets. What a backend cannot do the same way is said where it differs: a
Tello's position is dead-reckoned (checked against the emulator's truth), and its only take-over
is landing by itself (here: another app sends it `land`); real PX4 takes off to 2 m, because it
ends AUTO.TAKEOFF within 0.8 m of the asked height and a lower hold reads as a take-over.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from companion.control.goal_seeker import GoalSeeker, SeekerLimits
from companion.errors import LinkLostError, OperatorTookOver
from companion.streamer import SetpointStreamer
from companion.types import VelocityCommand
from companion.vehicle.base import Vehicle
from companion.vehicle.mavlink import MavlinkVehicle
from companion.vehicle.tello import TelloVehicle
from tests.support.emulator import EmulatorProcess, MavPeer, free_udp_port
from tests.support.fault_harness import FAST_SAFETY, companion
from tests.support.real_sitl import arducopter, px4_sih

pytestmark = pytest.mark.sitl

EMULATED = ("pymavlink-px4", "pymavlink-ardupilot", "mavsdk-px4", "tello")
REAL = ("pymavlink-px4-real", "mavsdk-px4-real", "pymavlink-ardupilot-real")
# Which checks run on the real autopilots. Every backend hands over to a GCS on both; the rest
# runs where nothing else covers it, to keep the real phase of `make test` (alone, one test at a
# time) short: pymavlink-PX4 flies `vlfly fly` to a goal, stops on SIGINT and loses its link
# (a cut relay, then PX4's own failsafe) on the real PX4 in test_real_sitl.py; MAVSDK's stale
# commands matter most there (MAVSDK resends the last setpoint by itself); PX4 and ArduCopter
# follow a zero velocity the same way whoever sends it; an ArduCopter TCP link ends unlike UDP.
REAL_LINK_TIMEOUT_S = 3.0
REAL_FLIGHT = ("mavsdk-px4-real", "pymavlink-ardupilot-real")
REAL_STALE = ("mavsdk-px4-real",)
REAL_LINK_LOSS = ("pymavlink-ardupilot-real",)
HOLD_MODE = {"px4": (1, 4, 3), "ardupilot": (1, 5, 0)}  # DO_SET_MODE: AUTO.LOITER / LOITER
PX4_INSTANCE = 7  # real PX4 SITL instance N: system N+1, API link on UDP 14540+N, GCS on 14550
PX4_SYSTEM, PX4_API_PORT, PX4_GCS_PORT = PX4_INSTANCE + 1, 14540 + PX4_INSTANCE, 14550
APM_INSTANCE = 7  # real ArduCopter instance N: SERIAL0 on TCP 5760+10N, SERIAL1 on 5762+10N
APM_SERIAL0, APM_SERIAL1 = 5760 + 10 * APM_INSTANCE, 5762 + 10 * APM_INSTANCE


def backends(*real: str) -> list:
    """Every emulated backend, then the `real` ones (marked `real_sitl`: they run in the real
    phase of `make test`, alone, and skip where ../shared/sitl-bin is absent)."""
    return [*EMULATED, *(pytest.param(name, marks=pytest.mark.real_sitl) for name in real)]


@dataclass
class Rig:
    name: str
    make_vehicle: Callable[[], Vehicle]
    stop_aircraft: Callable[[], dict | None]  # silences the aircraft's side; its final stats
    take_over: Callable[[], None]  # what a pilot (or, for a Tello, another app) does
    profile_vehicle: dict  # the profile's `vehicle:` section for `vlfly fly`
    lowest_takeoff_m: float = 0.0  # real PX4: see the module's docstring
    takeoff_tolerance_m: float = 0.35  # real PX4 ends AUTO.TAKEOFF within NAV_MC_ALT_RAD, 0.8 m
    # The backends' link timeout here. A real PX4 sends its heartbeat at 1 Hz, and 1.5 s once
    # read one late heartbeat as a lost link during take-off: 3 s, the profile default, there.
    link_timeout_s: float = 1.5
    # Real ArduCopter prints its boot progress ("Init Gyro***") as text on SERIAL0, the
    # console, in between MAVLink frames: a few bad bytes before it is ready, none after.
    junk_before_ready: bool = False
    ready_timeout_s: float = 20.0  # a real autopilot's EKF and arming checks take longer

    def altitude(self, wanted_m: float) -> float:
        return max(wanted_m, self.lowest_takeoff_m)

    def truth_local(self) -> tuple[float, float, float] | None:
        """The emulator's own position in the vehicle's frame (Tello only; after stop)."""
        stats = self.stop_aircraft()
        return tuple(stats["position_local"]) if stats and "position_local" in stats else None


@contextlib.contextmanager
def rig(name: str) -> Iterator[Rig]:
    if name == "tello":
        yield from _tello_rig()
    elif name.endswith("-real"):
        library, flavour, _ = name.split("-")
        yield from _real_px4_rig(library) if flavour == "px4" else _real_arducopter_rig()
    else:
        library, flavour = name.split("-", 1)
        yield from _mavlink_rig(flavour, library)


def _mavlink_rig(flavour: str, library: str) -> Iterator[Rig]:
    port, gcs_port = free_udp_port(), free_udp_port()
    profile = "onboard" if flavour == "px4" else "ardupilot"
    gcs_profile = "normal" if flavour == "px4" else "ardupilot_gcs"
    args = ["--vehicle", flavour, "--ready-delay", "0.3"]
    args += ["--link", f"udp:0:127.0.0.1:{port}@{profile}"]
    args += ["--link", f"udp:0:127.0.0.1:{gcs_port}@{gcs_profile}"]
    url = f"udpin:127.0.0.1:{port}"
    with (
        EmulatorProcess(args) as emulator,
        MavPeer(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190) as gcs,
    ):
        assert gcs.wait_heartbeat(10) is not None

        def take_over() -> None:
            assert gcs.command(176, *HOLD_MODE[flavour]) == 0  # MAV_RESULT_ACCEPTED

        if library == "mavsdk":
            pytest.importorskip("mavsdk")
            from companion.vehicle.mavsdk_vehicle import MavsdkVehicle

            sdk_url = f"udpin://127.0.0.1:{port}"
            yield Rig(
                "mavsdk-px4",
                lambda: MavsdkVehicle(sdk_url, link_timeout_s=1.5),
                emulator.stop,
                take_over,
                {"type": "mavsdk", "connection": sdk_url, "heartbeat_timeout_s": 2.0},
            )
            return
        yield Rig(
            f"pymavlink-{flavour}",
            lambda: MavlinkVehicle(url, flavour, link_timeout_s=1.5),
            emulator.stop,
            take_over,
            {"type": flavour, "connection": url, "heartbeat_timeout_s": 2.0},
        )


def _stopper(autopilot) -> Callable[[], None]:
    return lambda: autopilot.stop()  # returns None: a real autopilot reports no truth here


def _real_px4_rig(library: str) -> Iterator[Rig]:
    with px4_sih(PX4_INSTANCE) as autopilot:
        try:
            gcs = MavPeer(f"udpin:127.0.0.1:{PX4_GCS_PORT}", source_system=255,
                          source_component=190)  # fmt: skip
        except OSError:
            pytest.skip(f"UDP {PX4_GCS_PORT} (PX4 SITL's GCS port) is taken on this machine")
        with gcs:
            assert gcs.wait_heartbeat(20) is not None

            def take_over() -> None:  # QGroundControl's "Hold"
                result = gcs.command(176, *HOLD_MODE["px4"], target_system=PX4_SYSTEM)
                assert result == 0

            common = {
                "lowest_takeoff_m": 2.0,
                "takeoff_tolerance_m": 0.8,
                "ready_timeout_s": 90.0,
                "link_timeout_s": REAL_LINK_TIMEOUT_S,
            }
            if library == "mavsdk":
                pytest.importorskip("mavsdk")
                from companion.vehicle.mavsdk_vehicle import MavsdkVehicle

                sdk_url = f"udpin://127.0.0.1:{PX4_API_PORT}"
                yield Rig(
                    "mavsdk-px4-real",
                    lambda: MavsdkVehicle(sdk_url, link_timeout_s=REAL_LINK_TIMEOUT_S),
                    _stopper(autopilot),
                    take_over,
                    {"type": "mavsdk", "connection": sdk_url, "heartbeat_timeout_s": 2.0},
                    **common,
                )
                return
            url = f"udpin:127.0.0.1:{PX4_API_PORT}"
            yield Rig(
                "pymavlink-px4-real",
                lambda: MavlinkVehicle(
                    url, "px4", autopilot_system_id=PX4_SYSTEM, link_timeout_s=REAL_LINK_TIMEOUT_S
                ),
                _stopper(autopilot),
                take_over,
                {"type": "px4", "connection": url, "autopilot_system_id": PX4_SYSTEM},
                **common,
            )


def _real_arducopter_rig() -> Iterator[Rig]:
    with arducopter(APM_INSTANCE) as autopilot, MavPeer(
        f"tcp:127.0.0.1:{APM_SERIAL1}", source_system=255, source_component=190
    ) as gcs:  # fmt: skip

        def take_over() -> None:  # Mission Planner's "Loiter"
            assert gcs.command(176, *HOLD_MODE["ardupilot"]) == 0

        url = f"tcp:127.0.0.1:{APM_SERIAL0}"
        yield Rig(
            "pymavlink-ardupilot-real",
            lambda: MavlinkVehicle(url, "ardupilot", link_timeout_s=REAL_LINK_TIMEOUT_S),
            _stopper(autopilot),
            take_over,
            {"type": "ardupilot", "connection": url},
            ready_timeout_s=120.0,
            link_timeout_s=REAL_LINK_TIMEOUT_S,
            junk_before_ready=True,
        )


def _tello_rig() -> Iterator[Rig]:
    state_port = free_udp_port()
    args = ["--command-port", "0", "--state-port", str(state_port)]
    with EmulatorProcess(args, module="sitl.tello") as emulator:
        command_port = emulator.ready["command_port"]

        def take_over() -> None:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other_app:
                other_app.settimeout(2.0)
                for text in (b"command", b"land"):
                    other_app.sendto(text, ("127.0.0.1", command_port))
                    if text == b"command":
                        assert other_app.recv(64) == b"ok"

        yield Rig(
            "tello",
            lambda: TelloVehicle(
                "127.0.0.1",
                command_port=command_port,
                state_port=state_port,
                bind_host="127.0.0.1",
                keepalive_s=2.0,
            ),
            emulator.stop,
            take_over,
            {
                "type": "tello",
                "host": "127.0.0.1",
                "command_port": command_port,
                "state_port": state_port,
            },
        )


def run(coro, timeout_s: float = 90.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def horizontal(vehicle: Vehicle) -> tuple[float, float]:
    p = vehicle.telemetry.position_ned
    assert p is not None
    return p.north_m, p.east_m


async def airborne(r: Rig, vehicle: Vehicle, altitude_m: float = 1.5) -> float:
    """Ready, armed and at `altitude_m` (or the rig's lowest take-off); returns the height."""
    await vehicle.wait_ready(r.ready_timeout_s)
    await vehicle.arm()
    altitude_m = r.altitude(altitude_m)
    await vehicle.takeoff(altitude_m)
    return altitude_m


@pytest.mark.parametrize("backend", backends(*REAL_FLIGHT))
def test_connect_arm_take_off_fly_to_a_target_and_land(backend):
    target = (3.0, 2.0)

    async def mission(r: Rig) -> tuple[float, float]:
        async with r.make_vehicle() as vehicle:
            assert vehicle.is_connected and vehicle.telemetry.autopilot_connected
            altitude = await airborne(r, vehicle, 1.5)
            bad_before_flight = vehicle.counters.bad_packets
            assert r.junk_before_ready or bad_before_flight == 0
            height = -vehicle.telemetry.position_ned.down_m
            assert height == pytest.approx(altitude, abs=r.takeoff_tolerance_m)
            seeker = GoalSeeker([target], altitude, SeekerLimits(1.0, 0.5, 0.5, 0.8), 0.3)
            async with SetpointStreamer(vehicle, rate_hz=20) as streamer:
                await vehicle.start_velocity_control()
                assert vehicle.in_companion_mode
                deadline = time.monotonic() + 30
                while not seeker.reached(vehicle.telemetry.position_ned):
                    assert time.monotonic() < deadline, "did not reach the target"
                    assert not vehicle.operator_took_over.is_set()
                    streamer.set(seeker.command(vehicle.telemetry, time.monotonic()))
                    await asyncio.sleep(0.1)
                streamer.set(VelocityCommand.hover(time.monotonic()))
                await asyncio.sleep(0.5)
                assert streamer.stats.achieved_rate_hz == pytest.approx(20, rel=0.15)
            north, east = horizontal(vehicle)
            assert math.hypot(north - target[0], east - target[1]) <= 0.45
            await vehicle.land()
            assert not vehicle.telemetry.in_air and not vehicle.telemetry.armed
            assert -vehicle.telemetry.position_ned.down_m < 0.1
            assert vehicle.counters.bad_packets == bad_before_flight
            return north, east

    with rig(backend) as r:
        estimate = run(mission(r))
        truth = r.truth_local()
    if truth is not None:  # the Tello: its dead reckoning against the emulator's truth
        error = math.hypot(estimate[0] - truth[0], estimate[1] - truth[1])
        print(f"dead reckoning error after the flight: {error:.3f} m")
        assert error <= 0.3


@pytest.mark.parametrize("backend", backends(*REAL_STALE))
def test_stale_commands_make_it_hover(backend):
    async def mission(r: Rig) -> float:
        async with r.make_vehicle() as vehicle:
            await airborne(r, vehicle, 1.2)
            async with SetpointStreamer(vehicle, rate_hz=20, stale_after_s=0.5) as streamer:
                await vehicle.start_velocity_control()
                for _ in range(20):
                    streamer.set(VelocityCommand(0.8, 0.0, 0.0, 0.0, time.monotonic()))
                    await asyncio.sleep(0.1)
                speed = vehicle.telemetry.velocity_ned.horizontal_speed_m_s
                assert speed > 0.5
                last_fresh = time.monotonic()  # the navigator goes quiet
                await vehicle.wait_until(
                    lambda t: t.velocity_ned.horizontal_speed_m_s < 0.1, timeout_s=4
                )
                stopped_after = time.monotonic() - last_fresh
                assert streamer.stats.stale_ticks > 0
                assert not vehicle.operator_took_over.is_set()
            await vehicle.land()
            return stopped_after

    with rig(backend) as r:
        stopped_after = run(mission(r))
    assert stopped_after <= 2.5  # 0.5 s stale limit, then braking from 0.8 m/s


@pytest.mark.parametrize("backend", backends(*REAL))
def test_an_operator_take_over_stops_the_companion_for_good(backend):
    async def mission(r: Rig) -> None:
        async with r.make_vehicle() as vehicle:
            await airborne(r, vehicle, 1.2)
            async with SetpointStreamer(vehicle, rate_hz=20) as streamer:
                await vehicle.start_velocity_control()
                for _ in range(10):
                    streamer.set(VelocityCommand(0.5, 0.0, 0.0, 0.0, time.monotonic()))
                    await asyncio.sleep(0.1)
                await asyncio.to_thread(r.take_over)
                await asyncio.wait_for(vehicle.operator_took_over.wait(), 5)
                await asyncio.wait_for(streamer.stopped.wait(), 2)
                sent = vehicle.counters.setpoints_sent
                for _ in range(20):  # the mission loop keeps trying ...
                    streamer.set(VelocityCommand(0.5, 0.0, 0.0, 0.0, time.monotonic()))
                    await asyncio.sleep(0.1)
                assert vehicle.counters.setpoints_sent == sent  # ... and nothing goes out
            assert not vehicle.in_companion_mode
            with pytest.raises(OperatorTookOver):
                await vehicle.send_velocity(VelocityCommand(0.5, 0, 0, 0, time.monotonic()))
            with pytest.raises(OperatorTookOver):
                await vehicle.start_velocity_control()

    with rig(backend) as r:
        run(mission(r))


@pytest.mark.parametrize("backend", backends(*REAL_LINK_LOSS))
def test_link_loss_is_seen_and_fails_whoever_waits(backend):
    async def mission(r: Rig) -> float:
        async with r.make_vehicle() as vehicle:
            await airborne(r, vehicle, 1.2)
            waiting = asyncio.ensure_future(vehicle.wait_until(lambda t: False, timeout_s=20))
            await asyncio.to_thread(r.stop_aircraft)  # the aircraft's side goes silent
            gone = time.monotonic()
            with pytest.raises(LinkLostError):
                await waiting
            lost_after = time.monotonic() - gone
            assert not vehicle.is_connected
            assert not vehicle.telemetry.autopilot_connected
            assert vehicle.counters.link_losses >= 1
            return lost_after

    with rig(backend) as r:
        lost_after = run(mission(r))
    assert lost_after <= r.link_timeout_s + 1.5  # the backend's link timeout plus a poll


# The pymavlink backends' signal exits are flown, with more checks (hover in time, the mode
# the autopilot ends in, SIGTERM, a second SIGINT), by test_fault_injection.py.
@pytest.mark.parametrize("backend", ["mavsdk-px4", "tello"])
def test_sigint_in_flight_ends_landed_through_the_supervisor(backend, tmp_path: Path):
    with rig(backend) as r:
        altitude = r.altitude(1.2)
        data = {
            "name": f"conformance-{backend}",
            "vehicle": {
                **r.profile_vehicle,
                "connect_timeout_s": 15,
                "ready_timeout_s": r.ready_timeout_s,
            },
            "limits": {
                "max_forward_m_s": 0.5,
                "takeoff_altitude_m": altitude,
                "max_altitude_m": altitude + 1.3,
            },
            "rates": {"setpoint_hz": 20, "control_hz": 20, "stale_command_s": 0.5},
            "mission": {"goal": {"north_m": 6.0, "east_m": 0.0}, "timeout_s": 60},
            "planner": {"type": "goal_seeker"},
            "safety": dict(FAST_SAFETY),
        }
        data["safety"]["geofence"] = {**FAST_SAFETY["geofence"], "ceiling_m": altitude + 1.8}
        data["operator"] = {"mavlink": {"enabled": False}}  # no MAVLink command desk on these
        profile = tmp_path / "profile.yaml"
        profile.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
        with companion(tmp_path, profile) as proc:
            proc.wait_for("navigating", timeout_s=40 + r.ready_timeout_s)
            time.sleep(1.0)
            proc.signal(signal.SIGINT)
            code = proc.wait(60)
            report = proc.report()
            time.sleep(0.5)
        stats = r.stop_aircraft()
    assert code == 130 and report["outcome"] == "stopped", proc.output
    failsafe = report["failsafe"]
    assert failsafe["end"] == "landed" and failsafe["deciding_trigger"] == "stop", failsafe
    if backend == "tello":
        assert stats is not None and stats["flying"] is False
