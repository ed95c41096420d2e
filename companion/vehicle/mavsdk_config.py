"""The `vehicle:` section of a MAVSDK profile (`type: mavsdk`), read by
`MavsdkVehicle.from_config`. Pydantic only: loading a profile imports no MAVSDK."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from companion.config_base import CONNECT_WAIT_MAX_S, StrictConfig


class MavsdkVehicleConfig(StrictConfig):
    """PX4 through MAVSDK (`pip install 'vlfly-companion[mavsdk]'`), for stacks built on it."""

    type: Literal["mavsdk"]
    connection: str = Field(
        default="udpin://0.0.0.0:14540",
        description="MAVSDK URL: udpin://HOST:PORT, udpout://, tcpin://, tcpout:// or "
        "serial:///dev/ttyACM0:57600",
    )
    heartbeat_timeout_s: float = Field(default=3.0, gt=0, le=60)
    connect_timeout_s: float = Field(default=30.0, gt=0, le=CONNECT_WAIT_MAX_S)
    ready_timeout_s: float = Field(default=60.0, gt=0, le=CONNECT_WAIT_MAX_S)

    @model_validator(mode="after")
    def _check_url(self) -> MavsdkVehicleConfig:
        schemes = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")
        if not self.connection.startswith(schemes):
            raise ValueError(
                f"connection {self.connection!r} is not a MAVSDK URL; use udpin://HOST:PORT, "
                "udpout://HOST:PORT, tcpin://, tcpout:// or serial://DEVICE:BAUD"
            )
        return self
