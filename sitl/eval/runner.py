"""Lockstep evaluation episodes, their aggregation, a paper-style table and trajectory plots.

Episode rules: an episode ends on success (within the success radius, the env's own
termination), on the first collision (a crash: the paper counts it as a failure, so the
episode stops there by default; ``end_on_collision=False`` keeps flying and only counts
collision events), at the time limit (a timeout), or when the policy itself declares it has
arrived (``policy.done``: a camera-only navigator that believes it is at the goal stops there
and is judged on where it stopped, instead of hovering until the time limit). Every method
flies the same layouts from the same start (``seeds.eval_seeds``).

``stop_at_goal=False`` (``vlfly eval --self-stop``) removes the first rule: entering the success
radius no longer ends the episode, so a method must stop itself (``policy.done``) inside it,
as a real vehicle with no position fix must; success is still judged on the final position.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sitl.engine import Engine
from sitl.env import NavigationEnv
from sitl.eval.baselines import (
    ExpertPolicy,
    HybridApfPolicy,
    PlainApfPolicy,
    Policy,
    StraightLinePolicy,
    UnicycleExpertPolicy,
)
from sitl.eval.metrics import SUCCESS_RADIUS_M, EpisodeMetrics, aggregate, episode_metrics
from sitl.eval.seeds import eval_seeds
from sitl.world import DEFAULT_CAMERA, Layout, generate_layout


@dataclass(frozen=True)
class MethodSpec:
    """A method under evaluation. ``factory`` must be a picklable top-level callable (a class
    or module-level function): worker processes are spawned and rebuild the policy from it."""

    factory: Callable[[], Policy]
    needs_camera: bool = False


#: Method registry: the privileged baselines here, the VLFly pipeline (`vlfly`, `vlfly_goal`)
#: registered by `sitl.eval.vlfly_method` at the end of this module.
METHODS: dict[str, MethodSpec] = {
    "expert": MethodSpec(ExpertPolicy),
    "expert_unicycle": MethodSpec(UnicycleExpertPolicy),
    "straight": MethodSpec(StraightLinePolicy),
    "apf": MethodSpec(HybridApfPolicy),
    "apf_plain": MethodSpec(PlainApfPolicy),
}


@dataclass(frozen=True)
class EpisodeResult:
    """One flown episode. ``trajectory_ned`` has one row per control step, start included."""

    method: str
    scenario: str
    layout_seed: int
    trajectory_ned: np.ndarray
    goal_ne: tuple[float, float]
    final_distance_m: float
    collisions: int
    crashed: bool
    timeout: bool
    sim_time_s: float
    shortest_path_m: float
    stopped: bool = False  # the policy declared arrival (outside the success radius)

    def to_json(self) -> dict[str, Any]:
        """Every field, the trajectory as lists of floats (exact: JSON floats round-trip)."""
        row = {f.name: getattr(self, f.name) for f in fields(self)}
        row["trajectory_ned"] = self.trajectory_ned.tolist()
        row["goal_ne"] = list(self.goal_ne)
        return row

    @classmethod
    def from_json(cls, row: dict[str, Any]) -> EpisodeResult:
        values = dict(row)
        values["trajectory_ned"] = np.array(row["trajectory_ned"], dtype=float)
        values["goal_ne"] = (float(row["goal_ne"][0]), float(row["goal_ne"][1]))
        return cls(**values)

    def metrics(self) -> EpisodeMetrics:
        return episode_metrics(
            self.trajectory_ned,
            self.goal_ne,
            self.shortest_path_m,
            collisions=self.collisions,
            crashed=self.crashed,
            timeout=self.timeout,
        )


class _BlindNavigationEnv(NavigationEnv):
    """``NavigationEnv`` without a camera: no GL context, no rendering, empty observations.

    ``NavigationEnv`` always renders (its observation space needs a camera size), so for the
    privileged baselines this subclass builds the world with ``camera=None`` (World supports
    it) and returns ``{}`` as the observation; evaluation then runs as fast as the physics.
    """

    def __init__(self, scenario: str, **kwargs: Any) -> None:
        super().__init__(scenario, camera=DEFAULT_CAMERA, **kwargs)
        self.camera = None  # type: ignore[assignment]  (World accepts None)
        self.observation_space = spaces.Dict({})

    def _obs(self) -> dict[str, np.ndarray]:
        return {}


@dataclass(frozen=True)
class EpisodeOptions:
    """How an episode is flown and ended (the module docstring's rules), shared by
    ``run_episode``, ``run_episodes`` and ``run_eval``."""

    max_episode_s: float = 60.0
    end_on_collision: bool = True
    stop_at_goal: bool = True
    # "tello": every command goes through the Tello backend's stick mapping (whole rc units,
    # the dead band) and the emulated Tello's stick response before it reaches the body.
    vehicle: str = "mavlink"


def tello_action(action: np.ndarray) -> np.ndarray:
    """A body-velocity command as a Tello flies it: companion calibration -> `rc` -> stick
    response of the emulated drone (`sitl.tello`), the chain `vlfly sim --vehicle tello` has."""
    from companion.types import VelocityCommand
    from companion.vehicle.tello_sticks import StickCalibration
    from sitl.tello.drone import StickResponse, stick_velocity

    forward, right, down, yaw_rate = (float(v) for v in action)
    sticks = StickCalibration().to_rc(VelocityCommand(forward, right, down, yaw_rate, 0.0))
    return np.array(stick_velocity(sticks, StickResponse()))


def _label(method: str | MethodSpec, name: str | None = None) -> str:
    """The method's name in results: ``name``, else the registry name, else "custom"."""
    return name or (method if isinstance(method, str) else "custom")


def resolve_method(method: str | MethodSpec) -> MethodSpec:
    if isinstance(method, MethodSpec):
        return method
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    return METHODS[method]


def run_episode(
    method: str | MethodSpec,
    scenario: str,
    layout_seed: int,
    options: EpisodeOptions = EpisodeOptions(),
    method_name: str | None = None,
    layout: Layout | None = None,
) -> EpisodeResult:
    """Fly one episode in lockstep and return its trajectory and outcome; ``layout`` flies that
    layout (a multi-goal one, to one of its goals) instead of building it from the seed."""
    spec = resolve_method(method)
    name = _label(method, method_name)
    # The env terminates within its radius; 0 never triggers (distance is never exactly 0 m).
    radius = SUCCESS_RADIUS_M if options.stop_at_goal else 0.0
    kwargs = {"max_episode_s": options.max_episode_s, "success_radius_m": radius}
    env = (
        NavigationEnv(scenario, **kwargs)
        if spec.needs_camera
        else _BlindNavigationEnv(scenario, **kwargs)
    )
    try:
        reset_options = None if layout is None else {"layout": layout}
        obs, info = env.reset(seed=layout_seed, options=reset_options)
        assert env.world is not None
        layout = env.world.layout
        policy = spec.factory()
        policy.reset(layout)
        traj = [info["position_ned"].copy()]
        crashed = timeout = stopped = False
        while True:
            action = policy.act(obs, info)
            if options.vehicle == "tello":
                action = tello_action(action)
            obs, _, terminated, truncated, info = env.step(action)
            traj.append(info["position_ned"].copy())
            if terminated:
                break
            if info["collided"] and options.end_on_collision:
                crashed = True
                break
            if truncated:
                timeout = True
                break
            if getattr(policy, "done", False):
                stopped = True
                break
        return EpisodeResult(
            method=name,
            scenario=scenario,
            layout_seed=int(layout_seed),
            trajectory_ned=np.array(traj),
            goal_ne=(float(layout.goal_north_m), float(layout.goal_east_m)),
            final_distance_m=float(info["distance_to_goal_m"]),
            collisions=int(info["collisions"]),
            crashed=crashed,
            timeout=timeout,
            sim_time_s=float(info["sim_time_s"]),
            shortest_path_m=float(layout.shortest_path_m),
            stopped=stopped,
        )
    finally:
        env.close()


def run_episodes(
    method: str | MethodSpec,
    scenario: str,
    episodes: int,
    seed: int = 0,
    workers: int = 1,
    options: EpisodeOptions = EpisodeOptions(),
    name: str | None = None,
    *,
    engine: Engine | None = None,
    done: Mapping[int, EpisodeResult] | None = None,
    on_result: Callable[[EpisodeResult], None] | None = None,
) -> list[EpisodeResult]:
    """Episodes on ``eval_seeds(scenario, episodes, seed)``, in seed order.

    They run on ``engine`` (`sitl.engine`: here, a local Ray or a cluster), else on one made for
    this call with ``workers``. ``done`` (layout seed -> result, from a resumed run) is not
    flown again; ``on_result`` sees each new episode as it finishes. ``name`` labels a
    `MethodSpec` (default "custom")."""
    spec = resolve_method(method)
    name = _label(method, name)
    seeds = eval_seeds(scenario, episodes, seed)
    results: dict[int, EpisodeResult] = {s: done[s] for s in seeds if done and s in done}
    jobs = [(spec, scenario, s, options, name) for s in seeds if s not in results]
    own_engine = engine is None
    engine = engine or Engine(workers)
    try:
        for _, result in engine.run(run_episode, jobs):
            results[result.layout_seed] = result
            if on_result is not None:
                on_result(result)
    finally:
        if own_engine:
            engine.close()
    return [results[s] for s in seeds]


def _decimated_ne(trajectory_ned: np.ndarray) -> list[list[float]]:
    """The horizontal trajectory at 5 Hz (every third 15 Hz step), the last point kept."""
    traj = trajectory_ned[::3, :2]
    if len(trajectory_ned) % 3 != 1:
        traj = np.vstack([traj, trajectory_ned[-1:, :2]])
    return np.round(traj, 3).tolist()


def summarize(
    results: list[EpisodeResult], method: str, scenario: str, keep_trajectories: int = 0
) -> dict[str, Any]:
    """The JSON-able summary: paper metrics, collisions, timeouts and per-episode rows.

    A row carries its trajectory (5 Hz) for the first ``keep_trajectories`` episodes (the
    comparison plots) and for every failed one, so where a method crashes, stalls or stops
    short can be read from the JSON without flying the episode again."""
    metrics = [r.metrics() for r in results]
    rows = []
    for i, (r, m) in enumerate(zip(results, metrics, strict=True)):
        row: dict[str, Any] = {"layout_seed": r.layout_seed, **asdict(m)}
        row["sim_time_s"] = r.sim_time_s
        row["stopped"] = r.stopped
        if i < keep_trajectories or not m.success:
            row["trajectory_ne"] = _decimated_ne(r.trajectory_ned)
        rows.append(row)
    stops = sum(r.stopped for r in results)
    return {
        "scenario": scenario,
        "method": method,
        **aggregate(metrics),
        "stops": stops,
        "per_episode": rows,
    }


def run_eval(
    method: str | MethodSpec,
    scenario: str,
    episodes: int,
    seed: int = 0,
    workers: int = 1,
    options: EpisodeOptions = EpisodeOptions(),
    keep_trajectories: int = 0,
    name: str | None = None,
    *,
    engine: Engine | None = None,
    done: Mapping[int, EpisodeResult] | None = None,
    on_result: Callable[[EpisodeResult], None] | None = None,
) -> dict[str, Any]:
    """Run and summarize: ``{"scenario", "method", "episodes", "NE", "OS", "SR", "SPL",
    "collisions", "episodes_with_collision", "crashes", "timeouts", "per_episode"}``;
    ``engine``, ``done`` and ``on_result`` as in `run_episodes`."""
    name = _label(method, name)
    results = run_episodes(
        method, scenario, episodes, seed, workers, options, name,
        engine=engine, done=done, on_result=on_result,
    )  # fmt: skip
    summary = summarize(results, name, scenario, keep_trajectories)
    summary["stop_at_goal"] = options.stop_at_goal
    summary["vehicle"] = options.vehicle
    return summary


def format_table(summaries: list[dict[str, Any]]) -> str:
    """Markdown table, paper style (OS/SR in percent), one row per (method, scenario)."""
    lines = [
        "| method | scenario | episodes | NE (m) | OS (%) | SR (%) | SPL | collisions | timeouts |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in summaries:
        lines.append(
            f"| {s['method']} | {s['scenario']} | {s['episodes']} | {s['NE']:.2f} | "
            f"{s['OS']:.1f} | {s['SR']:.1f} | {s['SPL']:.2f} | {s['collisions']} | "
            f"{s['timeouts']} |"
        )
    return "\n".join(lines)


def plot_trajectories(
    layout: Layout, trajectories: dict[str, np.ndarray], path: str | Path, title: str = ""
) -> Path:
    """Top-down plot of one layout: room, obstacle footprints, goal panel, planned path,
    start/goal with the success circle, and one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle

    fig, ax = plt.subplots(figsize=(6, 6))
    hn, he = layout.room_half_north_m, layout.room_half_east_m
    # plot east on x and north on y, so the picture looks like a map
    ax.add_patch(Rectangle((-he, -hn), 2 * he, 2 * hn, fill=False, lw=2, ec="k"))
    for ob in layout.obstacles:
        fp = ob.footprint_ned()[:, ::-1]
        ax.add_patch(Polygon(fp, closed=True, fc="0.6", ec="0.3"))
    ax.add_patch(Polygon(layout.goal_panel.footprint_ned()[:, ::-1], fc="gold", ec="k"))
    ref = np.array(layout.reference_path_ned)
    if len(ref):
        ax.plot(ref[:, 1], ref[:, 0], "k:", lw=1, label="planned path")
    for name, traj in trajectories.items():
        t = np.asarray(traj)
        ax.plot(t[:, 1], t[:, 0], lw=1.5, label=name)
    ax.plot(layout.start_east_m, layout.start_north_m, "go", ms=8, label="start")
    ax.plot(layout.goal_east_m, layout.goal_north_m, "r*", ms=12, label="goal")
    goal_xy = (layout.goal_east_m, layout.goal_north_m)
    ax.add_patch(Circle(goal_xy, SUCCESS_RADIUS_M, fill=False, ec="r", ls="--"))
    ax.set_xlim(-he - 0.3, he + 0.3)
    ax.set_ylim(-hn - 0.3, hn + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title or f"{layout.scenario} seed {layout.seed}")
    ax.legend(loc="upper right", fontsize=7)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out


def plot_comparison(
    summaries: list[dict[str, Any]], scenario: str, folder: str | Path, max_plots: int = 4
) -> list[Path]:
    """One plot per layout for the first ``max_plots`` episodes, every method on it."""
    by_seed: dict[int, dict[str, np.ndarray]] = {}
    for s in summaries:
        if s["scenario"] != scenario:
            continue
        for row in s["per_episode"][:max_plots]:
            if "trajectory_ne" in row:
                by_seed.setdefault(row["layout_seed"], {})[s["method"]] = np.array(
                    row["trajectory_ne"]
                )
    paths = []
    for seed in sorted(by_seed)[:max_plots]:
        out = Path(folder) / f"{scenario}_{seed}.png"
        paths.append(plot_trajectories(generate_layout(scenario, seed), by_seed[seed], out))
    return paths


def failure_reason(row: dict[str, Any]) -> str:
    """How a failed episode ended, in a word: crash, timeout, stopped (short) or outside (the
    episode ended with the vehicle outside the success radius for another reason)."""
    if row["crashed"]:
        return "crash"
    if row["timeout"]:
        return "timeout"
    return "stopped" if row.get("stopped") else "outside"


def plot_failures(summary: dict[str, Any], folder: str | Path, max_plots: int = 8) -> list[Path]:
    """One plot per failed episode (the first ``max_plots``): where the method went wrong."""
    paths = []
    failed = [r for r in summary["per_episode"] if not r["success"] and "trajectory_ne" in r]
    for row in failed[:max_plots]:
        scenario, method, seed = summary["scenario"], summary["method"], row["layout_seed"]
        why = failure_reason(row)
        title = f"{scenario} seed {seed}: {method}, {why} at {row['sim_time_s']:.1f} s"
        out = Path(folder) / f"{scenario}_{seed}_{method}_{why}.png"
        layout = generate_layout(scenario, seed)
        paths.append(plot_trajectories(layout, {method: row["trajectory_ne"]}, out, title))
    return paths


def _register_vlfly() -> None:
    # Registered here so spawned eval workers know the methods too; vlfly_method imports its
    # heavy parts (torch, the companion's navigator) only when a policy is built.
    from sitl.eval import vlfly_method

    vlfly_method.register()


_register_vlfly()
