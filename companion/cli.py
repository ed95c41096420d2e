"""`vlfly`: the command line (demo, sim, fly, check)."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from pathlib import Path

from companion.errors import ConfigError, VlflyError
from companion.grounding import AmbiguousGoal


def _cmd_check(args: argparse.Namespace) -> int:
    from companion.profile import load_profile

    profile = load_profile(args.profile)
    print(f"{args.profile}: ok ({profile.name}: {profile.vehicle.type} at "
          f"{profile.vehicle.connection})")  # fmt: skip
    return 0


def _cmd_doctor(args: argparse.Namespace) -> int:
    import asyncio
    import json

    from companion.doctor import Doctor, results_json

    print(f"vlfly doctor: {args.profile}", flush=True)
    doctor = Doctor(
        args.profile,
        log_dir=args.log_dir,
        listen_s=args.listen,
        on_result=lambda result: print(result.line(), flush=True),
    )
    asyncio.run(doctor.run())
    failed = [r.name for r in doctor.results if r.status == "fail"]
    print("ready to fly" if not failed else f"not ready: {', '.join(failed)} failed")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results_json(doctor), indent=2))
    return 0 if not failed else 1


def _ground_for_flight(profile, instruction: str | None):
    """Ground the mission's instruction (CLI flag or profile) before anything flies."""
    from companion.grounding import Grounder, format_outcome
    from companion.profile import GroundingConfig

    config = profile.grounding or GroundingConfig()
    instruction = instruction or config.instruction
    if not instruction:
        return None
    outcome = Grounder(config).ground(instruction)
    mqtt = profile.operator.mqtt
    ask = outcome.ambiguous or config.confirm_always
    if ask and config.on_ambiguous == "ask" and mqtt is not None and not sys.stdin.isatty():
        outcome = _confirm_over_mqtt(mqtt, outcome, config)
    else:
        outcome = resolve_ambiguity(outcome, config.on_ambiguous, config.top_k,
                                    always=config.confirm_always)  # fmt: skip
    print(format_outcome(outcome, config.top_k), flush=True)
    return outcome


def _confirm_over_mqtt(mqtt, outcome, config):
    """The operator picks the goal on P/goal / P/command before anything arms (no terminal)."""
    from companion.operator.goal_confirm import chosen_outcome, confirm_over_mqtt

    print(f"waiting up to {config.confirm_timeout_s:g} s for the operator to confirm the goal "
          f"over MQTT ({mqtt.topic_prefix}/goal)", file=sys.stderr, flush=True)  # fmt: skip
    choice = asyncio.run(confirm_over_mqtt(mqtt, outcome, config.top_k, config.confirm_timeout_s))
    if choice is None:
        raise AmbiguousGoal(outcome, "the operator refused or did not answer over MQTT")
    return chosen_outcome(outcome, choice)


def _cmd_demo(args: argparse.Namespace) -> int:
    from companion.demo import format_report, record_scene_routes, run_demo
    from companion.profile import load_profile

    profile = load_profile(args.profile)
    wants = args.instruction or (profile.grounding and profile.grounding.instruction)
    vint = (args.planner or profile.planner.type) == "vint"
    pool = (
        record_scene_routes(args.profile, args.out, args.scenario, args.seed)
        if (wants and vint)
        else None
    )
    if pool is not None:  # a multi-goal scene: ground over a route to each of its goals
        print(f"recorded a route to each goal of the scene: {pool}", flush=True)
        profile = with_route_pool(profile, pool)
    grounding = _ground_for_flight(profile, args.instruction)
    report = run_demo(
        args.profile,
        args.out,
        args.json,
        args.scenario,
        args.seed,
        args.gcs_port,
        grounding,
        planner=args.planner,
        progress=progress_printer(),
    )
    print("mission finished:\n" + format_report(report, args.out))
    if report["outcome"] == "stopped":
        return exit_code("stopped")
    return 0 if report["reached_goal"] and report["collisions"] == 0 else 1


