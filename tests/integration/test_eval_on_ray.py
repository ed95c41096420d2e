"""`vlfly eval` on Ray, as a user runs it: the same flights as one process, layout by layout; a
run cut short by Ctrl-C and resumed gives the uninterrupted table; a two-node Ray cluster on
loopback (two `ray start` processes) runs an evaluation across both nodes."""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from sitl.engine import LOCAL_ONLY_ENV

REPO = Path(__file__).resolve().parents[2]
RAY = Path(sys.executable).with_name("ray")
LOOPBACK = "127.0.0.2"

pytestmark = pytest.mark.xdist_group("ray")


def eval_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "sitl.eval", "--scenario", "box", *args]


def run_eval(
    *args: str, timeout_s: float = 600, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(eval_argv(*args), cwd=REPO, capture_output=True, text=True,
                          timeout=timeout_s, stdin=subprocess.DEVNULL, env=env)  # fmt: skip
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    return done


def per_layout(path: Path) -> list[dict]:
    """The per-episode rows, less what may differ between runs of the same flights."""
    summary = json.loads(path.read_text())
    return [
        {k: v for k, v in row.items() if k != "trajectory_ne"} for row in summary["per_episode"]
    ]


def trajectories(path: Path) -> dict[int, list]:
    lines = [json.loads(line) for line in path.read_text().splitlines()[1:]]
    return {line["key"][2]: line["value"]["trajectory_ned"] for line in lines}


def test_ray_flies_every_layout_as_one_process_does(tmp_path):
    """VLFly by camera (real checkpoint, real rendering) on 2 layouts: identical outcomes and
    identical trajectories, float for float, in one process and on a local Ray of 2."""
    args = ("--method", "vlfly", "--episodes", "2")
    run_eval(*args, "--json", str(tmp_path / "one.json"))
    run_eval(*args, "--workers", "2", "--json", str(tmp_path / "ray.json"))
    assert per_layout(tmp_path / "one.json") == per_layout(tmp_path / "ray.json")
    assert trajectories(tmp_path / "one.jsonl") == trajectories(tmp_path / "ray.jsonl")
    engine = json.loads((tmp_path / "ray.json").read_text())["engine"]
    assert engine["backend"] == "ray-local" and engine["workers"] == 2


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_a_run_cut_short_by_ctrl_c_and_resumed_gives_the_uninterrupted_table(tmp_path):
    args = ("--method", "expert", "--method", "straight", "--episodes", "40")
    whole = run_eval(*args, "--json", str(tmp_path / "whole.json"))
    cut = tmp_path / "cut.json"
    # As from a terminal: SIGINT at its default (an xdist worker ignores it, and a child
    # would inherit that and never see the Ctrl-C).
    proc = subprocess.Popen(eval_argv(*args, "--workers", "2", "--json", str(cut)), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)  # fmt: skip
    lines = cut.with_suffix(".jsonl")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if lines.exists() and len(lines.read_text().splitlines()) > 15:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be cut short"
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-3000:]
    assert "--resume" in err
    partial = json.loads(cut.read_text())
    assert partial["partial"] is True
    kept = len(lines.read_text().splitlines()) - 1
    assert 15 <= kept < 80
    assert sum(s["episodes"] for s in partial["summaries"]) == kept
    refused = subprocess.run(eval_argv(*args, "--json", str(cut)), cwd=REPO, text=True,
                             capture_output=True, timeout=60)  # fmt: skip
    assert refused.returncode == 2 and "--resume" in refused.stderr  # nothing overwritten
    resumed = run_eval(*args, "--workers", "2", "--json", str(cut), "--resume")
    from_resume = re.findall(r"\((\d+) from --resume\)", resumed.stderr)
    assert sum(int(n) for n in from_resume) == kept, resumed.stderr[-2000:]
    table = lambda out: [line for line in out.splitlines() if line.startswith("|")]  # noqa: E731
    assert table(resumed.stdout) == table(whole.stdout)
    for a, b in zip(json.loads(cut.read_text()), json.loads((tmp_path / "whole.json").read_text()),
                    strict=True):  # fmt: skip
        assert a["per_episode"] == b["per_episode"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cluster_env() -> dict[str, str]:
    """Token authentication, as Ray clusters run by default: a fresh token for this cluster,
    given to its nodes and to every driver that joins it."""
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "token",
           "RAY_AUTH_TOKEN": secrets.token_hex(32)}  # fmt: skip
    env.pop("RAY_ADDRESS", None)
    env.pop(LOCAL_ONLY_ENV, None)  # a worker node refuses to start under it
    return env


