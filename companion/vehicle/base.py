"""The `Vehicle` interface every backend (PX4/ArduPilot over MAVLink, Tello, ...) implements.

Contract in one paragraph: a Vehicle is an async context manager (connect on enter, close on
exit). Telemetry is read once by the backend and kept in a latest-value cache that any number
of consumers subscribe to through bounded queues (a slow consumer loses old snapshots, never
slows the reader). Commands either succeed or raise one of the errors in `companion.errors`.
From arming to disarming, when anyone other than the companion (pilot, GCS, an autopilot
failsafe) changes the flight mode, `operator_took_over` is set and stays set; from then on every
command that would move the vehicle or change its mode raises `OperatorTookOver`: the companion
never takes control back by itself. Likewise, once the safety supervisor has handed the vehicle
to the autopilot (`latch_hand_over`: hold, return, land, or a stop decided on the ground),
`arm`, `takeoff` and `start_velocity_control` raise `SafetyTrip` until the process ends: a
hand-over is final in every phase, and nothing in the companion undoes its own safety decision.

This module has no MAVLink in it, so a Tello backend can reuse the fan-out machinery below.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import math
from abc import ABC, abstractmethod
from collections.abc import AsyncIterator, Callable
from dataclasses import asdict, dataclass, fields, replace
from types import TracebackType
from typing import Any, ClassVar, Self

from companion.errors import CommandTimeout as CommandTimeout  # re-exported: its old home
from companion.errors import LinkLostError, OperatorTookOver, SafetyTrip
from companion.types import PositionNed, Telemetry, VelocityCommand


class SafeMode(enum.StrEnum):
    """The autopilot's own modes the safety supervisor hands the vehicle to."""

    HOLD = "hold"  # PX4 AUTO.LOITER, ArduCopter LOITER (or BRAKE)
    RETURN = "return"  # RTL
    LAND = "land"


class CompanionHealth(enum.StrEnum):
    """What the companion's own HEARTBEAT says about it (MAV_STATE), so a GCS shows it."""

    STANDBY = "standby"  # not flying a mission (before take-off, after it, operator in charge)
    ACTIVE = "active"  # flying the mission
    CRITICAL = "critical"  # a failsafe is acting


@dataclass(frozen=True)
class AutopilotLimits:
    """The autopilot's own motion limits, read from its parameters at connect (None: unknown).

    The companion's axis limits are capped at the speeds (the autopilot would clip a faster
    setpoint anyway, and a fence sized for the faster one would be sized wrongly), and the
    predictive fence brakes with the acceleration (PX4 MPC_ACC_HOR, ArduCopter's position
    controller). `source` names the parameters, for the warning that quotes them.
    """

    horizontal_speed_m_s: float | None = None  # PX4 MPC_XY_VEL_MAX, ArduCopter WPNAV_SPEED
    up_speed_m_s: float | None = None  # PX4 MPC_Z_VEL_MAX_UP, ArduCopter PILOT_SPEED_UP
    down_speed_m_s: float | None = None  # PX4 MPC_Z_VEL_MAX_DN, ArduCopter PILOT_SPEED_DN
    horizontal_accel_m_s2: float | None = None  # PX4 MPC_ACC_HOR, ArduCopter WPNAV_ACCEL
    source: tuple[str, ...] = ()  # the parameter names the values came from

    @classmethod
    def from_params(
        cls, values: dict[str, float], table: dict[str, tuple[str, float]]
    ) -> AutopilotLimits:
        """From parameters read at connect; `table`: name -> (field, scale to SI units).
        Missing, non-finite or non-positive values stay unknown."""
        usable = {
            name: value
            for name, value in values.items()
            if name in table and math.isfinite(value) and value > 0
        }
        fields = {table[name][0]: value * table[name][1] for name, value in usable.items()}
        return cls(**fields, source=tuple(name for name in table if name in usable))


@dataclass(frozen=True)
class VehicleCapabilities:
    """What a backend can do beyond the `Vehicle` verbs, stated by each backend (its class's
    `capabilities`), so the app asks instead of probing for methods."""

    # Answers the MAVLink commands a GCS addresses to the companion's own component
    # (`on_command`, `send_heartbeat`: the operator desk, `operator.mavlink`).
    gcs_commands: bool = False