def with_route_pool(profile, pool: Path):
    """The profile grounding over the routes in ``pool`` (`pool_layout: routes`)."""
    from companion.profile import GroundingConfig

    grounding = (profile.grounding or GroundingConfig()).model_copy(
        update={"pool": pool, "pool_layout": "routes"}
    )
    return profile.model_copy(update={"grounding": grounding})


def with_grounded_route(profile, grounding):
    """Over a route pool, the planner flies the route the grounding chose."""
    from companion.profile import VintPlannerConfig

    best = grounding.ranking.best if grounding is not None else None
    if best is None or best.route is None:
        return profile
    if not isinstance(profile.planner, VintPlannerConfig):
        raise ConfigError(
            "grounding.pool_layout: routes chose a route, but planner.type is not 'vint'"
        )
    planner = profile.planner.model_copy(update={"route": best.path.parent, "goal_image": None})
    return profile.model_copy(update={"planner": planner})


def progress_printer(stream=sys.stderr):
    """One line per mission phase and failsafe change, stamped with the time since start."""
    import time

    start = time.monotonic()

    def say(text: str) -> None:
        print(f"[{time.monotonic() - start:6.1f} s] {text}", file=stream, flush=True)

    return say


def exit_code(outcome: str) -> int:
    """0 reached; 130 stopped by a signal (as a shell reports Ctrl-C); 1 anything else."""
    return {"reached": 0, "stopped": 130}.get(outcome, 1)


def _cmd_fly(args: argparse.Namespace) -> int:
    from companion.app import build_navigator, fly_mission, recording_path
    from companion.profile import load_profile
    from companion.report import write_json

    profile = load_profile(args.profile)
    grounding = _ground_for_flight(profile, args.instruction)  # refuses when ambiguous
    profile = with_grounded_route(profile, grounding)  # over a route pool: the chosen route
    navigator = build_navigator(profile)
    recording = None if args.no_record else args.record or recording_path(profile)
    try:
        result, camera_log = asyncio.run(
            fly_mission(
                profile,
                navigator,
                progress=progress_printer(),
                goal=grounding.goal_summary() if grounding else None,
                recording=recording,
            )
        )
    except (VlflyError, asyncio.CancelledError, KeyboardInterrupt) as error:
        # Nothing flew (no link, no camera, interrupted while connecting): still a report.
        outcome = "error" if isinstance(error, VlflyError) else "stopped"
        report = {"outcome": outcome, "reached_goal": False, "error": str(error) or outcome}
        if args.json:
            write_json(args.json, report)
        if isinstance(error, VlflyError):
            raise
        print("interrupted before the mission started", file=sys.stderr)
        return 130
    report = {
        **result.summary(),
        "camera": camera_log.summary() if camera_log else None,
        "grounding": grounding.to_dict(top_k=5) if grounding else None,
    }
    print(json.dumps(report, indent=2, default=float))
    if args.json:
        write_json(args.json, report)
    return exit_code(result.outcome)


def _cmd_operator(args: argparse.Namespace) -> int:
    from companion.operator.cli import run

    return run(args)


def _load_grounder(profile_path: Path | None):
    from companion.grounding import Grounder
    from companion.profile import GroundingConfig, load_profile

    config = GroundingConfig()
    if profile_path is not None:
        config = load_profile(profile_path).grounding or config
    return Grounder(config)


def resolve_ambiguity(outcome, on_ambiguous: str, top_k: int, *, always: bool = False):
    """Ask the operator to pick a goal (only on a terminal), or refuse. Returns the outcome
    with the chosen entry first, or raises AmbiguousGoal. `always`: ask even when clear."""
    from dataclasses import replace

    from companion.grounding import format_outcome

    if not outcome.ambiguous and not always:
        return outcome
    if on_ambiguous != "ask" or not sys.stdin.isatty():
        raise AmbiguousGoal(outcome)
    print(format_outcome(outcome, top_k))
    answer = input(f"ambiguous goal: pick 1-{top_k} or press Enter to abort: ").strip()
    if not answer.isdigit() or not 1 <= int(answer) <= min(top_k, len(outcome.ranking.entries)):
        raise AmbiguousGoal(outcome)
    entries = list(outcome.ranking.entries)
    chosen = entries.pop(int(answer) - 1)
    ranking = replace(outcome.ranking, entries=[chosen, *entries], ambiguous=False,
                      reason=f"operator chose {chosen.path.name}")  # fmt: skip
    return replace(outcome, ranking=ranking)


