"""`vlfly doctor PROFILE.yaml`: is this machine ready to fly this profile, and if not, why.

Each check prints one line (PASS / WARN / FAIL / SKIP), and a failing one says what to change.
The checks use the same builders as `vlfly fly` (the profile's vehicle, camera and planner), so
what passes here is what the mission will open; nothing arms or moves. Order matters: the
profile first (nothing else can run without it), then the link and, while it is open, the
telemetry rates and the camera (a Tello streams video only to a connected companion), then the
models and their speed on this machine, then the disk.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from companion.errors import ConfigError, LinkLostError, VlflyError
from companion.profile import MissionProfile, load_profile
from companion.vehicle.base import Vehicle

Status = Literal["pass", "warn", "fail", "skip"]

MIN_FREE_GIB = 2.0  # a flight's report, plots and recorded frames, with room to spare
FIRST_FRAME_TIMEOUT_S = 5.0
HEARD_LISTEN_S = 2.0  # after a failed connect: who is talking on the link instead
PLANNER_STEPS, PLANNER_WARMUP = 12, 3


@dataclass(frozen=True)
class CheckResult:
    name: str
    status: Status
    detail: str
    fix: str = ""

    def line(self) -> str:
        text = f"{self.status.upper():4}  {self.name:<10} {self.detail}"
        if self.fix and self.status in ("fail", "warn"):
            text += f"\n      {'':<10} fix: {self.fix}"
        return text


@dataclass(frozen=True)
class StreamRate:
    """A telemetry stream the mission needs, and the rate below which it cannot fly well."""

    name: str
    field: str  # the Telemetry *_time_s it refreshes
    min_hz: float
    message: str  # what carries it, for the fix


class Doctor:
    """Runs the checks in order, collecting one `CheckResult` each (see the module docstring)."""

    def __init__(
        self,
        profile_path: Path,
        *,
        log_dir: Path | None = None,
        listen_s: float = 3.0,
        on_result: Callable[[CheckResult], None] | None = None,
    ) -> None:
        self.profile_path = profile_path
        self.on_result = on_result
        self.log_dir = log_dir
        self.listen_s = listen_s
        self.results: list[CheckResult] = []
        self.profile: MissionProfile | None = None
        self._frame_shape: tuple[int, int] | None = None

    def _add(self, name: str, status: Status, detail: str, fix: str = "") -> CheckResult:
        result = CheckResult(name, status, detail, fix)
        self.results.append(result)
        if self.on_result is not None:
            self.on_result(result)
        return result

    @property
    def ok(self) -> bool:
        return not any(r.status == "fail" for r in self.results)

    async def run(self) -> list[CheckResult]:
        if not self.check_profile():
            return self.results
        await self.check_vehicle_and_camera()
        self.check_planner()
        self.check_grounding()
        self.check_disk()
        return self.results

    # --- the profile -------------------------------------------------------------------------

    def check_profile(self) -> bool:
        try:
            self.profile = load_profile(self.profile_path)
        except ConfigError as error:
            first, *rest = str(error).splitlines()
            detail = first if not rest else f"{first}: {rest[0].strip()}"
            self._add(
                "profile",
                "fail",
                detail,
                f"correct the field named above, then `vlfly check {self.profile_path}`",
            )
            return False
        p = self.profile
        self._add(
            "profile",
            "pass",
            f"{self.profile_path}: {p.name!r}, vehicle {p.vehicle.type}, "
            f"camera {p.camera.type}, planner {p.planner.type}",
        )
        return True

    # --- the link, its telemetry, the camera -------------------------------------------------

    async def check_vehicle_and_camera(self) -> None:
        from companion.builders import build_vehicle

        profile = self.profile
        assert profile is not None
        vehicle = build_vehicle(profile)
        timeout_s = profile.vehicle.connect_timeout_s
        started = time.monotonic()
        try:
            await vehicle.connect(timeout_s=timeout_s)
        except (VlflyError, OSError, TimeoutError) as error:
            await vehicle.close()
            self._link_failed(error, timeout_s)
            self._add("telemetry", "skip", "no link")
            await self.check_camera(None)
            return
        try:
            self._link_passed(vehicle, time.monotonic() - started)
            await asyncio.gather(self.check_telemetry(vehicle), self.check_camera(vehicle))
        finally:
            await vehicle.close()

    def _where(self) -> str:
        return self.profile.vehicle.connection

    def _link_passed(self, vehicle: Vehicle, took_s: float) -> None:
        config = self.profile.vehicle
        who = {"tello": "Tello", "mavsdk": "autopilot (MAVSDK)"}.get(config.type)
        if who is None:
            who = f"{config.type.upper() if config.type == 'px4' else 'ArduPilot'} system "
            who += f"{config.autopilot_system_id}"
        self._add(
            "link",
            "pass",
            f"{who} answered on {self._where()} in {took_s:.1f} s (mode {vehicle.telemetry.mode})",
        )

    def _link_failed(self, error: BaseException, timeout_s: float) -> None:
        config = self.profile.vehicle
        where = self._where()
        if config.type == "tello":
            self._add(
                "link",
                "fail",
                f"no answer to `command` from {where} in {timeout_s:g} s ({error})",
                "join the Tello's Wi-Fi (TELLO-xxxxxx), check vehicle.host "
                "and that nothing else holds UDP 8889 / 8890",
            )
            return
        heard = heartbeat_sources(config.connection, HEARD_LISTEN_S)
        if config.type == "mavsdk":
            fix = f"start the autopilot or point vehicle.connection at its link ({where})"
        else:
            wanted = config.autopilot_system_id
            others = sorted({sys for sys, comp, _ in heard if sys != wanted and comp == 1})
            if others:
                self._add(
                    "link",
                    "fail",
                    f"no heartbeat from system {wanted} on {where}; heard "
                    f"system {', '.join(map(str, others))} instead",
                    f"set vehicle.autopilot_system_id: {others[0]} (PX4 SITL instance N "
                    "is system N+1)",
                )
                return
            fix = (
                "start the autopilot, or point vehicle.connection at the port it sends to "
                "(PX4 SITL: udpin:0.0.0.0:14540; ArduPilot: its SERIALn, e.g. tcp:...:5762)"
            )
            if heard:
                fix = "only non-autopilot components answer: " + fix
        self._add("link", "fail", f"no heartbeat on {where} in {timeout_s:g} s ({error})", fix)

    def _needed_streams(self) -> list[StreamRate]:
        profile = self.profile
        control_hz = profile.rates.control_hz
        if profile.vehicle.type == "tello":
            return [StreamRate("state", "position_time_s", 5.0, "the Tello's state datagrams")]
        streams = [
            StreamRate("heartbeat", "last_heartbeat_s", 0.5, "HEARTBEAT"),
            StreamRate("position", "position_time_s", control_hz, "LOCAL_POSITION_NED"),
            StreamRate("attitude", "attitude_time_s", control_hz / 2, "ATTITUDE"),
        ]
        if profile.vehicle.type != "mavsdk":  # MAVSDK gives no estimator flags
            estimator = "ESTIMATOR_STATUS" if profile.vehicle.type == "px4" else "EKF_STATUS_REPORT"
            streams.append(StreamRate("estimator", "estimator_time_s", 0.5, estimator))
        return streams

    async def check_telemetry(self, vehicle: Vehicle) -> None:
        streams = self._needed_streams()
        seen: dict[str, set[float]] = {s.field: set() for s in streams}
        battery = False
        deadline = time.monotonic() + self.listen_s
        async with contextlib.aclosing(vehicle.subscribe(maxsize=4096)) as updates:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.listen_s):
                    async for t in updates:
                        for name, times in seen.items():
                            stamp = getattr(t, name)
                            if math.isfinite(stamp) and stamp <= deadline:
                                times.add(stamp)
                        battery = battery or t.battery_remaining_pct is not None
        rates = {s.name: max(0, len(seen[s.field]) - 1) / self.listen_s for s in streams}
        slow = [s for s in streams if rates[s.name] < s.min_hz]
        summary = ", ".join(f"{name} {hz:.1f} Hz" for name, hz in rates.items())
        if not battery and self.profile.vehicle.type != "tello":
            summary += "; no battery reading (the battery failsafe cannot act)"
        if slow:
            worst = slow[0]
            self._add(
                "telemetry",
                "fail",
                f"{summary}: {worst.name} under {worst.min_hz:g} Hz",
                f"have the autopilot send {worst.message} at {worst.min_hz:g} Hz or more "
                "(the companion asks with SET_MESSAGE_INTERVAL; PX4: MAV_x_MODE / "
                "mavlink stream, ArduPilot: SRn_POSITION / SRn_EXTRA1), or lower "
                "rates.control_hz",
            )
        else:
            self._add(
                "telemetry",
                "warn" if not battery else "pass",
                summary,
                "have the autopilot send SYS_STATUS or BATTERY_STATUS",
            )

    async def check_camera(self, vehicle: Vehicle | None) -> None:
        from companion.builders import build_camera, planner_uses_camera

        profile = self.profile
        needs = planner_uses_camera(profile)
        source = build_camera(profile)
        if source is None:
            if needs:
                self._add(
                    "camera",
                    "fail",
                    f"planner {profile.planner.type} flies by camera, but camera.type is none",
                    "add a camera: section",
                )
            else:
                self._add("camera", "skip", "no camera: section (the planner needs none)")
            return
        if profile.camera.type == "tello" and vehicle is None:
            self._add("camera", "skip", "the Tello streams video only to a connected companion")
            return
        try:
            async with source:
                first = await source.wait_first_frame(timeout_s=FIRST_FRAME_TIMEOUT_S)
                started, count, last = time.monotonic(), 0, first
                with contextlib.suppress(TimeoutError, VlflyError):
                    async for frame in source.frames(timeout_s=1.0):
                        count, last = count + 1, frame
                        if time.monotonic() - started >= self.listen_s:
                            break
                elapsed = max(time.monotonic() - started, 1e-3)
        except (TimeoutError, LinkLostError):
            # A camera the profile names and that sends nothing fails even where the planner
            # flies without it: the flight's record and the operator's view would be blind.
            self._add(
                "camera",
                "fail",
                f"no frame from {source.describe()} in {FIRST_FRAME_TIMEOUT_S:g} s",
                self._camera_fix(),
            )
            return
        except (VlflyError, OSError) as error:
            self._add("camera", "fail", f"{source.describe()}: {error}", self._camera_fix())
            return
        height, width = last.image_rgb.shape[:2]
        self._frame_shape = (height, width)
        fps = count / elapsed
        need_hz = self._plan_hz() if needs else 1.0
        detail = (
            f"{source.describe()}: {width}x{height} at {fps:.1f} fps, age {last.age_s * 1e3:.0f} ms"
        )
        want = (getattr(profile.camera, "width", width), getattr(profile.camera, "height", height))
        if fps < need_hz:
            self._add(
                "camera",
                "fail" if needs else "warn",
                f"{detail}; under {need_hz:g} fps",
                "raise the camera's frame rate to the planner's plan rate or more",
            )
        elif (width, height) != want:
            self._add(
                "camera",
                "warn",
                f"{detail}; the profile says {want[0]}x{want[1]}",
                "set camera.width / camera.height to what the camera sends (frames are "
                "resized for the planner either way)",
            )
        else:
            self._add("camera", "pass", detail)

    def _camera_fix(self) -> str:
        camera = self.profile.camera
        if camera.type == "rtp":
            return (
                f"send H.264/RTP to UDP {camera.port} on this machine (SITL: the simulator's "
                "--video-port; a real camera: gst-launch or the camera's RTP output), or set "
                "camera.port / camera.sdp"
            )
        if camera.type == "tello":
            return (
                "the Tello answered but sent no video: check UDP 11111 is free and not firewalled"
            )
        return "check camera.source opens with OpenCV on this machine"

    # --- the models --------------------------------------------------------------------------

    def _plan_hz(self) -> float:
        planner = self.profile.planner
        return float(getattr(planner, "plan_hz", None) or 4.0)

    def check_planner(self) -> None:
        profile = self.profile
        if profile.planner.type != "vint":
            self._add("planner", "skip", f"planner {profile.planner.type} loads no model")
            return
        from companion.builders import build_vlfly_navigator

        started = time.perf_counter()
        try:
            navigator = build_vlfly_navigator(profile)
        except (ConfigError, VlflyError) as error:
            self._add(
                "planner",
                "fail",
                str(error),
                "correct the planner: section's paths "
                "(planner.route from `vlfly route record`, planner.checkpoint)",
            )
            return
        loaded_s = time.perf_counter() - started
        height, width = self._frame_shape or (
            getattr(profile.camera, "height", 120),
            getattr(profile.camera, "width", 160),
        )
        frames = np.random.default_rng(0).integers(0, 256, (4, height, width, 3), np.uint8)
        # One plan as the mission makes it: the ViNT step for each route node in the window
        # around the current one (2 x radius + 1), mirrored too where the profile says so.
        route_nodes = len(navigator.route)
        window = list(range(min(route_nodes, 2 * profile.planner.radius + 1)))
        times = []
        for i in range(PLANNER_WARMUP + PLANNER_STEPS):
            t0 = time.perf_counter()
            navigator.predict(frames[i % len(frames)], window)
            times.append(time.perf_counter() - t0)
        p50_ms = 1e3 * float(np.median(times[PLANNER_WARMUP:]))
        period_ms = 1e3 * navigator.plan_period_s
        detail = (
            f"ViNT loaded in {loaded_s:.1f} s, route {route_nodes} nodes; a plan over "
            f"{len(window)} nodes at {width}x{height} takes p50 {p50_ms:.0f} ms, "
            f"plan period {period_ms:.0f} ms"
        )
        fix = (
            "lower planner.plan_hz or planner.radius, turn planner.mirror_average off, raise "
            "planner.threads, or fly a faster companion computer"
        )
        if p50_ms > period_ms:
            self._add("planner", "fail", f"{detail}: slower than the plan rate", fix)
        elif p50_ms > 0.5 * period_ms:  # the control loop shares the cores with it
            self._add("planner", "warn", f"{detail}: over half the period", fix)
        else:
            self._add("planner", "pass", detail)

    def check_grounding(self) -> None:
        config = self.profile.grounding
        if config is None:
            self._add("grounding", "skip", "no grounding: section (no --instruction possible)")
            return
        from companion.grounding import Grounder

        try:
            grounder = Grounder(config)
        except (ConfigError, VlflyError, OSError) as error:
            self._add(
                "grounding",
                "fail",
                str(error),
                "check grounding.pool, the retriever's weights file and the encoder's backend",
            )
            return
        ms = grounder.setup_ms
        self._add(
            "grounding",
            "pass",
            f"{config.encoder.type} + {config.retriever.type}, "
            f"{len(grounder.pool.entries)} goal images in {grounder.pool_dir}; loaded in "
            f"{ms['load_models'] / 1e3:.1f} s, pool {ms['prepare_pool'] / 1e3:.1f} s",
        )

    # --- the disk ----------------------------------------------------------------------------

    def check_disk(self) -> None:
        # Where flights are recorded (the profile's recorder.dir) unless --log-dir says.
        folder = self.log_dir
        if folder is None:
            folder = self.profile.recorder.dir if self.profile is not None else Path("out")
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=folder):
                pass
            free_gib = shutil.disk_usage(folder).free / 2**30
        except OSError as error:
            self._add(
                "disk",
                "fail",
                f"cannot write in {folder}: {error}",
                "set recorder.dir (or --log-dir) to a folder this user can write",
            )
            return
        detail = f"{folder}: {free_gib:.1f} GiB free"
        if free_gib < MIN_FREE_GIB:
            self._add(
                "disk",
                "fail",
                f"{detail}, under {MIN_FREE_GIB:g} GiB",
                "free space, or set recorder.dir (or --log-dir) elsewhere",
            )
        else:
            self._add("disk", "pass", detail)


def heartbeat_sources(url: str, listen_s: float) -> set[tuple[int, int, int]]:
    """(system, component, MAV_TYPE) of every HEARTBEAT heard on `url` within `listen_s`:
    what talks on a link where the expected autopilot did not answer."""
    from pymavlink.dialects.v20 import common as mavlink2

    from companion.vehicle.mavlink.transport import open_transport

    heard: set[tuple[int, int, int]] = set()
    try:
        transport = open_transport(url)
    except (OSError, ValueError):
        return heard
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    try:
        deadline = time.monotonic() + listen_s
        while time.monotonic() < deadline:
            for data, _ in transport.read(0.2):
                with contextlib.suppress(Exception):  # pymavlink raises on some garbage
                    for msg in parser.parse_buffer(data) or []:
                        if msg.get_type() == "HEARTBEAT":
                            heard.add((msg.get_srcSystem(), msg.get_srcComponent(), msg.type))
    finally:
        transport.close()
    return heard


def results_json(doctor: Doctor) -> dict[str, object]:
    return {"ok": doctor.ok, "checks": [asdict(r) for r in doctor.results]}
