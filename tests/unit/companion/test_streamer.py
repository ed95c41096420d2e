"""SetpointStreamer against a small in-process recording Vehicle (a test double of our own
interface: the streamer only needs send_velocity / hover / operator_took_over)."""

from __future__ import annotations

import asyncio
import functools
import time
from collections.abc import Callable, Coroutine
from typing import Any

import pytest

from companion.errors import OperatorTookOver
from companion.streamer import SetpointStreamer
from companion.types import VelocityCommand
from companion.vehicle.base import CompanionHealth, SafeMode, Vehicle, VehicleCounters


def run_async(fn: Callable[[], Coroutine[Any, Any, None]]) -> Callable[[], None]:
    """No pytest-asyncio here: each test runs its coroutine in a fresh event loop."""

    @functools.wraps(fn)
    def wrapper() -> None:
        asyncio.run(fn())

    return wrapper


class RecordingVehicle(Vehicle):
    """Records (loop time, command) for every setpoint; no link at all."""

    def __init__(self) -> None:
        super().__init__()
        self.sent: list[tuple[float, VelocityCommand]] = []
        self.closed = False

    async def connect(self, timeout_s: float = 30) -> None:
        return None

    async def close(self) -> None:
        self.closed = True

    @property
    def is_connected(self) -> bool:
        return not self.closed

    async def wait_ready(self, timeout_s: float):
        return self.telemetry

    @property
    def home(self):
        return None

    async def arm(self, ready_timeout_s: float = 20.0) -> None:
        return None

    async def takeoff(self, altitude_m: float) -> None:
        return None

    async def start_velocity_control(self) -> None:
        self._clear_takeover()

    async def send_velocity(self, command: VelocityCommand) -> None:
        if self.operator_took_over.is_set():
            raise OperatorTookOver(self.takeover_mode or "?")
        self.sent.append((asyncio.get_running_loop().time(), command))

    async def hover(self) -> None:
        await self.send_velocity(VelocityCommand.hover(time.monotonic()))

    async def land(self) -> None:
        return None

    async def disarm(self, timeout_s: float = 5.0) -> None:
        return None

    async def hand_back(self) -> None:
        return None

    async def enter_safe_mode(self, mode: SafeMode) -> None:
        return None

    def send_safe_mode_blind(self, mode: SafeMode) -> None:
        return None

    async def wait_landed(self, timeout_s: float) -> None:
        return None

    def send_statustext(self, severity: str, text: str) -> None:
        return None

    def set_health(self, health: CompanionHealth) -> None:
        return None

    @property
    def in_companion_mode(self) -> bool:
        return not self.operator_took_over.is_set()

    @property
    def counters(self) -> VehicleCounters:
        return VehicleCounters(setpoints_sent=len(self.sent))

    def take_over(self, mode: str) -> None:
        self._flag_takeover(mode)


@run_async
async def test_streams_latest_command_at_the_rate() -> None:
    vehicle = RecordingVehicle()
    command = VelocityCommand(1.0, 0.0, 0.0, 0.1, time_s=time.monotonic())
    async with SetpointStreamer(vehicle, rate_hz=50.0, stale_after_s=10.0) as streamer:
        streamer.set(command)
        await asyncio.sleep(1.0)
    stats = streamer.stats
    # ~50 sends in 1 s; loose bounds because the machine is shared.
    assert 35 <= len(vehicle.sent) <= 56
    assert stats.sent == len(vehicle.sent)
    assert 40.0 <= stats.achieved_rate_hz <= 55.0
    assert all(c == command for _, c in vehicle.sent[1:])
    assert stats.stale_ticks <= 1  # only a tick before set() could be stale
    assert streamer.stop_reason == "closed"


