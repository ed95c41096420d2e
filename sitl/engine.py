"""Where lockstep jobs run: in this process, on a local Ray, or on a Ray cluster.

Evaluation episodes, instruction rooms and data-generation layouts are independent, picklable
jobs (a top-level function and its arguments). `Engine.run` yields each result as it finishes,
with the job's index, so callers can stream results to disk and stop cleanly mid-run:

- ``workers=1`` and no address: in this process, in order (debugging, the identity reference);
- ``workers=N``: a local Ray started for the run (``ray.init(num_cpus=N)``, embedded: nothing to
  install or start beyond the package), N actors;
- ``address`` (``--address`` or ``RAY_ADDRESS``): an existing cluster joined for the run; the
  project travels to every node in Ray's runtime environment (``working_dir``), and files the
  jobs need from this machine (a checkpoint) travel through the object store (`Engine.ship`).

Each actor is one long-lived worker process, so what a job loads once per process (the planner
checkpoint in `sitl.eval.vlfly_method`, a MuJoCo world kept by the data generator) is loaded
once per actor, not once per job. Ray is imported only when an engine needs it.
"""

from __future__ import annotations

import argparse
import hashlib
import ipaddress
import os
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
#: Left out of the project shipped to a cluster: history, environments, run outputs, caches.
SHIPPED_EXCLUDES = [
    ".git", ".venv", "out", "runs", "**/__pycache__", "*.mcap", ".ruff_cache", ".mypy_cache",
    ".pytest_cache", "*.egg-info",
]  # fmt: skip


LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


class EngineError(RuntimeError):
    """Ray is missing, or the cluster could not be joined."""


def add_engine_arguments(ap: argparse.ArgumentParser) -> None:
    """``--workers`` and ``--address``, the same for every command that runs jobs."""
    ap.add_argument("--workers", type=int, default=1,
                    help="parallel workers: above 1, a local Ray with that many")  # fmt: skip
    ap.add_argument("--address", default=None,
                    help="join this Ray cluster (host:port of its head; default "
                    "$RAY_ADDRESS) and run there, on --workers actors (default: one a "
                    "CPU)")  # fmt: skip


@dataclass
class EngineStats:
    """What ran where: reported beside a run's results."""

    backend: str
    workers: int
    address: str | None = None
    nodes: set[str] = field(default_factory=set)
    jobs: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "workers": self.workers,
            "address": self.address,
            "nodes": len(self.nodes),
            "jobs": self.jobs,
        }


#: sha256 -> the local path of a shipped file, per process (each job gets a fresh copy of the
#: `ShippedFile`: this keeps it from hashing or fetching the file again for every episode).
_RESOLVED: dict[str, str] = {}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class ShippedFile(os.PathLike):
    """A file of this machine made available on every node: a path-like object.

    Where the original path holds the same bytes (this machine, a shared disk) it is that path;
    elsewhere the bytes are fetched from Ray's object store once per node and written under the
    temp folder, named by their sha256, so `torch.load(shipped)` or `Path(shipped)` just work.
    """

    def __init__(self, path: Path, ref: Any, sha256: str, size: int) -> None:
        self.original = str(path)
        self.ref = ref
        self.sha256 = sha256
        self.size = size

    def __fspath__(self) -> str:
        if self.sha256 in _RESOLVED:
            return _RESOLVED[self.sha256]
        original = Path(self.original)
        if (
            original.is_file()
            and original.stat().st_size == self.size
            and _sha256(original) == self.sha256
        ):
            _RESOLVED[self.sha256] = self.original
            return self.original
        local = Path(tempfile.gettempdir()) / "vlfly-shipped" / self.sha256 / original.name
        if not local.is_file():
            import ray

            local.parent.mkdir(parents=True, exist_ok=True)
            partial = local.with_suffix(local.suffix + f".{os.getpid()}.part")
            partial.write_bytes(ray.get(self.ref))
            partial.replace(local)  # atomic: two actors of one node may race here
        _RESOLVED[self.sha256] = str(local)
        return str(local)

    def __str__(self) -> str:
        return self.__fspath__()

    def __repr__(self) -> str:
        return f"ShippedFile({self.original!r}, sha256={self.sha256[:12]})"


def _loopback_node(address: str) -> dict[str, str]:
    """A cluster on loopback (a test's, or one machine's): this driver's node is there too.

    Ray would otherwise take this machine's network address for the driver and not find the
    raylet it should attach to.
    """
    host = address.rsplit(":", 1)[0].strip("[]")
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    return {"_node_ip_address": host} if loopback else {}


class _Runner:
    """One Ray actor: a worker process that runs jobs one at a time (made remote lazily)."""

    def run(self, index: int, fn: Callable[..., Any], job: tuple) -> tuple[int, str, Any]:
        import ray

        return index, ray.get_runtime_context().get_node_id(), fn(*job)


