"""`vlfly`'s onboard sub-commands and the runner every `vlfly` sub-command goes through.

The onboard ones (fly, ground, operator, doctor, check, tello, replay, report) need only the app
and the models. The full `vlfly` entry point is `vlfly_tools.cli`, which adds the commands that
need the simulator or a workstation (demo, sim, eval, train, route) to these `COMMANDS`; the
companion core never imports `sitl`. `python -m companion.cli` is the onboard part alone, as a
companion computer installed without the simulator would run it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from companion.errors import AmbiguousGoal, ConfigError, VlflyError


@dataclass(frozen=True)
class Command:
    """One `vlfly` sub-command. With `arguments`, `vlfly` parses its options and `run` gets the
    `argparse.Namespace`; without, the rest of the command line goes to `run` unparsed (a tool
    with its own parser, so `vlfly NAME --help` is that tool's help)."""

    name: str
    help: str
    run: Callable[..., int]
    arguments: Callable[[argparse.ArgumentParser], None] | None = None


def write_json(path: Path, data: dict[str, Any]) -> None:
    """A command's --json report (the parent folder made if needed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=True, default=float) + "\n")


def progress_printer(stream: TextIO = sys.stderr) -> Callable[[str], None]:
    """One line per mission phase and failsafe change, stamped with the time since start."""
    import time

    start = time.monotonic()

    def say(text: str) -> None:
        print(f"[{time.monotonic() - start:6.1f} s] {text}", file=stream, flush=True)

    return say


def exit_code(outcome: str) -> int:
    """0 reached; 130 stopped by a signal (as a shell reports Ctrl-C); 1 anything else."""
    return {"reached": 0, "stopped": 130}.get(outcome, 1)


def _check_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("profile", type=Path)


def _cmd_check(args: argparse.Namespace) -> int:
    from companion.profile import load_profile

    profile = load_profile(args.profile)
    print(f"{args.profile}: ok ({profile.name}: {profile.vehicle.type} at "
          f"{profile.vehicle.connection})")  # fmt: skip
    return 0


def _doctor_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("profile", type=Path)
    parser.add_argument("--log-dir", type=Path, default=None,
                        help="check this folder for room (default: recorder.dir)")  # fmt: skip
    parser.add_argument("--listen", type=float, default=3.0,
                        help="seconds to measure telemetry and camera rates")  # fmt: skip
    parser.add_argument("--json", type=Path, default=None)


def _cmd_doctor(args: argparse.Namespace) -> int:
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


def _fly_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--profile", type=Path, required=True)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--instruction", default=None, help="ground it first; refuse if ambiguous")
    parser.add_argument(
        "--record",
        type=Path,
        default=None,
        help="the flight's MCAP file (default: recorder.dir/<name>-<UTC time>.mcap)",
    )
    parser.add_argument("--no-record", action="store_true", help="write no flight recording")


def _cmd_fly(args: argparse.Namespace) -> int:
    from companion.app import fly_mission, recording_path
    from companion.builders import build_navigator
    from companion.flight_grounding import ground_for_flight, with_grounded_route
    from companion.profile import load_profile

    profile = load_profile(args.profile)
    grounding = ground_for_flight(profile, args.instruction)  # refuses when ambiguous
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


def _operator_arguments(parser: argparse.ArgumentParser) -> None:
    from companion.operator.cli import add_arguments

    add_arguments(parser)


def _cmd_operator(args: argparse.Namespace) -> int:
    from companion.operator.cli import run

    return run(args)


def _ground_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("instruction")
    parser.add_argument("--profile", type=Path, default=None, help="its grounding: section")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--top-k", type=int, default=None)


def _load_grounder(profile_path: Path | None) -> Any:
    from companion.grounding import Grounder
    from companion.grounding_config import GroundingConfig
    from companion.profile import load_profile

    config = GroundingConfig()
    if profile_path is not None:
        config = load_profile(profile_path).grounding or config
    return Grounder(config)


def _cmd_ground(args: argparse.Namespace) -> int:
    from companion.grounding import format_outcome

    grounder = _load_grounder(args.profile)
    outcome = grounder.ground(args.instruction)
    top_k = args.top_k or grounder.config.top_k
    print(format_outcome(outcome, top_k))
    if args.json:
        write_json(args.json, {**outcome.to_dict(top_k), "setup_ms": grounder.setup_ms})
    return 3 if outcome.ambiguous else 0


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


# In `vlfly --help` order; `vlfly_tools.cli` puts its commands between and around these.
PARSED_COMMANDS: tuple[Command, ...] = (
    Command("fly", "fly the profile's mission on a real or SITL vehicle", _cmd_fly,
            _fly_arguments),
    Command("ground", "instruction -> item -> ranked goal images", _cmd_ground, _ground_arguments),
    Command("operator", "command and watch a mission over MQTT", _cmd_operator,
            _operator_arguments),
    Command("doctor", "check this machine can fly the profile: link, telemetry rates, camera, "
            "models and their speed, disk", _cmd_doctor, _doctor_arguments),
    Command("check", "validate a mission profile", _cmd_check, _check_arguments),
)  # fmt: skip
PASSTHROUGH_COMMANDS: tuple[Command, ...] = (
    Command("tello", "measure a Tello's stick response (vlfly tello calibrate)", _cmd_tello),
    Command("replay", "re-run the planner on a flight recording (FLIGHT.mcap)", _cmd_replay),
    Command("report", "plots of a flight recording (FLIGHT.mcap)", _cmd_report),
)
COMMANDS: tuple[Command, ...] = (*PARSED_COMMANDS, *PASSTHROUGH_COMMANDS)


def build_parser(commands: Sequence[Command] = COMMANDS) -> argparse.ArgumentParser:
    """The `vlfly` parser over `commands` (a pass-through one is listed, its options are not)."""
    parser = argparse.ArgumentParser(prog="vlfly", description="VLFly companion computer app")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    sub = parser.add_subparsers(dest="command", required=True)
    for command in commands:
        if command.arguments is None:
            sub.add_parser(command.name, help=command.help, add_help=False)
            continue
        parsed = sub.add_parser(command.name, help=command.help)
        command.arguments(parsed)
        parsed.set_defaults(handler=command.run)
    return parser


def _leading_verbosity(argv: Sequence[str]) -> tuple[int, int]:
    """The global verbosity flags before the sub-command (-v, -vv, --verbose): their count and
    where the sub-command starts."""
    count = 0
    for index, arg in enumerate(argv):
        if arg == "--verbose":
            count += 1
        elif len(arg) > 1 and arg.startswith("-") and set(arg[1:]) == {"v"}:
            count += len(arg) - 1
        else:
            return count, index
    return count, len(argv)


def _configure_logging(verbose: int) -> None:
    logging.basicConfig(
        level=logging.WARNING - 10 * verbose,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def main(argv: list[str] | None = None, commands: Sequence[Command] = COMMANDS) -> int:
    """Run one sub-command of `commands`; the exit code says how it ended (0 done, 1 failed,
    2 a bad profile or usage, 3 an ambiguous goal refused, 130 interrupted)."""
    argv = sys.argv[1:] if argv is None else argv
    passthrough = {c.name: c.run for c in commands if c.arguments is None}
    verbose, first = _leading_verbosity(argv)
    if first < len(argv) and argv[first] in passthrough:
        # A tool with its own parser (`vlfly -v sim ...`): the global -v still sets logging.
        command, rest = passthrough[argv[first]], argv[first + 1 :]
        _configure_logging(verbose)
        handler = lambda: command(rest)  # noqa: E731
    else:
        args = build_parser(commands).parse_args(argv)
        _configure_logging(args.verbose)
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
