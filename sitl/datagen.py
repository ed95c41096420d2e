"""Expert demonstrations in ViNT's dataset layout, flown in the lockstep simulator.

``python -m sitl.datagen --out DIR --scenario box --scenario furniture --episodes N --seed 0``
flies ``ExpertPolicy`` (privileged pure pursuit on the layout's planned path) on TRAINING layout
seeds only and writes, per successful episode, ``<DIR>/<scenario>_<seed>/0.jpg, 1.jpg, ...`` and
``traj_data.pkl`` = ``{"position": float64 [T, 2], "yaw": float64 [T]}``, as upstream ViNT's
data-processing scripts do, so upstream tooling can read it too. Episodes that do not reach the
goal (crash or timeout) are skipped, so no bad demonstration is learnt.

Frame convention: ViNT computes labels as ``R(yaw_t)^T (p_k - p_t)`` with a counter-clockwise
yaw, and wants x forward / y left. Our world is NED with yaw clockwise from north (seen from
above), so we store ``position = [north, -east]`` and ``yaw = -yaw_ned``: a right-handed x-north,
y-west frame, in which that standard computation yields x forward, y left.

With ``--goals N`` (N > 1) each layout is the multi-goal room of `sitl.world.goals` (the
evaluation's rooms from a sentence): N goal panels of distinct items, and one demonstration to
each of them from the same start, named ``<scenario>_<seed>_g<i>``. The other panels are
obstacles on the way and distractors in view, so the planner learns that the goal image, not
"the panel ahead", says where to go. ``--switch`` adds what those demonstrations never show:
the expert flying toward another goal's panel and turning away from it to the target
(`sitl.goal_switch`), named ``<scenario>_<seed>_g<j>_from<i>``.

``<DIR>/dataset.json`` records what the pkl cannot: frame rate, metric spacing between frames
(expert speed / rate), camera, and which layout seeds were flown (for the held-out audit).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import pickle
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from sitl.engine import Engine, EngineError, add_engine_arguments
from sitl.env import NavigationEnv
from sitl.eval.baselines import EXPERTS, MAX_SPEED_M_S, ExpertPolicy, expert_class
from sitl.eval.seeds import HELD_OUT_SCENARIOS, data_seed_range, train_seeds
from sitl.goal_switch import fly_switch_episode, switch_pairs
from sitl.recovery import fly_recovery_episode
from sitl.world import SCENARIOS, CameraConfig, Layout, generate_layout

NOMINAL_CONTROL_HZ = 15.0


@dataclass(frozen=True)
class EpisodeRecord:
    """One flown episode: where it was written (None when skipped) and why."""

    scenario: str
    layout_seed: int
    reached_goal: bool
    frames: int
    path: Path | None
    goal_item: str = ""  # the target's item in a multi-goal room ("" in a one-goal layout)


def ned_to_vint(position_ned: np.ndarray, yaw_ned_rad: float) -> tuple[np.ndarray, float]:
    """World NED pose -> the ViNT dataset frame ([north, -east], counter-clockwise yaw)."""
    return np.array([position_ned[0], -position_ned[1]], dtype=float), -float(yaw_ned_rad)


def control_hz_for(rate_hz: float) -> float:
    """A control rate near 15 Hz that is an integer multiple of the recording rate, so frames
    are evenly spaced in time (a constant metric waypoint spacing)."""
    return rate_hz * max(1, round(NOMINAL_CONTROL_HZ / rate_hz))


class CommandNoise:
    """Ornstein-Uhlenbeck disturbance on the expert's yaw rate and sideways velocity.

    Pure imitation of a perfect expert only shows on-path states, so a learnt policy that
    drifts has never seen how to recover (compounding error). Disturbing the flown commands
    while the expert keeps correcting puts off-path states and their recoveries into the data
    (in the spirit of DART, Laskey et al. 2017). Zero-mean, so the labels stay unbiased.
    """

    def __init__(self, scale: float, seed: int, dt: float, tau_s: float = 0.8) -> None:
        self.scale, self.dt, self.tau_s = scale, dt, tau_s
        self.rng = np.random.default_rng([seed, 7919])
        self.state = np.zeros(2)  # (right m/s, yaw rate rad/s)
        self.sigma = np.array([0.25, 0.6])

    def __call__(self, command: np.ndarray) -> np.ndarray:
        if self.scale <= 0:
            return command
        a = self.dt / self.tau_s
        noise = self.rng.standard_normal(2) * self.sigma * np.sqrt(2 * a)
        self.state = (1 - a) * self.state + noise
        out = np.array(command, dtype=np.float32, copy=True)
        out[1] += self.scale * self.state[0]
        out[3] += self.scale * self.state[1]
        return out


def fly_episode(
    env: NavigationEnv,
    layout_seed: int,
    rate_hz: float,
    noise: float = 0.0,
    expert: type[ExpertPolicy] = ExpertPolicy,
    layout: Layout | None = None,
) -> tuple[bool, list[np.ndarray], np.ndarray, np.ndarray]:
    """Fly the expert once; frames at ``rate_hz`` (start included) and ViNT-frame poses.

    ``noise`` > 0 disturbs the flown commands (`CommandNoise`); the expert keeps correcting.
    ``expert`` is one of `EXPERTS`' classes. ``layout`` (a multi-goal room flown to one of its
    goals) replaces the one-goal layout of ``layout_seed``.
    """
    every = round(env.control_hz / rate_hz)
    policy = expert()
    disturb = CommandNoise(noise, layout_seed, 1.0 / env.control_hz)
    obs, info = reset_env(env, layout_seed, layout)
    assert env.world is not None
    policy.reset(env.world.layout)
    frames, positions, yaws = [], [], []

    def record() -> None:
        p, y = ned_to_vint(info["position_ned"], info["yaw_rad"])
        frames.append(obs["image"].copy())
        positions.append(p)
        yaws.append(y)

    record()
    step, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(disturb(policy.act(obs, info)))
        step += 1
        if info["collided"]:
            return False, frames, np.array(positions), np.array(yaws)
        if step % every == 0 or terminated:
            record()
    return bool(terminated), frames, np.array(positions), np.array(yaws)


def reset_env(env: NavigationEnv, layout_seed: int, layout: Layout | None):
    """``env`` reset to the one-goal layout of ``layout_seed``, or to ``layout`` itself."""
    if layout is None:
        return env.reset(seed=layout_seed)
    return env.reset(seed=layout_seed, options={"layout": layout})


def episode_layouts(scenario: str, layout_seed: int, goals: int) -> list[Layout | None]:
    """What one seed is flown as: its one-goal layout (``[None]``), or its multi-goal room
    flown to each goal in turn."""
    if goals <= 1:
        return [None]
    room = generate_layout(scenario, layout_seed, goals)
    return [room.with_goal(goal.item) for goal in room.goals]


def encode_trajectory(
    frames: Sequence[np.ndarray], positions: np.ndarray, yaws: np.ndarray
) -> dict[str, bytes]:
    """One demonstration's files (``0.jpg``, ..., ``traj_data.pkl``) as bytes: encoded where it
    was flown, written where the dataset is (the two differ on a cluster)."""
    files = {}
    for i, frame in enumerate(frames):
        buffer = io.BytesIO()
        Image.fromarray(frame).save(buffer, format="JPEG", quality=95)
        files[f"{i}.jpg"] = buffer.getvalue()
    data = {"position": positions.astype(np.float64), "yaw": yaws.astype(np.float64)}
    files["traj_data.pkl"] = pickle.dumps(data)
    return files


def write_trajectory(
    folder: Path, frames: Sequence[np.ndarray], positions: np.ndarray, yaws: np.ndarray
) -> None:
    write_files(folder, encode_trajectory(frames, positions, yaws))


def write_files(folder: Path, files: dict[str, bytes]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (folder / name).write_bytes(data)


@dataclass(frozen=True)
class DatagenConfig:
    """What every layout's job flies with (`generate`'s options)."""

    rate_hz: float = 4.0
    camera: CameraConfig = field(default_factory=CameraConfig)
    max_episode_s: float = 60.0
    noise: float = 0.0
    learner_checkpoint: str | os.PathLike[str] | None = None
    expert: str = "holonomic"
    goals: int = 1
    switch: bool = False

    @property
    def control_hz(self) -> float:
        return control_hz_for(self.rate_hz)


@dataclass(frozen=True)
class FlownDemo:
    """One demonstration as a job returns it: its record, files (None when skipped), why."""

    name: str
    scenario: str
    layout_seed: int
    reached_goal: bool
    frames: int
    goal_item: str
    files: dict[str, bytes] | None
    hand_over: dict[str, object] | None = None


# Kept per worker process (one Ray actor, or this process), as one generate() loop kept them:
# a world per scenario, the learner's loaded checkpoint.
_ENVS: dict[tuple[str, CameraConfig, float, float], NavigationEnv] = {}
_LEARNERS: dict[str, object] = {}


def _env_for(scenario: str, cfg: DatagenConfig) -> NavigationEnv:
    key = (scenario, cfg.camera, cfg.control_hz, cfg.max_episode_s)
    if key not in _ENVS:
        _ENVS[key] = NavigationEnv(
            scenario, cfg.camera, control_hz=cfg.control_hz, max_episode_s=cfg.max_episode_s
        )
    return _ENVS[key]


def release_worker_state() -> None:
    """Close the worlds this process keeps (a Ray actor's go with its process)."""
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()
    _LEARNERS.clear()


def _learner_for(cfg: DatagenConfig):
    from sitl.eval.vlfly_method import VlflyPolicy

    checkpoint = os.fspath(cfg.learner_checkpoint)  # type: ignore[arg-type]
    if checkpoint not in _LEARNERS:
        _LEARNERS[checkpoint] = VlflyPolicy(checkpoint=checkpoint, camera=cfg.camera)
    return _LEARNERS[checkpoint]


def record_layout(scenario: str, layout_seed: int, cfg: DatagenConfig) -> list[FlownDemo]:
    """Every demonstration of one layout seed (a job: `sitl.engine` runs it anywhere)."""
    env = _env_for(scenario, cfg)
    expert_cls = expert_class(cfg.expert)
    if cfg.switch:
        return _fly_switches(env, scenario, layout_seed, cfg.goals, cfg.rate_hz, expert_cls)
    demos = []
    for index, layout in enumerate(episode_layouts(scenario, layout_seed, cfg.goals)):
        name = f"{scenario}_{layout_seed}" + ("" if layout is None else f"_g{index}")
        why = None
        if cfg.learner_checkpoint is None:
            ok, frames, pos, yaw = fly_episode(
                env, layout_seed, cfg.rate_hz, cfg.noise, expert_cls, layout
            )
        else:
            ok, frames, pos, yaw, why = fly_recovery_episode(
                env, layout_seed, cfg.rate_hz, _learner_for(cfg), expert=expert_cls, layout=layout
            )
        files = encode_trajectory(frames, pos, yaw) if ok and len(frames) >= 2 else None
        item = "" if layout is None else layout.goal_item
        demos.append(FlownDemo(name, scenario, layout_seed, ok, len(frames), item, files, why))
    return demos


def generate(
    out: Path,
    scenarios: Sequence[str],
    episodes: int,
    seed: int = 0,
    rate_hz: float = 4.0,
    camera: CameraConfig | None = None,
    max_episode_s: float = 60.0,
    allow_held_out: bool = False,
    noise: float = 0.0,
    learner_checkpoint: str | None = None,
    expert: str = "holonomic",
    goals: int = 1,
    switch: bool = False,
    engine: Engine | None = None,
) -> list[EpisodeRecord]:
    """Fly ``episodes`` layouts per scenario (training seeds ``seed .. seed+episodes-1``).

    With ``learner_checkpoint``, each episode is a recovery demonstration instead
    (`sitl.recovery`): VLFly with that checkpoint flies until the expert takes over. With
    ``goals`` > 1 each layout is a multi-goal room, flown once to each of its goals, or with
    ``switch`` once for each (target, decoy) pair of its goals (`sitl.goal_switch`). Layouts
    are jobs on ``engine`` (`sitl.engine`; default: this process); each demonstration is
    written as its layout lands.
    """
    if rate_hz <= 0:
        raise ValueError("rate must be positive")
    if goals < 1:
        raise ValueError(f"goals must be at least 1, got {goals}")
    if switch and goals < 2:
        raise ValueError("--switch needs a room with several goals (--goals 2 or more)")
    if switch and (learner_checkpoint is not None or noise):
        raise ValueError("--switch is an expert flight: it takes neither --learner nor --noise")
    expert_class(expert)  # an unknown expert fails now
    camera = camera or CameraConfig()
    out.mkdir(parents=True, exist_ok=True)
    control_hz = control_hz_for(rate_hz)
    own_engine = engine is None
    engine = engine or Engine()
    shipped: str | os.PathLike[str] | None = None
    if learner_checkpoint is not None:
        if noise:
            raise ValueError("--noise and --learner do not combine: the learner flies undisturbed")
        from companion.errors import ModelUnavailable
        from sitl.eval.vlfly_method import load_model

        try:  # a missing or unreadable file fails now, not at the first layout
            load_model(learner_checkpoint)
        except ModelUnavailable as exc:
            raise ValueError(f"--learner: {exc}") from exc
        shipped = engine.ship(learner_checkpoint)
    cfg = DatagenConfig(rate_hz, camera, max_episode_s, noise, shipped, expert, goals, switch)
    jobs = []
    for scenario in scenarios:
        if scenario in HELD_OUT_SCENARIOS:
            if not allow_held_out:
                raise ValueError(
                    f"{scenario!r} is held out of training; pass --allow-held-out to record it "
                    "anyway (never train on it)"
                )
            seeds = data_seed_range(seed, episodes)
        else:
            seeds = train_seeds(scenario, episodes, seed)
        jobs += [(scenario, layout_seed, cfg) for layout_seed in seeds]
    flown: dict[int, list[FlownDemo]] = {}
    try:
        for index, demos in engine.run(record_layout, jobs):
            for demo in demos:
                if demo.files is not None:
                    write_files(out / demo.name, demo.files)
            flown[index] = demos
    finally:
        if engine.inline:
            release_worker_state()
        if own_engine:
            engine.close()
    demos = [d for index in range(len(jobs)) for d in flown[index]]
    records = [
        EpisodeRecord(d.scenario, d.layout_seed, d.reached_goal, d.frames,
                      None if d.files is None else out / d.name, d.goal_item)
        for d in demos
    ]  # fmt: skip
    meta = {
        "format": "vint-traj",
        "rate_hz": rate_hz,
        "control_hz": control_hz,
        "metric_waypoint_spacing_m": MAX_SPEED_M_S / rate_hz,
        "command_noise": noise,
        "goals": goals,
        "goal_switch": switch,
        "expert": expert,
        "learner_checkpoint": learner_checkpoint,
        "hand_overs": {d.name: d.hand_over for d in demos if d.hand_over is not None},
        "camera": {"width": camera.width, "height": camera.height, "fov_deg": camera.fov_deg},
        "frame": "position=[north, -east] m, yaw=-yaw_ned rad (x forward, y left labels)",
        "trajectories": [
            {"name": r.path.name, "scenario": r.scenario, "layout_seed": r.layout_seed}
            | ({"goal_item": r.goal_item} if r.goal_item else {})
            for r in records
            if r.path is not None
        ],
        "skipped": [
            {"scenario": r.scenario, "layout_seed": r.layout_seed}
            | ({"goal_item": r.goal_item} if r.goal_item else {})
            for r in records
            if not r.path
        ],
    }
    (out / "dataset.json").write_text(json.dumps(meta, indent=1))
    return records


def _fly_switches(
    env: NavigationEnv,
    scenario: str,
    layout_seed: int,
    goals: int,
    rate_hz: float,
    expert: type[ExpertPolicy],
) -> list[FlownDemo]:
    """Every goal-switch demonstration of one multi-goal room."""
    room = generate_layout(scenario, layout_seed, goals)
    demos = []
    for target, decoy in switch_pairs(room):
        name = f"{scenario}_{layout_seed}_g{target}_from{decoy}"
        episode = fly_switch_episode(env, room, target, decoy, rate_hz, expert=expert)
        hand_over: dict[str, object] = {
            "why": "switch",
            "decoy_item": room.goals[decoy].item,
            "hand_over_frame": episode.switch_frame,
            "switch_distance_m": None
            if episode.switch_frame < 0
            else round(episode.switch_distance_m, 3),
        }
        files = None
        if episode.reached and len(episode.frames) >= 2:
            poses = zip(episode.positions_ned, episode.yaws_ned, strict=True)
            converted = [ned_to_vint(p, y) for p, y in poses]
            positions = np.array([p for p, _ in converted])
            yaws = np.array([y for _, y in converted])
            files = encode_trajectory(episode.frames, positions, yaws)
        item = room.goals[target].item
        frames = len(episode.frames)
        demos.append(
            FlownDemo(name, scenario, layout_seed, episode.reached, frames, item, files, hand_over)
        )
    return demos


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.datagen", description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scenario", action="append", choices=SCENARIOS, required=True)
    ap.add_argument("--episodes", type=int, required=True, help="layouts per scenario")
    ap.add_argument("--seed", type=int, default=0, help="first training layout seed")
    ap.add_argument("--rate", type=float, default=4.0, help="recorded frames per second")
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=120)
    ap.add_argument("--max-seconds", type=float, default=60.0, help="episode time limit")
    ap.add_argument("--allow-held-out", action="store_true")
    ap.add_argument(
        "--noise", type=float, default=0.0, help="command disturbance scale (0: clean expert)"
    )
    ap.add_argument(
        "--learner",
        metavar="CHECKPOINT",
        help="recovery demonstrations: VLFly with this planner checkpoint flies until the "
        "expert takes over (HG-DAgger, sitl/recovery.py); only the expert's part is labelled",
    )
    ap.add_argument(
        "--expert",
        choices=sorted(EXPERTS),
        default="holonomic",
        help="holonomic: pure pursuit that also flies sideways (all data so far); unicycle: "
        "forward speed and yaw rate only, as the VLFly controller flies",
    )
    ap.add_argument(
        "--goals",
        type=int,
        default=1,
        help="goal panels per room (sitl.world.goals); with more than 1, each room is flown "
        "once to each goal, the other panels obstacles and distractors",
    )
    ap.add_argument(
        "--switch",
        action="store_true",
        help="goal-switch demonstrations (with --goals N > 1): the expert flies toward another "
        "goal's panel, then turns away to the target; only the part after the switch is "
        "labelled (sitl/goal_switch.py)",
    )
    add_engine_arguments(ap)
    args = ap.parse_args(argv)
    if args.workers < 1:
        ap.error("--workers must be at least 1")
    try:
        with Engine(args.workers, args.address) as engine:
            records = generate(
                args.out,
                args.scenario,
                args.episodes,
                args.seed,
                args.rate,
                CameraConfig(width=args.width, height=args.height),
                args.max_seconds,
                args.allow_held_out,
                args.noise,
                args.learner,
                args.expert,
                args.goals,
                args.switch,
                engine,
            )
    except (ValueError, EngineError) as exc:
        print(f"datagen: {exc}", file=sys.stderr)
        return 2
    kept = sum(r.path is not None for r in records)
    frames = sum(r.frames for r in records if r.path is not None)
    print(f"wrote {kept}/{len(records)} trajectories ({frames} frames) to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
