"""The job engine (`sitl.engine`): in this process, and on a real local Ray (started here).

The identity of Ray's flights with one process's, the resumed run and the two-node cluster are
in `tests/integration/test_eval_on_ray.py`.
"""

from __future__ import annotations

import hashlib
import os

import pytest

from sitl.engine import Engine, ShippedFile

pytestmark = pytest.mark.xdist_group("ray")


def square(x: int) -> int:
    return x * x


def pid_and_square(x: int) -> tuple[int, int]:
    return os.getpid(), x * x


def fails_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("three is not allowed")
    return x


def read_text(path: os.PathLike[str]) -> str:
    with open(path) as f:  # os.fspath(path) happens here, in the worker
        return f.read()


@pytest.fixture(scope="module")
def ray_engine():
    with Engine(workers=2) as engine:
        yield engine


def test_inline_runs_in_order_in_this_process():
    with Engine(workers=1) as engine:
        assert list(engine.run(pid_and_square, [(i,) for i in range(4)])) == [
            (i, (os.getpid(), i * i)) for i in range(4)
        ]
        assert engine.stats.as_dict()["backend"] == "inline"


def test_ray_runs_every_job_once_in_two_long_lived_worker_processes(ray_engine):
    results = dict(ray_engine.run(pid_and_square, [(i,) for i in range(12)]))
    assert sorted(results) == list(range(12))
    assert all(value[1] == i * i for i, value in results.items())
    pids = {value[0] for value in results.values()}
    assert len(pids) == 2 and os.getpid() not in pids  # two actors, each reused
    stats = ray_engine.stats.as_dict()
    assert stats["backend"] == "ray-local" and stats["nodes"] == 1 and stats["jobs"] == 12
    # A second run reuses the same actors (the checkpoint they loaded stays loaded).
    again = dict(ray_engine.run(pid_and_square, [(i,) for i in range(6)]))
    assert {value[0] for value in again.values()} == pids


def test_a_failing_job_raises_its_own_exception(ray_engine):
    with pytest.raises(ValueError, match="three is not allowed"):
        list(ray_engine.run(fails_on_three, [(i,) for i in range(6)]))
    # The engine still works after it: the actors were replaced.
    assert sorted(dict(ray_engine.run(square, [(2,), (3,)])).values()) == [4, 9]


def test_stopping_early_leaves_the_engine_usable(ray_engine):
    results = ray_engine.run(square, [(i,) for i in range(8)])
    next(results)
    results.close()  # as Ctrl-C or a break does
    assert sorted(dict(ray_engine.run(square, [(i,) for i in range(3)])).values()) == [0, 1, 4]


def test_a_shipped_file_is_written_on_a_node_that_lacks_it(ray_engine, tmp_path):
    import ray

    data = b"a checkpoint's bytes\n"
    original = tmp_path / "elsewhere" / "vint.pt"  # never written: as on another machine
    sha = hashlib.sha256(data).hexdigest()
    shipped = ShippedFile(original, ray.put(data), sha, len(data))
    ((_, text),) = list(ray_engine.run(read_text, [(shipped,)]))
    assert text == data.decode()
    assert os.fspath(shipped).endswith(os.path.join(sha, "vint.pt"))


def test_a_local_engine_ships_a_path_as_itself(tmp_path):
    path = tmp_path / "vint.pt"
    path.write_bytes(b"x")
    assert Engine(workers=2).ship(path) == str(path)


def test_workers_must_be_positive():
    with pytest.raises(ValueError, match="at least 1"):
        Engine(workers=0)


def test_a_shipped_file_is_not_taken_from_a_same_named_file_with_other_bytes(ray_engine, tmp_path):
    import ray

    data = b"the driver's checkpoint"
    other = tmp_path / "vint.pt"
    other.write_bytes(b"another checkpoint!!!!!")  # the same size, other bytes, on this "node"
    assert len(other.read_bytes()) == len(data)
    shipped = ShippedFile(other, ray.put(data), hashlib.sha256(data).hexdigest(), len(data))
    ((_, text),) = list(ray_engine.run(read_text, [(shipped,)]))
    assert text == data.decode()
