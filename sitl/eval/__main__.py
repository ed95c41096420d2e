"""``python -m sitl.eval``: run methods on evaluation seeds, print the table, write JSON/plots."""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import yaml

from sitl.engine import Engine, EngineError, add_engine_arguments
from sitl.eval.paired import compare_files, paired_comparisons
from sitl.eval.record import write_record
from sitl.eval.results_log import Progress, ResultsLog, ResumeError, lines_path
from sitl.eval.runner import (
    METHODS,
    EpisodeOptions,
    EpisodeResult,
    MethodSpec,
    format_table,
    plot_comparison,
    plot_failures,
    run_eval,
    summarize,
)
from sitl.world import SCENARIOS

#: Methods that take `--planner` overrides (the VLFly navigator's profile `planner:` fields).
PLANNER_METHODS = ("vlfly", "vlfly_goal")


def parse_planner_overrides(items: list[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` pairs, values read as YAML scalars (``false``, ``0.4``, ``3``); checked
    by building the VLFly method with them, so a wrong field or value fails before any flight."""
    overrides: dict[str, Any] = {}
    for item in items:
        field, sep, value = item.partition("=")
        if not sep or not field.strip():
            raise ValueError(f"--planner {item!r}: expected FIELD=VALUE")
        overrides[field.strip()] = yaml.safe_load(value)
    checkpoint = overrides.get("checkpoint")  # the profile's field; else $VLFLY_VINT_CHECKPOINT
    if checkpoint is not None and not Path(str(checkpoint)).is_file():
        raise ValueError(f"--planner checkpoint={checkpoint}: no such file")
    if overrides:
        METHODS["vlfly"].factory(**{"checkpoint": "", **overrides})  # type: ignore[call-arg]
    return overrides


def _with_planner(method: str, overrides: dict[str, Any]) -> str | MethodSpec:
    if not overrides or method not in PLANNER_METHODS:
        return method
    spec = METHODS[method]
    return MethodSpec(functools.partial(spec.factory, **overrides), spec.needs_camera)


def compare_main(argv: list[str]) -> int:
    """``vlfly eval compare A.json B.json``: two earlier runs compared layout by layout."""
    ap = argparse.ArgumentParser(
        prog="python -m sitl.eval compare",
        description="McNemar's exact test on two vlfly eval --json files flown on the same "
        "layouts (same scenario, --episodes and --seed)",
    )
    ap.add_argument("first", type=Path)
    ap.add_argument("second", type=Path)
    args = ap.parse_args(argv)
    try:
        comparisons = compare_files(args.first, args.second)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for c in comparisons:
        print(c.describe())
    return 0


def record_main(argv: list[str]) -> int:
    """``vlfly eval record --out R.json A.json ...``: runs merged, trajectories left out."""
    ap = argparse.ArgumentParser(
        prog="python -m sitl.eval record",
        description="merge vlfly eval --json files into one record of per-layout outcomes "
        "(no trajectories), small enough to commit and to compare new runs with",
    )
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("files", type=Path, nargs="+")
    args = ap.parse_args(argv)
    try:
        summaries = write_record(args.out, args.files)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {len(summaries)} summaries")
    return 0


def shipped_planner(planner: dict[str, Any], engine: Engine) -> dict[str, Any]:
    """The overrides as the workers get them: a checkpoint file travels to a cluster's nodes."""
    if "checkpoint" not in planner or not planner["checkpoint"]:
        return planner
    return {**planner, "checkpoint": engine.ship(planner["checkpoint"])}


def _interrupted(args: argparse.Namespace, log: ResultsLog | None, run: dict, label) -> int:
    """Ctrl-C: what finished is in the .jsonl; the --json gets a summary of it, marked partial."""
    if log is None:
        print("interrupted (no --json: nothing kept)", file=sys.stderr)
        return 130
    partial = []
    for scenario in args.scenario:
        for method in args.method:
            rows = sorted((k[2], v) for k, v in log.done.items() if k[:2] == (scenario, method))
            if rows:
                results = [EpisodeResult.from_json(v) for _, v in rows]
                summary = summarize(results, label(method), scenario)
                partial.append(summary | {"partial": True, "episodes_planned": args.episodes})
    with open(args.json, "w") as f:
        json.dump({"partial": True, "run": run, "summaries": partial}, f, indent=1)
    print(f"interrupted: {len(log.done)} episodes kept in {log.path}; the same command with "
          "--resume goes on from them", file=sys.stderr)  # fmt: skip
    return 130


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "compare":
        return compare_main(argv[1:])
    if argv and argv[0] == "record":
        return record_main(argv[1:])
    if any(a == "--instructions" or a.startswith("--instructions=") for a in argv):
        # the whole pipeline from a sentence (sitl.eval.instructions)
        from sitl.eval.instructions import main as instructions_main

        return instructions_main(argv)
    ap = argparse.ArgumentParser(
        prog="python -m sitl.eval",
        description=__doc__,
        epilog="compare A.json B.json: two earlier runs on the same layouts, layout by layout "
        "(McNemar's exact test); record --out R.json A.json ...: runs merged without "
        "trajectories; --instructions direct|indirect ...: from a sentence in multi-goal "
        "layouts (python -m sitl.eval --instructions direct --help)",
    )
    ap.add_argument(
        "--scenario",
        action="append",
        choices=SCENARIOS,
        required=True,
        help="repeat for several scenarios",
    )
    ap.add_argument(
        "--method",
        action="append",
        choices=sorted(METHODS),
        required=True,
        help="repeat to compare methods on the same layouts",
    )
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0, help="offset into the evaluation seeds")
    add_engine_arguments(ap)
    ap.add_argument("--resume", action="store_true",
                    help="go on from the episodes already in the --json's .jsonl beside it "
                    "(the same command, cut short)")  # fmt: skip
    ap.add_argument("--max-episode-s", type=float, default=60.0)
    ap.add_argument(
        "--continue-on-collision",
        action="store_true",
        help="count collisions but keep flying (default: a crash ends the episode)",
    )
    ap.add_argument(
        "--self-stop",
        action="store_true",
        help="entering the success radius does not end the episode: the method must stop "
        "itself there (strict: a camera-only navigator has no position fix)",
    )
    ap.add_argument(
        "--planner",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a mission profile `planner:` field for the vlfly methods (repeatable), "
        "e.g. takeoff_scan=false",
    )
    ap.add_argument(
        "--vehicle",
        choices=("mavlink", "tello"),
        default="mavlink",
        help="tello: commands flown through the Tello stick mapping and response (whole rc "
        "units, dead band) instead of an autopilot's velocity loop",
    )
    ap.add_argument("--json", help="write all summaries to this file")
    ap.add_argument("--plots", help="write top-down trajectory plots to this folder")
    ap.add_argument("--n-plots", type=int, default=4)
    ap.add_argument(
        "--n-failure-plots",
        type=int,
        default=8,
        help="with --plots: also plot up to this many failed episodes per method and scenario "
        "(in PLOTS/failures)",
    )
    args = ap.parse_args(argv)
    if args.episodes <= 0 or args.workers <= 0:
        ap.error("--episodes and --workers must be positive")
    if args.n_plots < 0 or args.n_failure_plots < 0:
        ap.error("--n-plots and --n-failure-plots must not be negative")
    try:
        planner = parse_planner_overrides(args.planner)
    except ValueError as exc:
        ap.error(str(exc))
    options = EpisodeOptions(
        max_episode_s=args.max_episode_s,
        end_on_collision=not args.continue_on_collision,
        stop_at_goal=not args.self_stop,
        vehicle=args.vehicle,
    )
    if args.resume and not args.json:
        ap.error("--resume needs --json: the finished episodes are in the .jsonl beside it")
    run = {"command": "eval", "scenarios": args.scenario, "methods": args.method,
           "episodes": args.episodes, "seed": args.seed, "options": asdict(options),
           "planner": planner}  # fmt: skip
    try:
        log = ResultsLog(lines_path(args.json), run, resume=args.resume) if args.json else None
    except (ResumeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if log is not None and log.dropped_lines:
        print(f"--resume: {log.dropped_lines} cut-short lines dropped (flown again)",
              file=sys.stderr)  # fmt: skip
    label = lambda method: method if args.vehicle == "mavlink" else f"{method} ({args.vehicle})"  # noqa: E731
    engine = Engine(args.workers, args.address)
    total = len(args.scenario) * len(args.method) * args.episodes
    progress = Progress(total, "vlfly eval", done=len(log.done) if log else 0)
    summaries = []
    try:
        job_planner = shipped_planner(planner, engine)
        for scenario in args.scenario:
            for method in args.method:
                t0 = time.monotonic()
                done = {
                    key[2]: EpisodeResult.from_json(value)
                    for key, value in (log.done.items() if log else ())
                    if key[:2] == (scenario, method)
                }

                def finished(result: EpisodeResult, scenario=scenario, method=method) -> None:
                    if log is not None:
                        log.append((scenario, method, result.layout_seed), result.to_json())
                    progress.update(result.metrics().success)

                s = run_eval(
                    _with_planner(method, job_planner),
                    scenario,
                    args.episodes,
                    seed=args.seed,
                    options=options,
                    keep_trajectories=args.n_plots if args.plots else 0,
                    name=label(method),
                    engine=engine,
                    done=done,
                    on_result=finished,
                )
                if planner and method in PLANNER_METHODS:
                    s["planner"] = planner
                s["wall_s"] = round(time.monotonic() - t0, 2)
                s["engine"] = engine.stats.as_dict()
                summaries.append(s)
                resumed = f" ({len(done)} from --resume)" if done else ""
                print(f"{scenario}/{method}: {args.episodes} episodes in {s['wall_s']} s"
                      f"{resumed}", file=sys.stderr)  # fmt: skip
            if args.plots:
                written = plot_comparison(summaries, scenario, args.plots, args.n_plots)
                for summary in summaries:
                    if summary["scenario"] == scenario:
                        folder = f"{args.plots}/failures"
                        written += plot_failures(summary, folder, args.n_failure_plots)
                for p in written:
                    print(f"wrote {p}", file=sys.stderr)
    except KeyboardInterrupt:
        progress.close()
        return _interrupted(args, log, run, label)
    except EngineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        progress.close()
        engine.close()
        if log is not None:
            log.close()
    print(format_table(summaries))
    for comparison in paired_comparisons(summaries):
        print(comparison.describe())
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summaries if len(summaries) > 1 else summaries[0], f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