@run_async
async def test_absolute_deadlines_do_not_drift() -> None:
    vehicle = RecordingVehicle()
    async with SetpointStreamer(vehicle, rate_hz=20.0) as streamer:
        await asyncio.sleep(2.0)
    times = [t for t, _ in vehicle.sent]
    # With next += period, send k happens near start + k/20 s, whatever each sleep overshot.
    start = times[0]
    worst = max(abs((t - start) - k * streamer.period_s) for k, t in enumerate(times))
    assert worst < 0.05 + streamer.stats.skipped_ticks * streamer.period_s


@run_async
async def test_hovers_when_latest_command_is_stale() -> None:
    vehicle = RecordingVehicle()
    async with SetpointStreamer(vehicle, rate_hz=40.0, stale_after_s=0.3) as streamer:
        streamer.set(VelocityCommand(2.0, 0.5, 0.0, 0.0, time_s=time.monotonic()))
        await asyncio.sleep(0.15)
        fresh = len(vehicle.sent)
        await asyncio.sleep(0.6)  # the command is now older than 0.3 s
    moving = [c for _, c in vehicle.sent if not c.is_hover]
    assert fresh >= 2 and len(moving) >= 2
    assert vehicle.sent[-1][1].is_hover
    assert streamer.stats.stale_ticks >= 5
    # once stale, it stays hover (nothing fresh arrived)
    first_hover = next(i for i, (_, c) in enumerate(vehicle.sent) if i > 0 and c.is_hover)
    assert all(c.is_hover for _, c in vehicle.sent[first_hover:])


@run_async
async def test_hovers_before_any_command() -> None:
    vehicle = RecordingVehicle()
    async with SetpointStreamer(vehicle, rate_hz=20.0):
        await asyncio.sleep(0.3)
    assert vehicle.sent and all(c.is_hover for _, c in vehicle.sent)


@run_async
async def test_stops_on_operator_takeover_and_never_restarts() -> None:
    vehicle = RecordingVehicle()
    async with SetpointStreamer(vehicle, rate_hz=50.0, stale_after_s=10.0) as streamer:
        streamer.set(VelocityCommand(1.0, 0.0, 0.0, 0.0, time_s=time.monotonic()))
        await asyncio.sleep(0.3)
        vehicle.take_over("POSCTL")
        taken_at = asyncio.get_running_loop().time()
        await asyncio.wait_for(streamer.stopped.wait(), 2.0)
        count = len(vehicle.sent)
        streamer.set(VelocityCommand(1.0, 0.0, 0.0, 0.0, time_s=time.monotonic()))
        await asyncio.sleep(0.3)
        assert len(vehicle.sent) == count
        assert not streamer.running
    assert "POSCTL" in (streamer.stop_reason or "")
    assert all(t <= taken_at for t, _ in vehicle.sent)


@run_async
async def test_never_sends_after_close() -> None:
    vehicle = RecordingVehicle()
    streamer = SetpointStreamer(vehicle, rate_hz=100.0)
    async with streamer:
        await asyncio.sleep(0.2)
    closed_at = asyncio.get_running_loop().time()
    count = len(vehicle.sent)
    await asyncio.sleep(0.2)
    assert len(vehicle.sent) == count > 0
    assert all(t <= closed_at for t, _ in vehicle.sent)


@run_async
async def test_keeps_rate_while_a_planner_thread_burns_cpu() -> None:
    def planner() -> int:
        # pure-Python work holds the GIL: the worst case for the loop thread
        total = 0
        for i in range(300_000):
            total += i * i
        return total

    vehicle = RecordingVehicle()
    async with SetpointStreamer(vehicle, rate_hz=20.0) as streamer:
        deadline = asyncio.get_running_loop().time() + 1.5
        while asyncio.get_running_loop().time() < deadline:
            await asyncio.to_thread(planner)
    stats = streamer.stats
    assert 15.0 <= stats.achieved_rate_hz <= 22.0
    assert stats.interval_error_p50_s < 0.02  # loose: shared 2-core machine


def test_rejects_nonpositive_rate() -> None:
    with pytest.raises(ValueError):
        SetpointStreamer(RecordingVehicle(), rate_hz=0.0)
