"""Wiring: fly a mission with the vehicle, camera and navigator a profile names, and close
everything, whatever happens (signals, the operator links, the flight recorder).

The parts are built in `companion.builders`; the names re-exported below are imported from here
by the CLI, `vlfly doctor` and the demo.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import statistics
from collections.abc import Callable
from contextlib import AsyncExitStack
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from companion.builders import build_camera, build_vehicle, planner_uses_camera
from companion.camera.base import Frame, FrameSource
from companion.control import Navigator
from companion.control.config import VintPlannerConfig
from companion.events import EventFanOut
from companion.mission import MissionResult, MissionRunner
from companion.profile import MissionProfile
from companion.vehicle.base import Vehicle

if TYPE_CHECKING:
    from companion.operator.mavlink_desk import MavlinkCommandDesk
    from companion.operator.mqtt_link import MqttOperatorLink
    from companion.vehicle.mavlink.vehicle import MavlinkVehicle

log = logging.getLogger(__name__)


@dataclass
class CameraLog:
    """What the camera delivered during a mission (frame ages, a few sample frames)."""

    frames: int = 0
    ages_s: list[float] = field(default_factory=list)
    samples: list[Frame] = field(default_factory=list)
    decode_errors: int = 0
    packets_invalid: int = 0

    def summary(self) -> dict[str, float | int | None]:
        ages = sorted(self.ages_s)

        def pct(q: float) -> float | None:
            return round(1000 * ages[min(len(ages) - 1, int(q * len(ages)))], 1) if ages else None

        return {
            "frames": self.frames,
            "frame_age_p50_ms": round(1000 * statistics.median(ages), 1) if ages else None,
            "frame_age_p99_ms": pct(0.99),
            "decode_errors": self.decode_errors,
            "packets_invalid": self.packets_invalid,
        }


async def _watch_camera(source: FrameSource, log_: CameraLog, sample_every: int = 30) -> None:
    async for frame in source.frames():
        log_.frames += 1
        log_.ages_s.append(frame.age_s)
        if log_.frames % sample_every == 1 and len(log_.samples) < 8:
            log_.samples.append(frame)


class StopSignals:
    """SIGINT / SIGTERM during a mission: the first asks the supervisor for a controlled stop
    (SIGTERM, systemd's stop, means the same), the second for hold at once; a third stops
    waiting. Before the mission has started, a signal cancels what is running (connecting)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.runner: MissionRunner | None = None
        self.count = 0
        self._task: asyncio.Task[Any] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    def __enter__(self) -> StopSignals:
        self._loop = asyncio.get_running_loop()
        self._task = asyncio.current_task()
        for sig in self.SIGNALS:
            self._loop.add_signal_handler(sig, self._on_signal, sig)
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._loop is not None
        for sig in self.SIGNALS:
            self._loop.remove_signal_handler(sig)

    def _on_signal(self, sig: signal.Signals) -> None:
        self.count += 1
        log.warning("%s received (%d)", signal.Signals(sig).name, self.count)
        if self.runner is None:
            if self._task is not None:
                self._task.cancel()
            return
        if self.runner.request_stop() > 2:
            self.runner.abandon()


def _attach_mavlink_desk(
    profile: MissionProfile, vehicle: Vehicle, runner: MissionRunner
) -> MavlinkCommandDesk | None:
    """GCS commands addressed to the companion (operator.mavlink) go to the runner's desk."""
    if not profile.operator.mavlink.enabled:
        return None
    if not vehicle.capabilities.gcs_commands:
        log.warning(
            "operator.mavlink: the %s backend reads no MAVLink commands addressed to the "
            "companion; the operator's link is MQTT (operator.mqtt)",
            profile.vehicle.type,
        )
        return None
    from companion.operator.mavlink_desk import MavlinkCommandDesk

    gcs = cast("MavlinkVehicle", vehicle)  # what `gcs_commands` declares it has
    sup = runner.supervisor
    desk = MavlinkCommandDesk(
        runner.operator, sup.final, lambda: sup.ended_in_known_state, gcs.send_heartbeat
    )
    gcs.on_command(desk, frozenset(profile.operator.mavlink.allowed_systems))
    return desk


async def _start_mqtt_link(
    profile: MissionProfile,
    runner: MissionRunner,
    goal: dict[str, Any] | None,
    stack: AsyncExitStack,
) -> MqttOperatorLink | None:
    """operator.mqtt: the MQTT operator link, in the background for the mission's length."""
    config = profile.operator.mqtt
    if config is None:
        return None
    from companion.operator.mqtt_link import MqttOperatorLink
    from companion.operator.telemetry import TelemetrySnapshot

    link = MqttOperatorLink(config, runner.operator, TelemetrySnapshot(runner, goal))
    if goal is not None:
        link.set_goal(goal)
    await stack.enter_async_context(link)
    return link


async def fly_mission(
    profile: MissionProfile,
    navigator: Navigator,
    *,
    sdp_path: Path | None = None,
    camera_wait_s: float = 10.0,
    progress: Callable[[str], None] | None = None,
    handle_signals: bool = True,
    goal: dict[str, Any] | None = None,
    recording: Path | None = None,
) -> tuple[MissionResult, CameraLog | None]:
    """Connect, fly the mission and close everything, whatever happens. With `handle_signals`,
    SIGINT / SIGTERM stop the mission through the safety supervisor (see `StopSignals`).
    `goal`: the grounded goal, shown to an MQTT operator. `recording`: the flight's MCAP file
    (None: none)."""
    signals = StopSignals()
    with signals if handle_signals else contextlib.nullcontext():
        return await _fly_mission(
            profile, navigator, sdp_path, camera_wait_s, progress, signals, goal, recording
        )


def recording_path(profile: MissionProfile, when: float | None = None) -> Path:
    """Where `vlfly fly` records: ``recorder.dir/<profile name>-<UTC time>.mcap``."""
    import time

    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(when))
    name = "".join(c if c.isalnum() or c in "-_" else "_" for c in profile.name)
    return profile.recorder.dir / f"{name}-{stamp}.mcap"


