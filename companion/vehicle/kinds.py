"""The vehicle kinds a profile's `vehicle.type` may name, and the backend each one builds.

A Gymnasium-style registry: each kind maps to a `"module:Class"` entry point, imported only
when a profile chooses it (flying PX4 imports no MAVSDK or Tello code). A backend class builds
itself from its `vehicle:` section with `from_config`; a new backend adds its config to
`VehicleConfig` and one entry here (a test keeps the two equal).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Annotated, Any, Protocol

from pydantic import Field

from companion.errors import ConfigError
from companion.vehicle.mavlink.config import MavlinkVehicleConfig
from companion.vehicle.mavsdk_config import MavsdkVehicleConfig
from companion.vehicle.tello_config import TelloVehicleConfig

if TYPE_CHECKING:
    from companion.vehicle.base import Vehicle

#: The `vehicle:` section: one config per backend, chosen by its `type:` key.
VehicleConfig = Annotated[
    MavlinkVehicleConfig | TelloVehicleConfig | MavsdkVehicleConfig, Field(discriminator="type")
]

#: kind (`vehicle.type`) -> the backend class, "module:Class".
VEHICLE_KINDS: dict[str, str] = {
    "px4": "companion.vehicle.mavlink.vehicle:MavlinkVehicle",
    "ardupilot": "companion.vehicle.mavlink.vehicle:MavlinkVehicle",
    "tello": "companion.vehicle.tello:TelloVehicle",
    "mavsdk": "companion.vehicle.mavsdk_vehicle:MavsdkVehicle",
}


class VehicleBackend(Protocol):
    """What a registered backend class offers besides the `Vehicle` interface."""

    @classmethod
    def from_config(cls, config: Any, *, stream_video: bool = False) -> Vehicle:
        """The vehicle its `vehicle:` section describes; `stream_video`: the profile's camera
        is the vehicle's own (`camera.type: tello`; validation allows it only for a Tello)."""
        ...


def vehicle_class(kind: str) -> VehicleBackend:
    """The backend class for `kind`, imported now; a `ConfigError` naming `vehicle.type` for
    a kind not registered or a backend that does not import (a missing extra)."""
    entry = VEHICLE_KINDS.get(kind)
    if entry is None:
        raise ConfigError(
            f"vehicle.type {kind!r}: not a registered vehicle kind; use one of "
            f"{sorted(VEHICLE_KINDS)}"
        )
    module_name, _, name = entry.partition(":")
    try:
        backend: VehicleBackend = getattr(importlib.import_module(module_name), name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"vehicle.type {kind!r}: cannot import {entry} ({exc})") from None
    return backend


def build_vehicle(config: VehicleConfig, *, stream_video: bool = False) -> Vehicle:
    """The backend a `vehicle:` section names, built from that section."""
    return vehicle_class(config.type).from_config(config, stream_video=stream_video)
