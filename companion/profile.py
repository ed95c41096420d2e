"""Mission profiles: YAML files validated with pydantic before anything flies.

A wrong field fails with a `ConfigError` naming the file, the field path and what is allowed,
so an operator can fix the file without reading the code. This module is the composition and
the loader; each section's model lives beside the code that reads it (`vehicle.kinds`,
`camera.config`, `safety.config`, `operator.config`, ...), on `companion.config_base`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError, model_validator

from companion.camera.config import CameraConfig, NoCameraConfig
from companion.config_base import StrictConfig
from companion.control.config import GoalSeekerPlannerConfig, PlannerConfig
from companion.control.config import VintPlannerConfig as VintPlannerConfig  # cli.py, demo.py
from companion.errors import ConfigError
from companion.grounding_config import GroundingConfig
from companion.mission_config import MissionConfig, RatesConfig
from companion.operator.config import OperatorConfig
from companion.recorder.config import RecorderConfig
from companion.safety.config import LimitsConfig, SafetyConfig
from companion.safety.geofence import fastest_stoppable_m_s, stopping_distance_m
from companion.sim_config import SitlConfig
from companion.vehicle.kinds import VehicleConfig


class MissionProfile(StrictConfig):
    name: str
    vehicle: VehicleConfig
    limits: LimitsConfig = LimitsConfig()
    rates: RatesConfig = RatesConfig()
    camera: CameraConfig = NoCameraConfig(type="none")
    mission: MissionConfig = MissionConfig()
    sitl: SitlConfig | None = None
    grounding: GroundingConfig | None = None
    planner: PlannerConfig = GoalSeekerPlannerConfig(type="goal_seeker")
    safety: SafetyConfig = SafetyConfig()
    operator: OperatorConfig = OperatorConfig()
    recorder: RecorderConfig = RecorderConfig()

    @model_validator(mode="after")
    def _check_fence_stops(self) -> MissionProfile:
        """The cylinder must stop the fastest the limits allow from home (the validation twin
        of the cut in `companion.safety.geofence`): otherwise the profile promises a speed the
        cut must refuse everywhere in the fence (issue 30: such profiles validated)."""
        fence, lim = self.safety.geofence, self.limits
        if fence.radius_m is None:
            return self
        speed = math.hypot(lim.max_forward_m_s, lim.max_lateral_m_s)
        timing = {
            "reaction_s": fence.stopping_time_s,
            "latency_s": 1.0 / self.rates.setpoint_hz,
            "brake_m_s2": fence.brake_m_s2,
        }
        needed = stopping_distance_m(speed, **timing) + fence.buffer_m
        if needed >= fence.radius_m:
            fastest = fastest_stoppable_m_s(fence.radius_m - fence.buffer_m, **timing)
            raise ValueError(
                f"safety.geofence.radius_m {fence.radius_m:g} m cannot stop "
                f"limits.max_forward_m_s / max_lateral_m_s ({speed:.2f} m/s horizontally): "
                f"stopping takes {needed:.2f} m (safety.geofence.stopping_time_s "
                f"{fence.stopping_time_s:g} s + one setpoint at rates.setpoint_hz "
                f"{self.rates.setpoint_hz:g}, then braking at safety.geofence.brake_m_s2 "
                f"{fence.brake_m_s2:g} m/s2, + buffer_m {fence.buffer_m:g} m); this fence "
                f"stops at most {fastest:.2f} m/s: lower the limits or widen the fence"
            )
        return self

    @model_validator(mode="after")
    def _check_tello(self) -> MissionProfile:
        tello = self.vehicle.type == "tello"
        if self.camera.type == "tello" and not tello:
            raise ValueError(
                f"camera.type 'tello' needs vehicle.type 'tello', not {self.vehicle.type!r}"
            )
        if tello and self.operator.rc.enabled:
            raise ValueError(
                "operator.rc needs an autopilot's RC_CHANNELS; a Tello has no RC link "
                "(use the MQTT operator link)"
            )
        if self.vehicle.type == "mavsdk" and self.operator.rc.enabled:
            raise ValueError(
                "operator.rc reads RC_CHANNELS through the pymavlink backend; with vehicle.type "
                "'mavsdk' use 'px4' for it, or the MQTT operator link"
            )
        return self


def _format_error(path: Path, error: ValidationError) -> str:
    lines = [f"{path}: invalid mission profile ({error.error_count()} problem(s))"]
    for item in error.errors():
        field = ".".join(str(part) for part in item["loc"]) or "(top level)"
        message = item["msg"]
        if item["type"] == "extra_forbidden":
            message = "unknown field (check the spelling; see mission_profiles/ for examples)"
        elif item["type"] == "literal_error":
            message = f"{message}, got {item.get('input')!r}"
        elif item["type"] == "union_tag_invalid":
            ctx = item.get("ctx", {})
            field = f"{field}.{ctx.get('discriminator', 'type')}".replace("'", "")
            message = f"must be one of {ctx.get('expected_tags')}, got {ctx.get('tag')!r}"
        elif "input" in item and not isinstance(item["input"], dict):
            message = f"{message} (got {item['input']!r})"
        lines.append(f"  field '{field}': {message}")
    return "\n".join(lines)


def parse_profile(data: object, source: Path) -> MissionProfile:
    """Validate already-loaded YAML data; `source` names the file in error messages."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: a mission profile must be a YAML mapping, got {type(data)}")
    try:
        return MissionProfile.model_validate(data)
    except ValidationError as error:
        raise ConfigError(_format_error(source, error)) from None


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML keeps the last of two equal keys without a word: a second `safety:` section
    would silently replace the first. Here it is an error naming the key and its line."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def load_profile(path: str | Path) -> MissionProfile:
    """Read and validate a mission profile file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError(f"{path}: cannot read mission profile: {error.strerror}") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader: plain data only
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML: {error}") from None
    return parse_profile(data, path)
