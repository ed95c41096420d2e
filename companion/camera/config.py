"""The `camera:` section: one config per frame source, chosen by its `type:` key (see
`companion.builders.build_camera`). Pydantic only: loading a profile imports no PyAV or OpenCV."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from companion.config_base import StrictConfig


class RtpCameraConfig(StrictConfig):
    """H.264 over RTP/UDP, described by an SDP file or just a port (PX4 convention 5600)."""

    type: Literal["rtp"]
    port: int = Field(default=5600, ge=1, le=65535)
    sdp: Path | None = None
    width: int = Field(default=160, gt=0)
    height: int = Field(default=120, gt=0)


class OpenCvCameraConfig(StrictConfig):
    type: Literal["opencv"]
    source: int | str = Field(description="device index (0) or a URL / file path")


class NoCameraConfig(StrictConfig):
    type: Literal["none"]


class TelloCameraConfig(StrictConfig):
    """The Tello's own camera: raw H.264 on local UDP `port` after `streamon` (sent by the
    Tello backend; needs `vehicle.type: tello`)."""

    type: Literal["tello"]
    port: int = Field(default=11111, ge=1, le=65535)


CameraConfig = Annotated[
    RtpCameraConfig | OpenCvCameraConfig | NoCameraConfig | TelloCameraConfig,
    Field(discriminator="type"),
]
