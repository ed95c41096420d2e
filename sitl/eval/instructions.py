"""`vlfly eval --instructions direct|indirect`: the whole VLFly pipeline, from a sentence.

Per episode (evaluation layout seeds, never used to choose anything):

1. a multi-goal layout (`--goals`, default 3: distinct items, `sitl.world.goals`);
2. a route to every goal, recorded by the lockstep expert, and a goal view of each
   (`sitl.expert_routes.record_pool_in_sim`): the route pool a user would have;
3. the VLFly navigator flies each route by camera (lockstep, the defaults of `vlfly fly`),
   so every way grounding could choose has a measured flight;
4. a target goal (drawn from the seed) and, per instruction kind, an instruction for it from
   the instruction set (`--instruction-set held-out`, the default: written after the gate
   was tuned, so it chose nothing; `tuning`: the bundled set the gate was tuned on);
5. each grounding variant (`--encoder`: embedding, none, llama_cpp, ...) grounds the instruction
   over the pool as `vlfly fly --instruction` does: refused, or a route. Its outcome is that
   route's flight.

Outcomes: `success` (the target reached), `wrong_goal` (another goal reached: never acceptable),
`refused` (safe), `failed` (the right route, and its flight failed) and `lost` (a wrong route that
was not reached either). SPL uses the target's shortest path. The flights are flown once per
layout and shared by all variants and kinds, so those differ only where grounding does.

``--self-stop`` flies every route with the runner's strict rule (entering the success radius
does not end the flight: the navigator must stop itself there, as a real vehicle must);
``--planner FIELD=VALUE`` overrides the navigator's profile fields (``checkpoint=...`` flies
another planner file); ``--validation`` flies training-range layouts (`seeds.validation_seeds`,
never flown for data) instead of the evaluation seeds, for choosing anything.

    python -m sitl.eval --instructions direct --instructions indirect --scenario box \\
        --episodes 100 --workers 2 [--encoder embedding --encoder none] [--json out.json]
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import sys
import tarfile
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sitl.engine import Engine, EngineError, add_engine_arguments
from sitl.eval.metrics import spl
from sitl.eval.results_log import Progress, ResultsLog, ResumeError, lines_path
from sitl.eval.runner import EpisodeOptions
from sitl.eval.seeds import eval_seeds, validation_seeds
from sitl.world import GOAL_ITEMS

REPO = Path(__file__).resolve().parents[2]
INSTRUCTION_SETS = {
    "held-out": REPO / "models" / "data" / "grounding_heldout.yaml",
    "tuning": REPO / "models" / "data" / "grounding_set.yaml",
}
_SALT = 4241  # the target's generator, apart from the layout's


@dataclass
class Flight:
    item: str
    reached: bool
    final_distance_m: float
    path_length_m: float
    shortest_path_m: float
    collisions: int
    crashed: bool
    timeout: bool
    stopped: bool = False  # the navigator declared arrival (where it stopped is judged)


def fly_layout(
    scenario: str,
    seed: int,
    goals: int,
    workdir: str,
    planner: dict[str, Any] | None = None,
    options: EpisodeOptions | None = None,
    return_pool: bool = False,
) -> dict[str, Any]:
    """Routes and a flight to every goal of one multi-goal layout (runs in a worker);
    ``planner`` overrides the navigator's profile fields, ``options`` the episode rules.
    ``return_pool`` adds the route pool as a tar archive (``pool_archive``, bytes), for a
    worker on another machine than the one that grounds over it."""
    from companion.control.route import load_route
    from sitl.eval.metrics import SUCCESS_RADIUS_M
    from sitl.eval.runner import MethodSpec, run_episode
    from sitl.eval.vlfly_method import VlflyPolicy
    from sitl.expert_routes import record_pool_in_sim, route_folder_name
    from sitl.world import generate_layout

    layout = generate_layout(scenario, seed, goals)
    name = f"{scenario}_{seed}"
    # On another machine the pool is recorded in a scratch folder and travels back as data.
    base = Path(tempfile.mkdtemp(prefix="vlfly-pool-")) if return_pool else Path(workdir)
    pool = record_pool_in_sim(scenario, seed, goals, base / name)
    flights = []
    for goal in layout.goals:
        policy = VlflyPolicy(**(planner or {}))
        policy.fixed_route = load_route(pool / route_folder_name(goal.item)).images
        result = run_episode(MethodSpec(lambda p=policy: p, needs_camera=True), scenario, seed,
                             options or EpisodeOptions(), layout=layout.with_goal(goal.item),
                             method_name="vlfly")  # fmt: skip
        traj = result.trajectory_ned[:, :2]
        flights.append(
            Flight(
                goal.item,
                bool(result.final_distance_m <= SUCCESS_RADIUS_M and not result.crashed),
                result.final_distance_m,
                float(np.sum(np.hypot(*np.diff(traj, axis=0).T))),
                result.shortest_path_m,
                result.collisions,
                result.crashed,
                result.timeout,
                result.stopped,
            )
        )
    flown = {
        "scenario": scenario,
        "seed": seed,
        "pool": str(Path(workdir) / name),
        "items": [g.item for g in layout.goals],
        "flights": [asdict(f) for f in flights],
    }
    if return_pool:
        flown["pool_archive"] = _archive(pool)
        shutil.rmtree(base, ignore_errors=True)
    return flown


def _archive(folder: Path) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        tar.add(folder, arcname=".")
    return buffer.getvalue()


def _unpack_pool(layout: dict[str, Any]) -> None:
    """A pool flown on another node, written where this machine grounds over it."""
    archive = layout.pop("pool_archive", None)
    pool = Path(layout["pool"])
    if archive is None or pool.is_dir():
        return
    pool.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(pool, filter="data")


def pick_instructions(items: list[str], seed: int, examples) -> tuple[str, dict[str, str]]:
    """The episode's target (one of the layout's goals) and an instruction per kind for it."""
    rng = np.random.default_rng([seed, _SALT])
    target = items[int(rng.integers(len(items)))]
    chosen = {}
    for kind in ("direct", "indirect"):
        pool = [e.instruction for e in examples if e.item == target and e.kind == kind]
        chosen[kind] = pool[int(rng.integers(len(pool)))]
    return target, chosen


def outcome_of(grounding, target: str, flights: dict[str, dict]) -> dict[str, Any]:
    """What one grounding leads to, with the layout's measured flights."""
    if grounding.ambiguous:
        return {"outcome": "refused", "chosen": None, "p": grounding.ranking.best.p, "spl": 0.0}
    chosen = grounding.ranking.best.label
    flight = flights[chosen]
    if chosen == target:
        outcome = "success" if flight["reached"] else "failed"
    else:
        outcome = "wrong_goal" if flight["reached"] else "lost"
    score = 0.0
    if outcome == "success":
        score = spl(True, flight["shortest_path_m"], flight["path_length_m"])
    return {"outcome": outcome, "chosen": chosen, "p": grounding.ranking.best.p, "spl": score}


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    share = lambda k: 100.0 * sum(r["outcome"] == k for r in rows) / max(1, n)  # noqa: E731
    return {
        "episodes": n,
        "success_pct": share("success"),
        "wrong_goal_pct": share("wrong_goal"),
        "refused_pct": share("refused"),
        "failed_pct": share("failed"),
        "lost_pct": share("lost"),
        "spl": float(np.mean([r["spl"] for r in rows])) if rows else 0.0,
    }


