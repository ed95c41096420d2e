"""The `vehicle:` section of a Tello profile (`type: tello`), read by
`TelloVehicle.from_config`. Pydantic only: loading a profile imports no Tello code."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from companion.config_base import CONNECT_WAIT_MAX_S, StrictConfig


class StickCalibrationConfig(StrictConfig):
    """Tello `rc` sticks per unit of velocity (measure with `vlfly tello calibrate`): the drone
    moves at `rc / rc_per_m_s` for sticks beyond `dead_band`, not at all inside it."""

    rc_per_m_s: float = Field(default=100.0, gt=0, le=1000)
    rc_per_m_s_vertical: float = Field(default=100.0, gt=0, le=1000)
    rc_per_rad_s: float = Field(default=57.3, gt=0, le=1000)
    dead_band: int = Field(default=5, ge=0, le=50)


class TelloVehicleConfig(StrictConfig):
    """A DJI Tello (SDK 2.0) on its Wi-Fi: commands to `host:command_port`, state back on
    local UDP `state_port` (the drone always sends to 8890; other values are for emulators)."""

    type: Literal["tello"]
    host: str = "192.168.10.1"
    command_port: int = Field(default=8889, ge=1, le=65535)
    state_port: int = Field(default=8890, ge=1, le=65535)
    local_command_port: int = Field(
        default=0, ge=0, le=65535, description="where replies come back; 0: any free port"
    )
    reply_timeout_s: float = Field(default=7.0, gt=0, le=60)
    attempts: int = Field(default=3, ge=1, le=10, description="for commands safe to repeat")
    keepalive_s: float = Field(default=5.0, gt=0, lt=15, description="under the 15 s auto-land")
    takeoff_timeout_s: float = Field(default=20.0, gt=0, le=120)
    heartbeat_timeout_s: float = Field(
        default=1.0, gt=0, le=60, description="no state datagram this long: link lost"
    )
    connect_timeout_s: float = Field(default=30.0, gt=0, le=CONNECT_WAIT_MAX_S)
    ready_timeout_s: float = Field(default=20.0, gt=0, le=CONNECT_WAIT_MAX_S)
    calibration: StickCalibrationConfig = StickCalibrationConfig()

    @property
    def connection(self) -> str:
        return f"udp:{self.host}:{self.command_port}"
