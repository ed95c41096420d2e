"""The companion's few, meaningful error types."""

from __future__ import annotations


class VlflyError(Exception):
    """Base of every error the companion raises on purpose."""


class ConfigError(VlflyError):
    """A mission profile or setting is wrong; the message names file, field and allowed values."""


class LinkLostError(VlflyError):
    """The autopilot (or camera) link is gone: no heartbeat / frame within the timeout."""


class VehicleRejected(VlflyError):
    """The autopilot refused a command; carries the MAVLink command id and MAV_RESULT."""

    def __init__(self, command: int, result: int, detail: str = "") -> None:
        self.command = command
        self.result = result
        super().__init__(f"command {command} rejected with MAV_RESULT {result}. {detail}".strip())


class NotReadyError(VlflyError):
    """The vehicle is connected but not ready to fly (no position, estimator not usable)."""


class OperatorTookOver(VlflyError):
    """A pilot or GCS changed the flight mode away from the companion's mode."""

    def __init__(self, mode: str) -> None:
        self.mode = mode
        super().__init__(f"operator took over: vehicle now in {mode}; companion stopped streaming")


class SafetyTrip(VlflyError):
    """The safety supervisor stopped the mission; carries the reason."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


class ModelUnavailable(VlflyError):
    """A model backend cannot be loaded (missing package, file or weights)."""