def encoder_config(name: str):
    from models.instruction import (
        EmbeddingEncoderConfig,
        LlamaCppEncoderConfig,
        PassthroughEncoderConfig,
    )

    return {
        "embedding": EmbeddingEncoderConfig(),
        "none": PassthroughEncoderConfig(),
        "llama_cpp": LlamaCppEncoderConfig(few_shot=True),
        "llama_cpp_constrained": LlamaCppEncoderConfig(few_shot=True, constrain=True),
    }[name]


def fly_layouts(
    units: list[tuple[str, int]],
    args: argparse.Namespace,
    run: dict[str, Any],
    planner: dict[str, Any],
    options: EpisodeOptions,
    workdir: Path,
) -> list[dict[str, Any]]:
    """Every (scenario, seed) room flown on the engine, in ``units`` order; each appended to
    the .jsonl beside ``--json`` as it lands, and those already there (``--resume``) kept."""
    log = ResultsLog(lines_path(args.json), run, resume=args.resume) if args.json else None
    done: dict[tuple, dict[str, Any]] = dict(log.done) if log else {}
    progress = Progress(len(units), "vlfly eval --instructions", done=len(done))
    engine = Engine(args.workers, args.address)
    try:
        from sitl.eval.__main__ import shipped_planner

        job_planner = shipped_planner(planner, engine)
        jobs = [(sc, s, args.goals, str(workdir), job_planner, options, engine.remote_nodes)
                for sc, s in units if (sc, s) not in done]  # fmt: skip
        for _, layout in engine.run(fly_layout, jobs):
            _unpack_pool(layout)
            key = (layout["scenario"], layout["seed"])
            done[key] = layout
            if log is not None:
                log.append(key, layout)
            progress.update(all(f["reached"] for f in layout["flights"]))
    finally:
        progress.close()
        engine.close()
        if log is not None:
            log.close()
    return [done[unit] for unit in units]