def _cmd_ground(args: argparse.Namespace) -> int:
    from companion.grounding import format_outcome
    from companion.report import write_json

    grounder = _load_grounder(args.profile)
    outcome = grounder.ground(args.instruction)
    top_k = args.top_k or grounder.config.top_k
    print(format_outcome(outcome, top_k))
    if args.json:
        write_json(args.json, {**outcome.to_dict(top_k), "setup_ms": grounder.setup_ms})
    return 3 if outcome.ambiguous else 0


def _cmd_sim(argv: list[str]) -> int:
    # The simulator is a developer tool shipped beside the app; the companion core never
    # imports it, only this sub-command does, lazily.
    from sitl.realtime import main as sim_main

    return sim_main(argv)


def _cmd_eval(argv: list[str]) -> int:
    # Lockstep evaluation lives with the simulator (privileged baselines need its layouts).
    from sitl.eval.__main__ import main as eval_main

    return eval_main(argv)


def _cmd_train(argv: list[str]) -> int:
    """`vlfly train data ...` records expert demonstrations; `vlfly train model ...` trains;
    `vlfly train average ...` writes the weight average of fine-tuned files."""
    if argv[:1] == ["data"]:
        from sitl.datagen import main as datagen_main

        return datagen_main(argv[1:])
    if argv[:1] == ["model"]:
        from models.planner.train import main as train_main

        return train_main(argv[1:])
    if argv[:1] == ["average"]:
        from models.planner.average import main as average_main

        return average_main(argv[1:])
    print("usage: vlfly train data --out DIR --scenario box ... | vlfly train model --config "
          "models/planner/train_config.yaml --data DIR --out DIR | vlfly train average --out "
          "FILE A.pt B.pt", file=sys.stderr)  # fmt: skip
    return 2


def _cmd_route(argv: list[str]) -> int:
    """`vlfly route record ...`: save a topological route from a flown log or the simulator."""
    if argv[:1] == ["record"]:
        from companion.route_record import main as record_main

        return record_main(argv[1:])
    print("usage: vlfly route record (--video FILE | --scenario box --seed N) --out DIR "
          "[--period 1.0]", file=sys.stderr)  # fmt: skip
    return 2


def _cmd_tello(argv: list[str]) -> int:
    if argv[:1] == ["calibrate"]:
        from companion.vehicle.tello_calibrate import main as calibrate_main

        return calibrate_main(argv[1:])
    print("usage: vlfly tello calibrate [--host 192.168.10.1] [--command-port 8889] "
          "[--state-port 8890] [--hold 2.0]", file=sys.stderr)  # fmt: skip
    return 2


def _cmd_replay(argv: list[str]) -> int:
    from companion.recorder.replay import main as replay_main

    return replay_main(argv)


def _cmd_report(argv: list[str]) -> int:
    from companion.recorder.plots import main as report_main

    return report_main(argv)


