"""`vlfly`: the console entry point, every sub-command.

The onboard sub-commands (fly, ground, operator, doctor, check, tello, replay, report) are
`companion.cli`'s and run through its runner (the same exit codes); this module adds the ones
that need the simulator or a workstation: `demo` (simulator + companion end to end), `sim`,
`eval`, `train` and `route`. Each imports its tool lazily, so `vlfly fly` loads none of them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from companion import cli as onboard
from companion.cli import Command


def _demo_arguments(parser: argparse.ArgumentParser) -> None:
    from typing import get_args

    from companion.sim_config import SimScenario

    parser.add_argument("--profile", type=Path, default=Path("mission_profiles/px4_sitl.yaml"))
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="plots and reports")
    parser.add_argument("--json", type=Path, default=None, help="also write the report here")
    parser.add_argument("--scenario", choices=get_args(SimScenario), default=None)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--gcs-port", type=int, default=14550,
                        help="where the sim's GCS link sends")  # fmt: skip
    parser.add_argument("--planner", choices=("goal_seeker", "vint"), default=None,
                        help="override the profile's planner: goal_seeker flies the reference "
                        "path from telemetry; vint records a route with the expert, then flies "
                        "it by camera only (VLFly)")  # fmt: skip
    parser.add_argument("--instruction", default=None,
                        help="ground this sentence first; refuse if it is ambiguous or names "
                        "something other than the scenario's goal")  # fmt: skip
    parser.add_argument("--follow", metavar="URL", default=None,
                        help="fly a real autopilot you started (PX4 SIH, ArduCopter SITL): the "
                        "simulator only renders the camera at its pose read from this MAVLink "
                        "URL (docs/simulator.md)")  # fmt: skip
    parser.add_argument("--pose-source", choices=("estimate", "truth"), default="estimate",
                        help="with --follow: render at the autopilot's estimate, or at its "
                        "simulator's own state (truth: PX4 SIH's HIL_STATE_QUATERNION)",
                        )  # fmt: skip


def _cmd_demo(args: argparse.Namespace) -> int:
    from companion.flight_grounding import ground_for_flight, with_route_pool
    from companion.profile import load_profile
    from vlfly_tools.demo import format_report, record_scene_routes, run_demo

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
    grounding = ground_for_flight(profile, args.instruction)
    report = run_demo(
        args.profile,
        args.out,
        args.json,
        args.scenario,
        args.seed,
        args.gcs_port,
        grounding,
        planner=args.planner,
        progress=onboard.progress_printer(),
        follow=args.follow,
        pose_source=args.pose_source,
    )
    print("mission finished:\n" + format_report(report, args.out))
    if report["outcome"] == "stopped":
        return onboard.exit_code("stopped")
    return 0 if report["reached_goal"] and report["collisions"] == 0 else 1


def _cmd_sim(argv: list[str]) -> int:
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
        from vlfly_tools.route_record import main as record_main

        return record_main(argv[1:])
    print("usage: vlfly route record (--video FILE | --scenario box --seed N) --out DIR "
          "[--period 1.0]", file=sys.stderr)  # fmt: skip
    return 2


DEMO = Command("demo", "fly a SITL mission end to end (simulator + companion)", _cmd_demo,
               _demo_arguments)  # fmt: skip
TOOL_PASSTHROUGH: tuple[Command, ...] = (
    Command("sim", "run the simulator in real time (see vlfly sim --help)", _cmd_sim),
    Command("eval", "lockstep evaluation: NE / OS / SR / SPL (vlfly eval --help)", _cmd_eval),
    Command("train", "expert demonstrations (train data) and ViNT training (train model), "
            "weight averaging (train average)", _cmd_train),
    Command("route", "record a topological route (vlfly route record --help)", _cmd_route),
)  # fmt: skip
# Every `vlfly` sub-command, in `vlfly --help` order.
COMMANDS: tuple[Command, ...] = (
    DEMO,
    *onboard.PARSED_COMMANDS,
    *TOOL_PASSTHROUGH,
    *onboard.PASSTHROUGH_COMMANDS,
)


def build_parser() -> argparse.ArgumentParser:
    """The full `vlfly` parser (all sub-commands)."""
    return onboard.build_parser(COMMANDS)


def main(argv: list[str] | None = None) -> int:
    """`vlfly`: every sub-command, with `companion.cli.main`'s exit codes."""
    return onboard.main(argv, COMMANDS)


if __name__ == "__main__":
    sys.exit(main())
