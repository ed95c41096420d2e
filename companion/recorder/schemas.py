"""What a flight file holds, topic by topic: the MCAP channels, their JSON schemas, and the
JSON messages the recorder writes (JSON with JSON schemas, which Foxglove shows and plots as
they are; images as Foxglove's `foxglove.CompressedImage`).

| topic | what | when |
|---|---|---|
| /mission/profile | the mission profile (YAML) | once |
| /mission/result | the report `vlfly fly` prints | once, at the end |
| /goal/image, /route/image | the goal and the route images (PNG) | once each |
| /camera | camera frames (JPEG), at most `camera_hz` | while navigating |
| /planner/frame | each frame the planner was given (PNG, lossless: `vlfly replay`) | per plan |
| /planner/call | nodes, temporal distances and waypoints of a planner call, or a reset | per plan |
| /command/navigator, /command/sent | the command before and after the supervisor | per tick |
| /vehicle/telemetry | position, velocity, attitude, mode, battery | per new position |
| /supervisor/transition | failsafe state changes and their reasons | on change |
| /operator/command | operator commands and the answers | on command |
| /log | the progress lines the terminal shows (`foxglove.Log`) | on each |

Strict JSON throughout: NaN and infinities become null (Foxglove's parser refuses them).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

PROFILE = "vlfly"  # the MCAP header's profile
LIBRARY = "vlfly-companion"
# Topics whose messages are images: the first to go when the size cap is reached.
IMAGE_TOPICS = frozenset({"/camera", "/planner/frame", "/goal/image", "/route/image"})

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
COMPRESSED_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}
LOG_SCHEMA = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {"type": "integer"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer"},
    },
}


def _object_schema(title: str, **properties: str) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": {name: {"type": kind} for name, kind in properties.items()},
    }


_COMMAND = _object_schema(
    "vlfly.VelocityCommand",
    t_s="number",
    forward_m_s="number",
    right_m_s="number",
    down_m_s="number",
    yaw_rate_rad_s="number",
    hover="boolean",
)
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    # topic: (schema name, JSON schema)
    "/mission/profile": ("vlfly.Profile", _object_schema("vlfly.Profile", yaml="string")),
    "/mission/result": ("vlfly.Result", _object_schema("vlfly.Result", report="object")),
    "/goal/image": ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA),
    "/route/image": ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA),
    "/camera": ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA),
    "/planner/frame": ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA),
    "/planner/call": (
        "vlfly.PlannerCall",
        _object_schema(
            "vlfly.PlannerCall",
            call="integer",
            kind="string",
            t_s="number",
            nodes="array",
            distances="array",
            waypoints="array",
            latency_ms="number",
        ),
    ),
    "/command/navigator": ("vlfly.VelocityCommand", _COMMAND),
    "/command/sent": ("vlfly.VelocityCommand", _COMMAND),
    "/vehicle/telemetry": (
        "vlfly.Telemetry",
        _object_schema(
            "vlfly.Telemetry",
            t_s="number",
            north_m="number",
            east_m="number",
            down_m="number",
            v_north_m_s="number",
            v_east_m_s="number",
            v_down_m_s="number",
            speed_m_s="number",
            roll_rad="number",
            pitch_rad="number",
            yaw_rad="number",
            mode="string",
            armed="boolean",
            battery_pct="number",
        ),
    ),
    "/supervisor/transition": (
        "vlfly.Transition",
        _object_schema(
            "vlfly.Transition",
            t_s="number",
            state="string",
            action="string",
            trigger="string",
            reason="string",
        ),
    ),
    "/operator/command": (
        "vlfly.OperatorCommand",
        _object_schema(
            "vlfly.OperatorCommand",
            command="string",
            source="string",
            outcome="string",
            reason="string",
        ),
    ),
    "/log": ("foxglove.Log", LOG_SCHEMA),
}


def stamp(time_ns: int) -> dict[str, int]:
    return {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000}


def encode_image(image_rgb: np.ndarray, fmt: str, jpeg_quality: int = 80) -> bytes:
    """PNG (lossless) or JPEG bytes of an RGB uint8 image."""
    import cv2

    bgr = np.ascontiguousarray(image_rgb[..., ::-1])
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if fmt == "jpeg" else []
    ok, data = cv2.imencode(".png" if fmt == "png" else ".jpg", bgr, params)
    if not ok:
        raise ValueError(f"could not encode a {image_rgb.shape} image as {fmt}")
    return data.tobytes()


def _finite(value: float | None) -> float | None:
    """JSON has no NaN / inf: they become null."""
    return None if value is None or not math.isfinite(value) else float(value)


def command_message(command: Any) -> dict[str, Any]:
    return {
        "t_s": command.time_s,
        "forward_m_s": command.forward_m_s,
        "right_m_s": command.right_m_s,
        "down_m_s": command.down_m_s,
        "yaw_rate_rad_s": command.yaw_rate_rad_s,
        "hover": command.is_hover,
    }


def telemetry_message(telemetry: Any) -> dict[str, Any]:
    message: dict[str, Any] = {
        "t_s": _finite(telemetry.position_time_s),
        "mode": telemetry.mode,
        "armed": telemetry.armed,
        "battery_pct": _finite(telemetry.battery_remaining_pct),
    }
    if (p := telemetry.position_ned) is not None:
        message.update(north_m=p.north_m, east_m=p.east_m, down_m=p.down_m)
    if (v := telemetry.velocity_ned) is not None:
        message.update(
            v_north_m_s=v.north_m_s,
            v_east_m_s=v.east_m_s,
            v_down_m_s=v.down_m_s,
            speed_m_s=v.horizontal_speed_m_s,
        )
    if (a := telemetry.attitude) is not None:
        message.update(roll_rad=a.roll_rad, pitch_rad=a.pitch_rad, yaw_rad=a.yaw_rad)
    return message


@dataclass
class ImageJob:
    """An image to encode on the writer thread (PNG or JPEG), and its message."""

    image_rgb: np.ndarray
    frame_id: str
    fmt: str = "png"

    def message(self, time_ns: int) -> dict[str, Any]:
        import base64

        data = encode_image(self.image_rgb, self.fmt)
        return {
            "timestamp": stamp(time_ns),
            "frame_id": self.frame_id,
            "data": base64.b64encode(data).decode("ascii"),
            "format": self.fmt,
        }


def dumps(value: Any) -> str:
    """Strict JSON: NaN and infinities become null (Foxglove's parser refuses them)."""
    return json.dumps(_no_nan(value), default=float, allow_nan=False)


def _no_nan(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_no_nan(v) for v in value]
    if isinstance(value, np.generic):
        return _no_nan(value.item())
    return value