@dataclass(frozen=True)
class ModeChange:
    """A flight-mode change seen in telemetry; `by_companion` False means someone else did it."""

    old_mode: str
    new_mode: str
    custom_mode: int
    by_companion: bool
    time_s: float


@dataclass(frozen=True)
class VehicleCounters:
    """Link health and command bookkeeping, a snapshot (backends keep their own running copy)."""

    messages_received: int = 0
    bad_packets: int = 0  # undecodable bytes / bad CRC, dropped
    bad_datagrams: int = 0  # UDP datagrams from the autopilot that held any bad bytes
    dropped_datagrams: int = 0  # ... that held anything dropped (bad, unknown, foreign, invalid)
    read_errors: int = 0  # socket errors / failed reconnects in the reader
    unknown_messages: int = 0  # valid frame, message id not in our dialect
    foreign_datagrams: int = 0  # UDP datagrams from an address other than the autopilot's
    foreign_messages: int = 0  # valid messages from another system / component, ignored
    invalid_values: int = 0  # decodable messages with impossible content (NaN position, ...)
    signature_rejected: int = 0  # unsigned, wrongly signed or replayed (signing on)
    heartbeats_sent: int = 0
    setpoints_sent: int = 0
    commands_sent: int = 0  # every transmission, retries included
    commands_acked: int = 0  # accepted
    commands_rejected: int = 0
    command_timeouts: int = 0
    link_losses: int = 0
    inbound_commands: int = 0  # COMMAND_LONG / COMMAND_INT addressed to the companion, answered
    inbound_commands_refused: int = 0  # ... from a system not allowed to command it (dropped)


VEHICLE_COUNTER_NAMES = tuple(f.name for f in fields(VehicleCounters))


class TelemetryHub:
    """Latest-value cache plus bounded fan-out and predicate waiters, fed by one reader."""

    def __init__(self) -> None:
        self._latest = Telemetry()
        self._queues: set[asyncio.Queue[Telemetry]] = set()
        self._waiters: list[tuple[Callable[[Telemetry], bool], asyncio.Future[Telemetry]]] = []
        self.dropped = 0  # snapshots dropped from full subscriber queues, all subscribers

    @property
    def latest(self) -> Telemetry:
        return self._latest

    def publish(self, telemetry: Telemetry) -> None:
        """Store and fan out; call from the event loop thread only."""
        was_connected = self._latest.autopilot_connected
        self._latest = telemetry
        for queue in self._queues:
            if queue.full():
                queue.get_nowait()  # drop the oldest: consumers want the present
                self.dropped += 1
            queue.put_nowait(telemetry)
        if was_connected and not telemetry.autopilot_connected:
            self.fail_waiters(LinkLostError("autopilot heartbeat lost"))
            return
        still_waiting = []
        for predicate, future in self._waiters:
            if future.done():
                continue
            try:
                matched = predicate(telemetry)
            except Exception as exc:  # a broken predicate fails its own waiter only
                future.set_exception(exc)
                continue
            if matched:
                future.set_result(telemetry)
            else:
                still_waiting.append((predicate, future))
        self._waiters = still_waiting

    def update(self, **changes: Any) -> Telemetry:
        """Publish the latest snapshot with some fields replaced."""
        telemetry = replace(self._latest, **changes)
        self.publish(telemetry)
        return telemetry

    def fail_waiters(self, error: Exception) -> None:
        for _, future in self._waiters:
            if not future.done():
                future.set_exception(error)
        self._waiters = []

    async def subscribe(self, maxsize: int = 16) -> AsyncIterator[Telemetry]:
        """Yield the current snapshot, then every new one; oldest dropped when `maxsize` full."""
        queue: asyncio.Queue[Telemetry] = asyncio.Queue(maxsize=max(1, maxsize))
        queue.put_nowait(self._latest)
        self._queues.add(queue)
        try:
            while True:
                yield await queue.get()
        finally:
            self._queues.discard(queue)

    async def wait_until(
        self, predicate: Callable[[Telemetry], bool], timeout_s: float
    ) -> Telemetry:
        """First snapshot (current included) that satisfies `predicate`.

        Raises TimeoutError after `timeout_s`, LinkLostError if the link is or goes down.
        """
        if not self._latest.autopilot_connected:
            raise LinkLostError("not connected to the autopilot")
        if predicate(self._latest):
            return self._latest
        future: asyncio.Future[Telemetry] = asyncio.get_running_loop().create_future()
        self._waiters.append((predicate, future))
        try:
            return await asyncio.wait_for(future, timeout_s)
        finally:
            self._waiters = [(p, f) for p, f in self._waiters if f is not future]


