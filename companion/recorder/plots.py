"""`vlfly report FLIGHT.mcap`: what a flight did, as pictures, from its recording alone.

Writes into ``--out``: ``trajectory.png`` (north/east track, start, end), ``commands.png``
(forward, right and yaw-rate commands as the navigator asked and as the supervisor sent them,
with the measured speed), ``timeline.png`` (supervisor states and operator commands against
time) and ``contact_sheet.png`` (planner frames, the nearest route node's predicted waypoints
drawn on each, ViNT-style: from the bottom centre, forward up). And ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.recorder.reader import Flight, decode_image, read_flight

STATE_COLOURS = {
    "NOMINAL": "#4caf50",
    "HOLD": "#ff9800",
    "RETURN": "#f44336",
    "LANDING": "#795548",
    "PAUSED": "#2196f3",
    "OPERATOR": "#9c27b0",
    "DONE": "#9e9e9e",
}


def _series(flight: Flight, topic: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    times = flight.times_s(topic)
    values = np.array(
        [np.nan if m.get(key) is None else m[key] for m in flight.topic(topic)], dtype=float
    )
    return times, values


def plot_trajectory(flight: Flight, path: Path) -> None:
    import matplotlib.pyplot as plt

    _, north = _series(flight, "/vehicle/telemetry", "north_m")
    _, east = _series(flight, "/vehicle/telemetry", "east_m")
    fig, ax = plt.subplots(figsize=(6, 6))
    if len(north):
        ax.plot(east, north, "-", color="#1565c0", label="track (autopilot estimate)")
        ax.plot(east[:1], north[:1], "go", label="start")
        ax.plot(east[-1:], north[-1:], "rs", label="end")
        ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.set_title(f"{flight.path.name}: trajectory")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_commands(flight: Flight, path: Path) -> None:
    import matplotlib.pyplot as plt

    fields = [("forward_m_s", "forward (m/s)"), ("right_m_s", "right (m/s)"),
              ("yaw_rate_rad_s", "yaw rate (rad/s)")]  # fmt: skip
    fig, axes = plt.subplots(len(fields) + 1, 1, figsize=(9, 8), sharex=True)
    for ax, (key, label) in zip(axes, fields, strict=False):
        for topic, style, name in (("/command/navigator", "-", "navigator asked"),
                                   ("/command/sent", "--", "supervisor sent")):  # fmt: skip
            t, v = _series(flight, topic, key)
            ax.plot(t, v, style, linewidth=1, label=name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    t, speed = _series(flight, "/vehicle/telemetry", "speed_m_s")
    axes[-1].plot(t, speed, color="k", linewidth=1)
    axes[-1].set_ylabel("speed (m/s)")
    axes[-1].set_xlabel("time since the recording began (s)")
    axes[-1].grid(alpha=0.3)
    fig.suptitle(f"{flight.path.name}: commands and speed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_timeline(flight: Flight, path: Path) -> None:
    import matplotlib.pyplot as plt

    # The supervisor starts NOMINAL: only changes are recorded.
    transitions = [{"state": "NOMINAL", "trigger": ""}, *flight.topic("/supervisor/transition")]
    times = np.concatenate([[0.0], flight.times_s("/supervisor/transition")])
    end = max((flight.times_s(t)[-1] for t in flight.messages if flight.count(t)), default=1.0)
    fig, ax = plt.subplots(figsize=(10, 3.2))
    for k, (t0, row) in enumerate(zip(times, transitions, strict=True)):
        t1 = times[k + 1] if k + 1 < len(times) else end
        colour = STATE_COLOURS.get(row["state"], "#607d8b")
        ax.barh(0, t1 - t0, left=t0, color=colour, edgecolor="white", height=0.6)
        label = row["state"] + (f" [{row['trigger']}]" if row["trigger"] else "")
        ax.text(t0, 0.42 + 0.18 * (k % 3), label, fontsize=7, rotation=0)
    for t, row in zip(flight.times_s("/operator/command"), flight.topic("/operator/command"),
                      strict=True):  # fmt: skip
        ax.axvline(t, color="#9c27b0", linestyle=":")
        ax.text(t, -0.55, f"{row['command']} ({row['outcome']})", fontsize=7, color="#9c27b0")
    ax.set_ylim(-0.8, 1.1)
    ax.set_yticks([])
    ax.set_xlim(0, end)
    ax.set_xlabel("time since the recording began (s)")
    ax.set_title(f"{flight.path.name}: supervisor states, operator commands")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_waypoints(image: np.ndarray, waypoints: np.ndarray, pixels_per_unit: float) -> np.ndarray:
    """The waypoints (x forward, y left) as a path from the image's bottom centre."""
    import cv2

    out = np.ascontiguousarray(image.copy())
    h, w = out.shape[:2]
    origin = np.array([w / 2.0, h - 2.0])
    points = [origin] + [
        origin + pixels_per_unit * np.array([-wp[1], -wp[0]]) for wp in np.asarray(waypoints)
    ]
    pts = np.round(np.array(points)).astype(np.int32)
    cv2.polylines(out, [pts], isClosed=False, color=(255, 64, 0), thickness=1)
    for p in pts[1:]:
        cv2.circle(out, tuple(int(c) for c in p), 2, (255, 220, 0), -1)
    return out