def start_recorder(
    profile: MissionProfile, navigator: Navigator, path: Path, goal: dict[str, Any] | None
) -> Any:
    """A `FlightRecorder` for this flight, with the profile, the planner and the goal on it."""
    import yaml

    from companion.recorder import FlightRecorder
    from companion.recorder.planner_tap import tap_navigator

    config = profile.recorder
    recorder = FlightRecorder(
        path, camera_hz=config.camera_hz, max_bytes=int(config.max_mb * 2**20)
    )
    recorder.profile(yaml.safe_dump(profile.model_dump(mode="json"), sort_keys=False))
    if isinstance(profile.planner, VintPlannerConfig):
        tap_navigator(navigator, recorder, planner_record(profile.planner))
        route = navigator.info().route
        if route is not None and len(route):
            recorder.image("/goal/image", route.images[-1], "goal")
    if goal is not None:
        recorder.metadata("grounding", goal)
    return recorder


def planner_record(config: VintPlannerConfig) -> dict[str, Any]:
    """What `vlfly replay` needs to rebuild the planner: the checkpoint file and settings."""
    from models.planner.checkpoint import DEFAULT_CHECKPOINT, file_sha256

    checkpoint = Path(config.checkpoint or DEFAULT_CHECKPOINT)
    try:
        digest = file_sha256(checkpoint)
    except OSError:
        digest = ""
    return {
        "checkpoint": str(checkpoint),
        "checkpoint_sha256": digest,
        "threads": config.threads,
        "backend": config.backend,
    }


async def _fly_mission(
    profile: MissionProfile,
    navigator: Navigator,
    sdp_path: Path | None,
    camera_wait_s: float,
    progress: Callable[[str], None] | None,
    signals: StopSignals,
    goal: dict[str, Any] | None = None,
    recording: Path | None = None,
) -> tuple[MissionResult, CameraLog | None]:
    printer = progress or (lambda text: log.info("%s", text))
    recorder = None
    if recording is not None and profile.recorder.enabled:
        recorder = start_recorder(profile, navigator, recording, goal)
    # The progress line, then the recording's /log and records; the MQTT link joins later.
    events = EventFanOut(printer, recorder=recorder)
    try:
        result, camera_log = await _fly_connected(
            profile, navigator, sdp_path, camera_wait_s, signals, goal, events, recorder
        )
        if recorder is not None:
            recorder.result(result.summary())
    finally:
        if recorder is not None:
            recorder.close()
    if recorder is not None:
        result.mcap, result.recorder = str(recording), asdict(recorder.stats)
    return result, camera_log


async def _fly_connected(
    profile: MissionProfile,
    navigator: Navigator,
    sdp_path: Path | None,
    camera_wait_s: float,
    signals: StopSignals,
    goal: dict[str, Any] | None,
    events: EventFanOut,
    recorder: Any,
) -> tuple[MissionResult, CameraLog | None]:
    say = events.announce
    camera = build_camera(profile, sdp_path)
    camera_log = CameraLog() if camera else None
    async with AsyncExitStack() as stack:
        watcher = None

        async def first_frame() -> asyncio.Task[None]:
            first = await camera.wait_first_frame(timeout_s=camera_wait_s)
            say(f"camera: first frame {first.image_rgb.shape[1]}x{first.image_rgb.shape[0]}")
            return asyncio.create_task(_watch_camera(camera, camera_log), name="camera-log")

        # A Tello streams only after `streamon`, which its backend sends once connected.
        video_after_connect = profile.camera.type == "tello"
        if camera is not None:
            await stack.enter_async_context(camera)
            if not video_after_connect:
                watcher = await first_frame()
        vehicle = build_vehicle(profile)
        stack.push_async_callback(vehicle.close)
        await vehicle.connect(timeout_s=profile.vehicle.connect_timeout_s)
        say(f"connected to the {profile.vehicle.type} autopilot at {profile.vehicle.connection}")
        if camera is not None and video_after_connect:
            watcher = await first_frame()
        uses_camera = planner_uses_camera(profile)
        runner = MissionRunner(
            profile,
            vehicle,
            navigator,
            frame_provider=camera.latest if camera and uses_camera else None,
            camera=camera,
            uses_camera=uses_camera,
            events=events,
            recorder=recorder,
        )
        signals.runner = runner
        desk = _attach_mavlink_desk(profile, vehicle, runner)
        mqtt = await _start_mqtt_link(profile, runner, goal, stack)
        if mqtt is not None:
            events.listen(mqtt.event)
        try:
            result = await runner.run()
        finally:
            signals.runner = None
            if desk is not None:
                cast("MavlinkVehicle", vehicle).on_command(None, frozenset())
            if watcher is not None:
                watcher.cancel()
        if desk is not None:
            result.operator.update(
                mavlink_unsupported=desk.unsupported, mavlink_malformed=desk.malformed
            )
        if mqtt is not None:
            result.operator["mqtt"] = mqtt.stats()
        if camera is not None:
            stats = camera.stats
            camera_log.decode_errors = stats.decode_errors
            camera_log.packets_invalid = stats.packets_invalid
    return result, camera_log
