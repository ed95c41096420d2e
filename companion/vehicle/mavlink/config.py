"""The `vehicle:` section of a PX4 or ArduPilot profile (`type: px4 | ardupilot`), read by
`MavlinkVehicle.from_config`. Pydantic only: loading a profile imports no pymavlink."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from companion.config_base import CONNECT_WAIT_MAX_S, StrictConfig


class SigningConfig(StrictConfig):
    """MAVLink 2 signing with a shared secret, as PX4, ArduPilot, QGroundControl and MAVProxy
    use it. The file holds the 32-byte key as 64 hex digits, or a passphrase whose SHA-256 is
    the key (MAVProxy's `signing setup PASSPHRASE`)."""

    key_file: Path
    link_id: int = Field(default=0, ge=0, le=255)


class MavlinkVehicleConfig(StrictConfig):
    """A PX4 or ArduPilot autopilot reached over MAVLink."""

    type: Literal["px4", "ardupilot"]
    connection: str = Field(
        description="pymavlink URL: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial "
        "device such as /dev/ttyACM0"
    )
    baud: int = Field(default=57600, gt=0)
    autopilot_system_id: int = Field(
        default=1, ge=1, le=255, description="the flight controller's MAVLink system id"
    )
    autopilot_component_id: int = Field(default=1, ge=1, le=255)
    companion_system_id: int | None = Field(
        default=None, ge=1, le=255, description="ours; None: the autopilot's (MAVLink's advice)"
    )
    companion_component_id: int = Field(default=191, ge=1, le=255)
    heartbeat_timeout_s: float = Field(default=3.0, gt=0, le=60)
    connect_timeout_s: float = Field(default=30.0, gt=0, le=CONNECT_WAIT_MAX_S)
    ready_timeout_s: float = Field(
        default=60.0,
        gt=0,
        le=CONNECT_WAIT_MAX_S,
        description="for position, estimator and arming after connecting",
    )
    signing: SigningConfig | None = None
    # The companion's hold on ArduCopter: BRAKE holds position without pilot input; LOITER
    # follows the sticks (with no RC, as in SITL, it descends).
    ardupilot_hold: Literal["LOITER", "BRAKE"] = "BRAKE"

    # Renamed: refused with a message that says what to write instead.
    system_id: None = Field(default=None, exclude=True)
    component_id: None = Field(default=None, exclude=True)

    @field_validator("system_id", "component_id", mode="before")
    @classmethod
    def _renamed(cls, value: object, info: ValidationInfo) -> None:
        new = {"system_id": "autopilot_system_id", "component_id": "companion_component_id"}
        raise ValueError(
            f"renamed: '{new[str(info.field_name)]}' (the autopilot's id is 'autopilot_system_id', "
            "the companion's own 'companion_system_id', default the same)"
        )

    @model_validator(mode="after")
    def _check_url(self) -> MavlinkVehicleConfig:
        url = self.connection
        schemes = ("udpin:", "udpout:", "udp:", "tcp:", "/dev/", "COM")
        if not url.startswith(schemes):
            raise ValueError(
                f"connection {url!r} is not a pymavlink URL; use udpin:HOST:PORT, "
                "udpout:HOST:PORT, tcp:HOST:PORT or a serial device path"
            )
        return self