@dataclass
class Engine:
    """Runs jobs here (``workers`` 1, no ``address``) or on Ray; see the module docstring."""

    workers: int = 1
    address: str | None = None
    stats: EngineStats = field(init=False)

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers must be at least 1, got {self.workers}")
        self.address = self.address or os.environ.get("RAY_ADDRESS") or None
        backend = "inline" if self.inline else ("ray-cluster" if self.address else "ray-local")
        self.stats = EngineStats(backend, self.workers, self.address)
        self._started_ray = False
        self._actors: list[Any] = []

    @property
    def inline(self) -> bool:
        return self.workers <= 1 and self.address is None

    @property
    def remote_nodes(self) -> bool:
        """Whether jobs may run on another machine (then outputs must travel back as data)."""
        return self.address is not None

    def ship(self, path: str | Path) -> str | ShippedFile:
        """``path`` as the jobs should receive it: itself unless they may run elsewhere."""
        if not self.remote_nodes:
            return str(path)
        import ray

        self._ensure_ray()
        data = Path(path).read_bytes()
        sha = hashlib.sha256(data).hexdigest()
        return ShippedFile(Path(path).resolve(), ray.put(data), sha, len(data))

    def run(self, fn: Callable[..., Any], jobs: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        """``(index, fn(*jobs[index]))`` for every job, each as soon as it is done.

        In order when inline, in completion order on Ray. Closing the iterator early (an
        exception, Ctrl-C, ``break``) cancels what has not finished and stops the actors.
        """
        self.stats.jobs = len(jobs)
        if self.inline:
            self.stats.nodes.add("local")
            for index, job in enumerate(jobs):
                yield index, fn(*job)
            return
        if not jobs:
            return
        import ray
        from ray.util import ActorPool

        pool = ActorPool(self._ensure_actors(len(jobs)))
        finished = False
        try:
            for index, job in enumerate(jobs):
                pool.submit(lambda actor, v: actor.run.remote(*v), (index, fn, job))
            while pool.has_next():
                try:
                    index, node, result = pool.get_next_unordered()
                except ray.exceptions.RayTaskError as exc:
                    raise exc.as_instanceof_cause() from None
                self.stats.nodes.add(node)
                yield index, result
            finished = True
        finally:
            if not finished:  # jobs still running on them: stop them, start afresh next run
                self._kill_actors()

    def close(self) -> None:
        """Stop the actors, and the Ray this engine started (a joined cluster keeps running)."""
        self._kill_actors()
        if self._started_ray:
            import ray

            ray.shutdown()
            self._started_ray = False

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _ensure_actors(self, jobs: int) -> list[Any]:
        """The actors, started on first use and kept for the engine's later runs."""
        import ray

        self._ensure_ray()
        wanted = min(self._actor_count(), jobs)
        if len(self._actors) < wanted:
            runner = ray.remote(num_cpus=1)(_Runner)
            self._actors += [runner.remote() for _ in range(wanted - len(self._actors))]
        self.stats.workers = max(self.stats.workers, wanted)
        return self._actors[:wanted]

    def _kill_actors(self) -> None:
        if self._actors:
            import ray

            for actor in self._actors:
                ray.kill(actor)
            self._actors = []

    def _actor_count(self) -> int:
        if self.address is None or self.workers > 1:
            return self.workers
        import ray

        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def _ensure_ray(self) -> None:
        # A one-machine Ray on loopback, as Ray runs on macOS and Windows (read once, when Ray
        # is first imported); on Linux it would address its own processes at the machine's
        # network address. Set only while this engine starts Ray: its processes inherit it,
        # later `ray start` nodes that this process launches must not.
        loopback = self.address is None and "ray" not in sys.modules
        loopback = loopback and LOCAL_ONLY_ENV not in os.environ
        if loopback:
            os.environ[LOCAL_ONLY_ENV] = "0"
        try:
            self._start_ray()
        finally:
            if loopback:
                os.environ.pop(LOCAL_ONLY_ENV, None)

    def _start_ray(self) -> None:
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - ray is in requirements.txt
            raise EngineError(
                "--workers above 1 and --address run on Ray: pip install 'vlfly-companion[ray]'"
            ) from exc
        if ray.is_initialized():
            return
        # One thread per worker: N workers on N cores, not N x N threads fighting for them.
        env_vars = {"OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
        try:
            if self.address is None:
                # "local": a new instance, never a cluster some earlier `ray start` left behind
                # in /tmp/ray (ray.init() would try to join that one).
                ray.init(
                    address="local",
                    num_cpus=self.workers,
                    include_dashboard=False,
                    log_to_driver=False,
                    runtime_env={"env_vars": env_vars},
                )
            else:
                runtime_env = {
                    "working_dir": str(REPO),
                    "excludes": SHIPPED_EXCLUDES,
                    "env_vars": env_vars,
                }
                ray.init(
                    address=self.address,
                    log_to_driver=False,
                    runtime_env=runtime_env,
                    **_loopback_node(self.address),
                )
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = self.address or "local"
            raise EngineError(f"could not start or join Ray ({where}): {exc}") from exc
        self._started_ray = True
