"""`planner.backend: onnxruntime`: the committed checkpoint exported to ONNX plans as PyTorch does.

On real images (the SITL goal pool), through `VintGoalScorer` exactly as the navigator calls
it (route window, context, mirror averaging): temporal distances and waypoints within
`TOLERANCE`, and the same nearest node. Speed is a benchmark (bench/bench_planner.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from companion.builders import vint_navigator
from companion.control.config import VintPlannerConfig
from companion.control.route import TopologicalRoute
from companion.control.vlfly_navigator import VintGoalScorer
from models.planner.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint, load_checkpoint_with_meta
from models.planner.inference import VintPlanner
from models.planner.onnx_backend import GRAPHS, TOLERANCE, OnnxPlanner, onnx_planner

pytestmark = pytest.mark.xdist_group("onnx")  # one export for the module, on one worker

POOL = Path(__file__).resolve().parents[3] / "models" / "data" / "goal_pool_sitl"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The export, and a PyTorch model loaded on its own to compare with: the exporter once left
    the model it was given in training mode and compared equal to that (BatchNorm on batch
    statistics in both), while flights with it failed; the export must not touch its input."""
    model = load_checkpoint(DEFAULT_CHECKPOINT)
    cache = tmp_path_factory.mktemp("onnx")
    planner = onnx_planner(model, DEFAULT_CHECKPOINT, threads=2, cache_dir=cache)
    assert not any(module.training for module in model.modules())
    return load_checkpoint(DEFAULT_CHECKPOINT), cache, planner


def _images() -> list[np.ndarray]:
    return [
        np.array(Image.open(p).convert("RGB").resize((160, 120)))
        for p in sorted(POOL.glob("*.jpg"))
    ]


@pytest.mark.parametrize("mirror", [False, True])
def test_onnxruntime_plans_match_pytorch_on_the_committed_checkpoint(exported, mirror):
    model, _, ort_planner = exported
    images = _images()
    route = images[:4]
    torch_scorer = VintGoalScorer(VintPlanner(model, threads=2), route, mirror_average=mirror)
    ort_scorer = VintGoalScorer(ort_planner, route, mirror_average=mirror)
    worst = 0.0
    for k in range(8):  # the context fills up over the first frames: compare all of them
        frame = np.roll(images[k % len(images)], 11 * k, axis=1)
        nodes = [[1], [0, 1, 2, 3], [1, 2]][k % 3]  # batches of 1-4 per view, as flown
        expected, got = torch_scorer(frame, nodes), ort_scorer(frame, nodes)
        for e, g in zip(expected, got, strict=True):
            worst = max(
                worst, abs(e.distance - g.distance), np.abs(e.waypoints - g.waypoints).max()
            )
        assert np.argmin([e.distance for e in expected]) == np.argmin([g.distance for g in got])
    assert worst < TOLERANCE


def test_the_export_is_cached_per_checkpoint_and_the_profile_selects_it(exported, tmp_path):
    model, cache, _ = exported
    (folder,) = cache.iterdir()  # one checkpoint, one folder (its digest)
    assert sorted(p.name for p in folder.iterdir()) == sorted(f"{g}.onnx" for g in GRAPHS)
    stamps = {p: p.stat().st_mtime_ns for p in folder.iterdir()}
    config = VintPlannerConfig(
        type="vint", goal_image=POOL / "cat.jpg", backend="onnxruntime", onnx_cache=cache
    )
    route = TopologicalRoute(_images()[:2], **config.route_params())
    _, meta = load_checkpoint_with_meta(DEFAULT_CHECKPOINT)
    navigator = vint_navigator(config, route, model, meta, max_forward_m_s=1.0,
                               max_yaw_rate_rad_s=0.6, altitude_m=1.2, max_vertical_m_s=0.5,
                               threads=2)  # fmt: skip
    assert isinstance(navigator.predict.model, type(exported[2].model))
    assert isinstance(exported[2], OnnxPlanner)
    assert {p: p.stat().st_mtime_ns for p in folder.iterdir()} == stamps  # not exported again
