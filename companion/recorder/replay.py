"""`vlfly replay`: re-run the planner on a flight's recorded frames and compare its waypoints.

The recording holds every planner call in order (each context reset, each frame with the
route nodes asked about) and the route images, so a planner rebuilt from a checkpoint sees
exactly what the flying one saw. With the checkpoint that flew, on the same torch build, the
outputs are the same to the bit (the test asserts equality); with another checkpoint the
report says how far its plans are from the flown ones.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import ConfigError
from companion.recorder.reader import Flight, RecordingError, decode_image, read_flight

log = logging.getLogger(__name__)


@dataclass
class ReplayReport:
    recording: str
    checkpoint: str
    checkpoint_matches: bool  # the same file (sha256) as the one that flew
    calls: int = 0  # planner calls replayed
    resets: int = 0
    missing_frames: int = 0  # calls whose frame the recording lacks (size cap, cut-off file)
    identical_calls: int = 0  # every distance and waypoint bit-identical
    max_distance_diff: float = 0.0  # temporal distance, steps
    max_waypoint_diff: float = 0.0  # waypoint units (training spacing)
    mean_waypoint_diff: float = 0.0
    best_node_changes: int = 0  # calls where the replayed planner would pick another node
    per_call: list[dict[str, Any]] = field(default_factory=list)

    @property
    def exact(self) -> bool:
        return self.calls > 0 and self.identical_calls == self.calls


def _planner_settings(flight: Flight) -> dict[str, str]:
    settings = flight.metadata.get("planner")
    if settings is None:
        raise RecordingError(
            f"{flight.path}: no planner was recorded (a goal-seeker flight, or the recording "
            "was cut off before the planner's record)"
        )
    return settings


def _route_images(flight: Flight, nodes: int) -> list[np.ndarray]:
    images = {m["frame_id"]: m for m in flight.topic("/route/image")}
    missing = [k for k in range(nodes) if f"node {k}" not in images]
    if missing:
        raise RecordingError(f"{flight.path}: route images {missing} are not in the recording")
    return [decode_image(images[f"node {k}"]) for k in range(nodes)]


def replay(
    recording: str | Path, checkpoint: str | Path | None = None, max_calls: int | None = None
) -> ReplayReport:
    """Replay the recorded planner calls (the first `max_calls` predictions, if given)."""
    from companion.control.vlfly_navigator import VintGoalScorer
    from models.planner.checkpoint import file_sha256, load_checkpoint
    from models.planner.inference import VintPlanner

    flight = read_flight(recording)
    settings = _planner_settings(flight)
    path = Path(checkpoint or settings["checkpoint"])
    try:
        model = load_checkpoint(path)
    except Exception as exc:
        raise ConfigError(f"--checkpoint {path}: {exc}") from None
    threads = int(settings.get("threads") or 2)
    if settings.get("backend") == "onnxruntime":
        from models.planner.onnx_backend import onnx_planner

        planner: Any = onnx_planner(model, path, threads)
    else:
        planner = VintPlanner(model, model.context_size, threads=threads)
    route = _route_images(flight, int(settings["nodes"]))
    scorer = VintGoalScorer(planner, route, settings.get("mirror_average") == "True")
    report = ReplayReport(
        str(recording), str(path), file_sha256(path) == settings.get("checkpoint_sha256")
    )
    diffs: list[float] = []
    frames = {f["frame_id"]: f for f in flight.topic("/planner/frame")}
    for call in flight.topic("/planner/call"):
        if call["kind"] == "reset":
            scorer.reset()
            report.resets += 1
            continue
        if max_calls is not None and report.calls >= max_calls:
            break
        frame = frames.get(str(call["call"]))
        if frame is None:
            report.missing_frames += 1
            break  # the context from here on would differ from the flight's
        outputs = scorer(decode_image(frame), call["nodes"])
        report.calls += 1
        row = _compare(call, outputs)
        report.per_call.append(row)
        diffs.append(row["waypoint_diff"])
        report.identical_calls += row["identical"]
        report.best_node_changes += row["best_node_changed"]
        report.max_distance_diff = max(report.max_distance_diff, row["distance_diff"])
        report.max_waypoint_diff = max(report.max_waypoint_diff, row["waypoint_diff"])
    report.mean_waypoint_diff = float(np.mean(diffs)) if diffs else 0.0
    return report


def _compare(call: dict[str, Any], outputs: Sequence[Any]) -> dict[str, Any]:
    recorded_d = np.array(call["distances"], dtype=np.float64)
    recorded_w = np.array(call["waypoints"], dtype=np.float64)
    replayed_d = np.array([o.distance for o in outputs], dtype=np.float64)
    replayed_w = np.array([o.waypoints for o in outputs], dtype=np.float64)
    return {
        "call": call["call"],
        "identical": bool(
            np.array_equal(recorded_d, replayed_d) and np.array_equal(recorded_w, replayed_w)
        ),
        "distance_diff": float(np.max(np.abs(recorded_d - replayed_d))),
        "waypoint_diff": float(np.max(np.abs(recorded_w - replayed_w))),
        "best_node_changed": int(np.argmin(recorded_d) != np.argmin(replayed_d)),
    }


def format_report(report: ReplayReport) -> str:
    verdict = (
        "reproduced exactly"
        if report.exact
        else f"{report.identical_calls} of {report.calls} calls identical"
    )
    same = "the checkpoint that flew" if report.checkpoint_matches else "another checkpoint"
    lines = [
        f"replayed {report.calls} planner calls ({report.resets} context resets) of "
        f"{report.recording} with {report.checkpoint} ({same}): {verdict}",
        f"  largest difference: temporal distance {report.max_distance_diff:.3g} steps, "
        f"waypoint {report.max_waypoint_diff:.3g} (mean {report.mean_waypoint_diff:.3g}) "
        "training spacings",
        f"  calls where another route node would have looked closest: {report.best_node_changes}",
    ]
    if report.missing_frames:
        lines.append("  stopped early: the recording lacks a planner frame (size cap or cut off)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="vlfly replay", description=__doc__.split("\n")[0])
    parser.add_argument("recording", type=Path, help="a flight's .mcap")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="a ViNT checkpoint (default: the one that flew)")  # fmt: skip
    parser.add_argument("--max-calls", type=int, default=None, help="replay only the first N")
    parser.add_argument("--json", type=Path, default=None, help="also write the report here")
    args = parser.parse_args(argv)
    report = replay(args.recording, args.checkpoint, args.max_calls)
    print(format_report(report))
    if args.json is not None:
        data = {**asdict(report), "exact": report.exact}
        args.json.write_text(json.dumps(data, indent=2, default=_json_default))
    same = report.checkpoint_matches
    return 0 if report.calls and (report.exact or not same) else 1


def _json_default(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else str(value)


if __name__ == "__main__":
    sys.exit(main())
