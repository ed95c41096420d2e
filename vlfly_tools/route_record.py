"""`vlfly route record`: save a topological route, as the paper's users pre-record one.

Two sources:

- a flown log: a video file (or an RTP SDP) of the onboard camera, read with PyAV; one frame
  per ``period_s`` of video time is kept, plus the last frame (the goal view);
- the simulator: the privileged expert flies a layout in lockstep and its camera frames are
  kept (`sitl.expert_routes`, the evaluation protocol's recorder).

Either way the route is written as ``0.jpg, 1.jpg, ...`` plus ``route.json`` (`save_route`),
which `planner.route` in a mission profile and `load_route` read. In a multi-goal layout
(``--goals N``) one route per candidate goal is written, a folder each: a route pool.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from companion.control.route import save_route
from sitl.expert_routes import record_in_sim, record_pool_in_sim


def frames_every(frames: Iterator[tuple[float, np.ndarray]], period_s: float) -> list[np.ndarray]:
    """Keep the first frame, then one whenever ``period_s`` of stream time has passed, and the
    last one (the goal) whatever its time."""
    if period_s <= 0:
        raise ValueError(f"period must be positive, got {period_s}")
    kept: list[np.ndarray] = []
    next_t: float | None = None
    last: np.ndarray | None = None
    last_kept = False
    for t, image in frames:
        last, last_kept = image, False
        if next_t is None or t >= next_t - 1e-9:
            kept.append(image)
            last_kept = True
            next_t = t + period_s
    if last is not None and not last_kept:
        kept.append(last)
    return kept


def video_frames(path: str | Path) -> Iterator[tuple[float, np.ndarray]]:
    """(seconds from the first frame, RGB uint8) of every decoded frame of a video file."""
    import av

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"flight log {path} not found")
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as exc:
        raise ValueError(f"{path}: not a readable video ({exc})") from exc
    with container:
        if not container.streams.video:
            raise ValueError(f"{path}: no video stream")
        start: float | None = None
        for index, frame in enumerate(container.decode(video=0)):
            t = frame.time if frame.time is not None else index / 30.0
            start = t if start is None else start
            yield t - start, frame.to_ndarray(format="rgb24")


def record_from_video(path: str | Path, out: str | Path, period_s: float = 1.0) -> Path:
    images = frames_every(video_frames(path), period_s)
    if not images:
        raise ValueError(f"{path}: no frames decoded")
    return save_route(images, out, {"source": str(path), "period_s": period_s})


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vlfly route record", description=__doc__.split("\n")[0])
    source = ap.add_mutually_exclusive_group(required=True)
    source.add_argument("--video", type=Path, help="a flown camera log (any PyAV format)")
    source.add_argument("--scenario", choices=("box", "furniture", "barrier"),
                        help="fly the simulator's expert through this layout")  # fmt: skip
    ap.add_argument("--seed", type=int, default=0, help="layout seed (with --scenario)")
    ap.add_argument("--goals", type=int, default=1,
                    help="with --scenario: that many goals, a route to each (a pool)")  # fmt: skip
    ap.add_argument("--out", type=Path, required=True, help="an empty folder")
    ap.add_argument("--period", type=float, default=1.0, help="seconds between route images")
    args = ap.parse_args(argv)
    try:
        if args.video is not None:
            folder = record_from_video(args.video, args.out, args.period)
        elif args.goals > 1:
            pool = record_pool_in_sim(args.scenario, args.seed, args.goals, args.out, args.period)
            routes = sorted(p.name for p in pool.iterdir() if p.is_dir())
            print(f"wrote {len(routes)} routes to {pool}: {', '.join(routes)} (a route pool: "
                  "grounding.pool with pool_layout: routes)")  # fmt: skip
            return 0
        else:
            folder = record_in_sim(args.scenario, args.seed, args.out, args.period)
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"route record: {exc}", file=sys.stderr)
        return 2
    nodes = len([p for p in folder.iterdir() if p.suffix == ".jpg"])
    print(f"wrote a route of {nodes} images to {folder}")
    return 0