@contextlib.contextmanager
def ray_node(*args: str, env: dict[str, str]) -> Iterator[subprocess.Popen]:
    """One `ray start --block` node as a child process group, stopped afterwards."""
    argv = [str(RAY), "start", "--block", "--num-cpus", "1", "--node-ip-address", LOOPBACK,
            "--disable-usage-stats", *args]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=REPO, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        yield proc
    finally:
        for sig, wait_s in ((signal.SIGTERM, 20), (signal.SIGKILL, 10)):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)
            try:
                proc.wait(wait_s)
                break
            except subprocess.TimeoutExpired:
                continue


def _wait_for_nodes(address: str, count: int, env: dict[str, str], timeout_s: float = 90) -> None:
    probe = ("import ray, sys; ray.init(address=sys.argv[1], log_to_driver=False, "
             "_node_ip_address=sys.argv[1].split(':')[0]); "
             "print(sum(n['Alive'] for n in ray.nodes()))")  # fmt: skip
    deadline = time.monotonic() + timeout_s
    seen = ""
    while time.monotonic() < deadline:
        done = subprocess.run([sys.executable, "-c", probe, address], capture_output=True,
                              text=True, timeout=60, env=env)  # fmt: skip
        seen = done.stdout.strip() or done.stderr[-300:]
        if done.returncode == 0 and seen == str(count):
            return
        time.sleep(1.0)
    raise AssertionError(f"the cluster never had {count} nodes: {seen}")


def test_a_two_node_loopback_cluster_runs_an_evaluation_across_both(tmp_path):
    """Both nodes on 127.0.0.2: Ray rewrites 127.0.0.1 and localhost to the machine's network
    address, and this test talks to nothing beyond loopback."""
    port = _free_port()
    address = f"{LOOPBACK}:{port}"
    # A temp folder of its own (short: Ray's socket paths must fit 107 characters), so the
    # cluster file `ray start` leaves is not where a later local `ray.init` looks.
    temp_dir = tempfile.mkdtemp(prefix="vr-", dir="/tmp")
    head = ("--head", "--port", str(port), "--include-dashboard", "false", "--temp-dir", temp_dir)
    env = cluster_env()
    try:
        with ray_node(*head, env=env), ray_node("--address", address, env=env):
            _wait_for_nodes(address, 2, env)
            done = run_eval("--method", "expert", "--episodes", "8", "--address", address,
                            "--json", str(tmp_path / "cluster.json"), env=env)  # fmt: skip
    finally:
        shutil.rmtree(temp_dir, ignore_errors=True)
    run_eval("--method", "expert", "--episodes", "8", "--json", str(tmp_path / "one.json"))
    engine = json.loads((tmp_path / "cluster.json").read_text())["engine"]
    assert engine == {"backend": "ray-cluster", "workers": 2, "address": address, "nodes": 2,
                      "jobs": 8}, done.stderr[-2000:]  # fmt: skip
    assert per_layout(tmp_path / "cluster.json") == per_layout(tmp_path / "one.json")


def test_ray_records_the_same_training_data_as_one_process(tmp_path):
    """`vlfly train data` on a local Ray of 2: the same trajectories, byte for byte."""
    for name, extra in (("one", ()), ("ray", ("--workers", "2"))):
        argv = [sys.executable, "-m", "sitl.datagen", "--out", str(tmp_path / name),
                "--scenario", "box", "--episodes", "3", "--goals", "2", *extra]  # fmt: skip
        done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
    one, ray = tmp_path / "one", tmp_path / "ray"
    files = sorted(p.relative_to(one) for p in one.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(ray) for p in ray.rglob("*") if p.is_file())
    assert len([f for f in files if f.name == "traj_data.pkl"]) >= 4
    for f in files:
        assert (one / f).read_bytes() == (ray / f).read_bytes(), f