def contact_sheet(flight: Flight, path: Path, count: int = 12, columns: int = 4) -> int:
    """Up to `count` planner frames spread over the flight; the number drawn."""
    from PIL import Image, ImageDraw

    frames = {f["frame_id"]: f for f in flight.topic("/planner/frame")}
    calls = [c for c in flight.topic("/planner/call")
             if c["kind"] == "predict" and str(c["call"]) in frames]  # fmt: skip
    if not calls:
        return 0
    picks = [calls[int(i)] for i in np.linspace(0, len(calls) - 1, min(count, len(calls)))]
    tiles = []
    for call in picks:
        image = decode_image(frames[str(call["call"])])
        nearest = int(np.argmin(call["distances"]))
        waypoints = np.asarray(call["waypoints"][nearest])
        tile = draw_waypoints(image, waypoints, pixels_per_unit=image.shape[0] / 8.0)
        pil = Image.fromarray(tile)
        ImageDraw.Draw(pil).text(
            (3, 2),
            f"call {call['call']} node {call['nodes'][nearest]} d={call['distances'][nearest]:.1f}",
            fill=(255, 255, 255),
        )
        tiles.append(np.asarray(pil))
    h, w = tiles[0].shape[:2]
    rows = (len(tiles) + columns - 1) // columns
    sheet = np.zeros((rows * h, columns * w, 3), dtype=np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile[:h, :w]
    Image.fromarray(sheet).save(path)
    return len(tiles)


def _transition_text(row: dict[str, Any]) -> str:
    text = f"{row['state']} {row['action']}"
    text += f" [{row['trigger']}]" if row["trigger"] else ""
    return text + (f": {row['reason']}" if row["reason"] else "")


def summarise(flight: Flight) -> dict[str, Any]:
    result = flight.topic("/mission/result")
    return {
        "recording": str(flight.path),
        "complete": flight.complete,
        "read_error": flight.error,
        "messages": {topic: flight.count(topic) for topic in sorted(flight.messages)},
        "duration_s": max(
            (flight.times_s(t)[-1] for t in flight.messages if flight.count(t)), default=0.0
        ),
        "transitions": [_transition_text(row) for row in flight.topic("/supervisor/transition")],
        "outcome": result[0]["report"].get("outcome") if result else None,
    }


def write_report(recording: str | Path, out_dir: str | Path) -> dict[str, Any]:
    import matplotlib

    matplotlib.use("Agg")
    flight = read_flight(recording)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plot_trajectory(flight, out / "trajectory.png")
    plot_commands(flight, out / "commands.png")
    plot_timeline(flight, out / "timeline.png")
    summary = summarise(flight)
    summary["contact_sheet_frames"] = contact_sheet(flight, out / "contact_sheet.png")
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="vlfly report", description=__doc__.split("\n")[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="default: beside the recording")
    args = parser.parse_args(argv)
    out = args.out or args.recording.with_suffix("")
    summary = write_report(args.recording, out)
    state = "complete" if summary["complete"] else f"cut off ({summary['read_error']})"
    print(f"{args.recording}: {state}, {summary['duration_s']:.1f} s, outcome "
          f"{summary['outcome']}; plots in {out}")  # fmt: skip
    for line in summary["transitions"]:
        print(f"  {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