# Sub-commands that hand their arguments to a tool's own parser.
PASSTHROUGH = {"sim": _cmd_sim, "eval": _cmd_eval, "train": _cmd_train, "route": _cmd_route,
               "tello": _cmd_tello, "replay": _cmd_replay, "report": _cmd_report}  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    from typing import get_args

    from companion.profile import SimScenario

    parser = argparse.ArgumentParser(prog="vlfly", description="VLFly companion computer app")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="fly a SITL mission end to end (simulator + companion)")
    demo.add_argument("--profile", type=Path, default=Path("mission_profiles/px4_sitl.yaml"))
    demo.add_argument("--out", type=Path, default=Path("out/demo"), help="plots and reports")
    demo.add_argument("--json", type=Path, default=None, help="also write the report here")
    demo.add_argument("--scenario", choices=get_args(SimScenario), default=None)
    demo.add_argument("--seed", type=int, default=None)
    demo.add_argument("--gcs-port", type=int, default=14550, help="where the sim's GCS link sends")
    demo.add_argument("--planner", choices=("goal_seeker", "vint"), default=None,
                      help="override the profile's planner: goal_seeker flies the reference "
                      "path from telemetry; vint records a route with the expert, then flies "
                      "it by camera only (VLFly)")  # fmt: skip
    demo.add_argument("--instruction", default=None,
                      help="ground this sentence first; refuse if it is ambiguous or names "
                      "something other than the scenario's goal")  # fmt: skip
    demo.set_defaults(handler=_cmd_demo)

    fly = sub.add_parser("fly", help="fly the profile's mission on a real or SITL vehicle")
    fly.add_argument("--profile", type=Path, required=True)
    fly.add_argument("--json", type=Path, default=None)
    fly.add_argument("--instruction", default=None, help="ground it first; refuse if ambiguous")
    fly.add_argument(
        "--record",
        type=Path,
        default=None,
        help="the flight's MCAP file (default: recorder.dir/<name>-<UTC time>.mcap)",
    )
    fly.add_argument("--no-record", action="store_true", help="write no flight recording")
    fly.set_defaults(handler=_cmd_fly)

    ground = sub.add_parser("ground", help="instruction -> item -> ranked goal images")
    ground.add_argument("instruction")
    ground.add_argument("--profile", type=Path, default=None, help="its grounding: section")
    ground.add_argument("--json", type=Path, default=None)
    ground.add_argument("--top-k", type=int, default=None)
    ground.set_defaults(handler=_cmd_ground)

    operator = sub.add_parser("operator", help="command and watch a mission over MQTT")
    from companion.operator.cli import add_arguments as operator_arguments

    operator_arguments(operator)
    operator.set_defaults(handler=_cmd_operator)

    doctor = sub.add_parser("doctor", help="check this machine can fly the profile: link, "
                            "telemetry rates, camera, models and their speed, disk")  # fmt: skip
    doctor.add_argument("profile", type=Path)
    doctor.add_argument("--log-dir", type=Path, default=None,
                        help="check this folder for room (default: recorder.dir)")  # fmt: skip
    doctor.add_argument("--listen", type=float, default=3.0,
                        help="seconds to measure telemetry and camera rates")  # fmt: skip
    doctor.add_argument("--json", type=Path, default=None)
    doctor.set_defaults(handler=_cmd_doctor)

    check = sub.add_parser("check", help="validate a mission profile")
    check.add_argument("profile", type=Path)
    check.set_defaults(handler=_cmd_check)

    sub.add_parser("sim", help="run the simulator in real time (see vlfly sim --help)",
                   add_help=False)  # fmt: skip
    sub.add_parser("eval", help="lockstep evaluation: NE / OS / SR / SPL (vlfly eval --help)",
                   add_help=False)  # fmt: skip
    sub.add_parser("train", help="expert demonstrations (train data) and ViNT training "
                   "(train model), weight averaging (train average)", add_help=False)  # fmt: skip
    sub.add_parser("route", help="record a topological route (vlfly route record --help)",
                   add_help=False)  # fmt: skip
    sub.add_parser("tello", help="measure a Tello's stick response (vlfly tello calibrate)",
                   add_help=False)  # fmt: skip
    sub.add_parser("replay", help="re-run the planner on a flight recording (FLIGHT.mcap)",
                   add_help=False)  # fmt: skip
    sub.add_parser("report", help="plots of a flight recording (FLIGHT.mcap)",
                   add_help=False)  # fmt: skip
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in PASSTHROUGH:
        command, rest = PASSTHROUGH[argv[0]], argv[1:]
        handler = lambda: command(rest)  # noqa: E731
    else:
        args = build_parser().parse_args(argv)
        logging.basicConfig(
            level=logging.WARNING - 10 * args.verbose,
            format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        )
        handler = lambda: args.handler(args)  # noqa: E731
    # A planner that holds the GIL (pure Python) would otherwise delay the setpoint timer by up
    # to the default 5 ms switch interval (bench/bench_setpoint_stream.py measures this).
    sys.setswitchinterval(0.001)
    try:
        return handler()
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except AmbiguousGoal as error:
        print(f"error: {error}", file=sys.stderr)
        return 3
    except VlflyError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