def main(argv: Sequence[str] | None = None) -> int:
    from companion.grounding import Grounder
    from companion.grounding_config import GroundingConfig
    from models.instruction import load_grounding_set

    ap = argparse.ArgumentParser(
        prog="vlfly eval --instructions", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--instructions", action="append", choices=("direct", "indirect"),
                    required=True)  # fmt: skip
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="offset into the evaluation seeds")
    ap.add_argument("--goals", type=int, default=3)
    add_engine_arguments(ap)
    ap.add_argument("--resume", action="store_true",
                    help="go on from the layouts already in the --json's .jsonl (the same "
                    "command, cut short; its route pools are in --workdir)")  # fmt: skip
    encoders = ("embedding", "none", "llama_cpp", "llama_cpp_constrained")
    ap.add_argument("--encoder", action="append", default=None, choices=encoders)
    ap.add_argument("--instruction-set", choices=tuple(INSTRUCTION_SETS), default="held-out")
    ap.add_argument("--workdir", type=Path, default=None,
                    help="keep the route pools here (default: beside --json, else a temporary "
                    "folder)")  # fmt: skip
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--self-stop", action="store_true",
                    help="entering the success radius does not end a flight: the navigator "
                    "must stop itself there (as a real vehicle must)")  # fmt: skip
    ap.add_argument("--planner", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a profile `planner:` field of the navigator (repeatable), "
                    "e.g. checkpoint=runs/ft/vint_lite.pt")  # fmt: skip
    ap.add_argument("--validation", action="store_true",
                    help="fly validation layouts (training seed range, never flown for "
                    "data), not evaluation ones: to choose a default or a checkpoint")  # fmt: skip
    ap.add_argument("--flights", type=Path, default=None,
                    help="an earlier run's --json: ground again over its pools and flights, "
                    "fly nothing (another --encoder or instruction set)")  # fmt: skip
    args = ap.parse_args(argv)
    scenarios = args.scenario or ["box"]
    chosen_encoders = args.encoder or ["embedding"]
    examples = [e for e in load_grounding_set(INSTRUCTION_SETS[args.instruction_set])
                if e.item in GOAL_ITEMS]  # fmt: skip
    from sitl.eval.__main__ import parse_planner_overrides

    try:
        planner = parse_planner_overrides(args.planner)
    except ValueError as exc:
        ap.error(str(exc))
    options = EpisodeOptions(stop_at_goal=not args.self_stop)
    seeds = validation_seeds if args.validation else eval_seeds
    if args.resume and (args.json is None or args.flights is not None):
        ap.error("--resume needs --json (the flown layouts are in the .jsonl beside it) and "
                 "flies: it does not combine with --flights")  # fmt: skip
    workdir = args.workdir or (
        args.json.with_suffix(".pools") if args.json is not None
        else Path(tempfile.mkdtemp(prefix="vlfly-instructions-"))
    ).resolve()  # fmt: skip
    started = time.monotonic()
    if args.flights is not None:
        earlier = json.loads(args.flights.read_text())
        layouts = [lay for lay in earlier["layouts"] if lay["scenario"] in scenarios]
        missing = [lay["pool"] for lay in layouts if not Path(lay["pool"]).is_dir()]
        if missing:
            print(f"error: --flights: {len(missing)} route pools are gone ({missing[0]}, ...): "
                  "run again with --workdir", file=sys.stderr)  # fmt: skip
            return 2
    else:
        units = [(sc, s) for sc in scenarios for s in seeds(sc, args.episodes, args.seed)]
        run = {"command": "eval --instructions", "scenarios": scenarios,
               "episodes": args.episodes, "seed": args.seed, "goals": args.goals,
               "planner": planner, "options": asdict(options), "validation": args.validation,
               "workdir": str(workdir)}  # fmt: skip
        try:
            layouts = fly_layouts(units, args, run, planner, options, workdir)
        except (ResumeError, EngineError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"interrupted: the layouts flown so far are in {lines_path(args.json)}; the "
                  "same command with --resume goes on from them" if args.json else
                  "interrupted (no --json: nothing kept)", file=sys.stderr)  # fmt: skip
            return 130
    flown_s = time.monotonic() - started
    results: dict[str, Any] = {"flights_s": flown_s, "instruction_set": args.instruction_set,
                               "goals": args.goals, "self_stop": args.self_stop,
                               "planner": planner, "validation": args.validation,
                               "rows": [], "summary": {}}  # fmt: skip
    for encoder in chosen_encoders:
        # The bundled 10 items (as `vlfly fly` without grounding.items): half are not in the room.
        base = Grounder(GroundingConfig(encoder=encoder_config(encoder)))
        for layout in layouts:
            grounder = base.with_pool(Path(layout["pool"]))
            flights = {f["item"]: f for f in layout["flights"]}
            target, chosen = pick_instructions(layout["items"], layout["seed"], examples)
            for kind in args.instructions:
                outcome = outcome_of(grounder.ground(chosen[kind]), target, flights)
                results["rows"].append({"scenario": layout["scenario"], "seed": layout["seed"],
                                        "encoder": encoder, "kind": kind, "target": target,
                                        "instruction": chosen[kind], **outcome})  # fmt: skip
    results["layouts"] = layouts
    print(f"{len(layouts)} layouts x {args.goals} goals flown in {flown_s:.0f} s; instructions: "
          f"{args.instruction_set}")  # fmt: skip
    print("| scenario | encoder | instructions | episodes | success | wrong goal | refused | "
          "failed flight | lost | SPL |")  # fmt: skip
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for sc in scenarios:
        for encoder in chosen_encoders:
            for kind in args.instructions:
                key = (sc, encoder, kind)
                rows = [r for r in results["rows"]
                        if (r["scenario"], r["encoder"], r["kind"]) == key]  # fmt: skip
                summary = summarise(rows)
                results["summary"][f"{sc}/{encoder}/{kind}"] = summary
                print(f"| {sc} | {encoder} | {kind} | {summary['episodes']} | "
                      f"{summary['success_pct']:.1f}% | {summary['wrong_goal_pct']:.1f}% | "
                      f"{summary['refused_pct']:.1f}% | {summary['failed_pct']:.1f}% | "
                      f"{summary['lost_pct']:.1f}% | {summary['spl']:.2f} |")  # fmt: skip
    every_flight = [f for layout in layouts for f in layout["flights"]]
    reached = sum(f["reached"] for f in every_flight)
    print(f"flights: {reached} of {len(every_flight)} routes flown to their goal "
          f"({100.0 * reached / max(1, len(every_flight)):.1f}%)")  # fmt: skip
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
