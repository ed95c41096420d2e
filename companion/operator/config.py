"""The `operator:` section: who may pause, resume, abort and land a mission (a GCS over
MAVLink, the pilot's sticks, an MQTT dashboard). Pydantic only: no aiomqtt until a link starts."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator

from companion.config_base import COMMAND_AGE_MAX_S, PAUSE_MAX_S, StrictConfig


class OperatorMavlinkConfig(StrictConfig):
    """Commands addressed to the companion's component (see README "Operator")."""

    enabled: bool = True
    allowed_systems: list[int] = Field(
        default=[255],
        description="MAVLink system ids whose commands are obeyed (GCSs use 255 by default)",
    )

    @field_validator("allowed_systems")
    @classmethod
    def _ids(cls, value: list[int]) -> list[int]:
        bad = [v for v in value if not 1 <= v <= 255]
        if bad:
            raise ValueError(f"system ids are 1-255, got {bad}")
        return value


class RcConfig(StrictConfig):
    """The pilot's sticks (RC_CHANNELS): a deflection over `threshold_us` from where they were
    when navigation began, on any of `channels`, pauses the mission (`action: pause`) or hands
    it to the autopilot's hold for the pilot (`action: takeover`)."""

    enabled: bool = False
    channels: list[int] = Field(default=[1, 2, 3, 4], min_length=1)
    threshold_us: int = Field(default=150, ge=20, le=1000)
    action: Literal["pause", "takeover"] = "pause"

    @field_validator("channels")
    @classmethod
    def _channels(cls, value: list[int]) -> list[int]:
        bad = [v for v in value if not 1 <= v <= 18]
        if bad:
            raise ValueError(f"RC channels are 1-18, got {bad}")
        return value


class MqttTlsConfig(StrictConfig):
    ca_file: Path
    cert_file: Path | None = None
    key_file: Path | None = None


class MqttConfig(StrictConfig):
    """The MQTT operator link (aiomqtt): telemetry out, commands in (README "Operator")."""

    host: str = "127.0.0.1"
    port: int = Field(default=1883, ge=1, le=65535)
    topic_prefix: str = Field(default="vlfly/drone1", min_length=1)
    client_id: str | None = None
    username: str | None = None
    password_file: Path | None = None
    tls: MqttTlsConfig | None = None
    telemetry_hz: float = Field(default=2.0, gt=0, le=50)
    command_max_age_s: float = Field(
        default=10.0,
        gt=0,
        le=COMMAND_AGE_MAX_S,
        description="commands stamped older than this are refused",
    )
    reconnect_max_s: float = Field(default=10.0, gt=0, le=300)

    @field_validator("topic_prefix")
    @classmethod
    def _prefix(cls, value: str) -> str:
        if any(c in value for c in "#+") or value.startswith("/") or value.endswith("/"):
            raise ValueError("topic_prefix has no wildcards (# +) and no leading/trailing /")
        return value


class OperatorConfig(StrictConfig):
    """Who may pause, resume, abort and land the mission, and how long a pause may last."""

    mavlink: OperatorMavlinkConfig = OperatorMavlinkConfig()
    rc: RcConfig = RcConfig()
    mqtt: MqttConfig | None = None
    pause_timeout_s: float = Field(
        default=300.0,
        gt=0,
        le=PAUSE_MAX_S,
        description="a pause longer than this hands to the autopilot's hold",
    )