class Vehicle(ABC):
    """A drone the companion can command. See the module docstring for the contract."""

    #: What this backend can do beyond the verbs below (none, unless a backend says so).
    capabilities: ClassVar[VehicleCapabilities] = VehicleCapabilities()

    def __init__(self) -> None:
        self._hub = TelemetryHub()
        self._operator_took_over = asyncio.Event()
        self._takeover_mode: str | None = None
        self._hand_over_reason: str | None = None  # the supervisor's final decision, latched
        # Filled by backends that can read the autopilot's parameters at connect.
        self.autopilot_limits = AutopilotLimits()
        self._mode_callbacks: list[Callable[[ModeChange], None]] = []
        # The link's bookkeeping, by VehicleCounters field name; a backend may add its own.
        self._counts: dict[str, int] = asdict(VehicleCounters())

    # --- lifecycle -------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        await self.connect()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    @abstractmethod
    async def connect(self, timeout_s: float = 30) -> None:
        """Open the link and return once the autopilot is heard (LinkLostError on timeout)."""

    @abstractmethod
    async def close(self) -> None:
        """Stop background work and release the link. Idempotent."""

    @property
    @abstractmethod
    def is_connected(self) -> bool:
        """True while the autopilot's heartbeat is fresh."""

    # --- telemetry -------------------------------------------------------------------------

    @property
    def telemetry(self) -> Telemetry:
        """Latest snapshot (never blocks)."""
        return self._hub.latest

    def subscribe(self, maxsize: int = 16) -> AsyncIterator[Telemetry]:
        """Async iterator of snapshots: the current one, then each update. Bounded, drop-oldest.

        Use `contextlib.aclosing(vehicle.subscribe())` to unsubscribe deterministically.
        """
        return self._hub.subscribe(maxsize)

    async def wait_until(
        self, predicate: Callable[[Telemetry], bool], timeout_s: float
    ) -> Telemetry:
        return await self._hub.wait_until(predicate, timeout_s)

    @abstractmethod
    async def wait_ready(self, timeout_s: float) -> Telemetry:
        """Return once the vehicle could fly: position (or its estimate), estimator and
        battery known and fresh. TimeoutError after `timeout_s`."""

    @property
    @abstractmethod
    def home(self) -> PositionNed | None:
        """Home (the take-off point) in the local frame; None until known."""

    # --- commands --------------------------------------------------------------------------

    @abstractmethod
    async def arm(self, ready_timeout_s: float = 20.0) -> None:
        """Arm the motors (where the vehicle has no arming, check what take-off would refuse);
        VehicleRejected if the vehicle refuses for longer than `ready_timeout_s`."""

    @abstractmethod
    async def takeoff(self, altitude_m: float) -> None:
        """Climb to `altitude_m` above home; returns once there (within tolerance)."""

    @abstractmethod
    async def start_velocity_control(self) -> None:
        """Enter the companion's mode (PX4 OFFBOARD after pre-streaming, ArduPilot GUIDED).

        Raises OperatorTookOver after a take-over: the vehicle is the pilot's until a new
        mission arms it. Start streaming setpoints (SetpointStreamer) before or right after
        this call.
        """

    @abstractmethod
    async def send_velocity(self, command: VelocityCommand) -> None:
        """Send one body-frame velocity + yaw-rate setpoint (no waiting for anything)."""

    @abstractmethod
    async def hover(self) -> None:
        """Send one "stop and hold here" setpoint (zero velocity)."""

    @abstractmethod
    async def land(self) -> None:
        """Land; returns once landed (and disarmed, if the autopilot disarms by itself)."""

    @abstractmethod
    async def disarm(self, timeout_s: float = 5.0) -> None:
        """Disarm on the ground, never forced (a stop decided before the climb); returns once
        disarmed. VehicleRejected where the autopilot refuses (in the air)."""

    @abstractmethod
    async def enter_safe_mode(self, mode: SafeMode) -> None:
        """Hand the vehicle to the autopilot's hold / return / land; returns once the vehicle
        shows that mode. Raises OperatorTookOver after a takeover (never overrides a pilot)."""

    @abstractmethod
    def send_safe_mode_blind(self, mode: SafeMode) -> None:
        """Send the command for `mode` once, without waiting for an answer (a dead downlink:
        the uplink may still work)."""

    @abstractmethod
    async def wait_landed(self, timeout_s: float) -> None:
        """Return once on the ground (and disarmed, if the autopilot disarms by itself).
        TimeoutError after `timeout_s`, OperatorTookOver if a pilot takes over meanwhile."""

    @abstractmethod
    def send_statustext(self, severity: str, text: str) -> None:
        """Tell the GCS: `severity` is a MAV_SEVERITY name without prefix ("warning")."""

    @abstractmethod
    def set_health(self, health: CompanionHealth) -> None:
        """What the companion's own heartbeat reports from now on."""

    @abstractmethod
    async def hand_back(self) -> None:
        """Stop commanding and leave the vehicle in a safe hold mode (no-op after a takeover)."""

    @property
    @abstractmethod
    def in_companion_mode(self) -> bool:
        """True while the vehicle is in the companion's mode (OFFBOARD / GUIDED)."""

    @property
    def counters(self) -> VehicleCounters:
        return VehicleCounters(**{name: self._counts[name] for name in VEHICLE_COUNTER_NAMES})

    # --- operator takeover -----------------------------------------------------------------

    @property
    def operator_took_over(self) -> asyncio.Event:
        """Set when someone else moved the vehicle out of the companion's mode; stays set."""
        return self._operator_took_over

    @property
    def takeover_mode(self) -> str | None:
        """The mode the vehicle was switched to at takeover (None if no takeover)."""
        return self._takeover_mode

    def on_mode_change(self, callback: Callable[[ModeChange], None]) -> Callable[[], None]:
        """Call `callback` on every mode change; returns a function that unregisters it."""
        self._mode_callbacks.append(callback)

        def unregister() -> None:
            with contextlib.suppress(ValueError):
                self._mode_callbacks.remove(callback)

        return unregister

    def _notify_mode_change(self, change: ModeChange) -> None:
        for callback in list(self._mode_callbacks):
            callback(change)

    def _flag_takeover(self, mode: str) -> None:
        self._takeover_mode = mode
        self._operator_took_over.set()

    def _clear_takeover(self) -> None:
        self._takeover_mode = None
        self._operator_took_over.clear()

    def _refuse_after_takeover(self, unknown_mode: str = "UNKNOWN") -> None:
        """Every command path starts here: after a take-over the vehicle is the pilot's."""
        if self._operator_took_over.is_set():
            raise OperatorTookOver(self._takeover_mode or unknown_mode)

    # --- the supervisor's hand-over ----------------------------------------------------------

    def latch_hand_over(self, reason: str) -> None:
        """The safety supervisor has decided to end the mission (hold, return, land, a stop on
        the ground): from now on `arm`, `takeoff` and `start_velocity_control` refuse. Set once;
        never cleared (a new mission is a new process)."""
        if self._hand_over_reason is None:
            self._hand_over_reason = reason

    @property
    def hand_over_reason(self) -> str | None:
        """Why the supervisor ended the mission (None while it has not)."""
        return self._hand_over_reason

    def _refuse_after_hand_over(self, what: str) -> None:
        """Arming, take-off and the companion's mode start here: after the supervisor's hand-over
        (or a pilot's take-over) none of them may happen any more."""
        self._refuse_after_takeover()
        if self._hand_over_reason is not None:
            raise SafetyTrip(f"{what} refused: the mission was ended ({self._hand_over_reason})")
