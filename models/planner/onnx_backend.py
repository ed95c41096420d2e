"""ViNT on ONNX Runtime: the optional edge-inference backend (`planner.backend: onnxruntime`).

The navigator drives ViNT through three calls (`VintGoalScorer`: one observation encoding per
frame, one batched goal fusion over the route window, one transformer decode), so the model is
exported as those three graphs, each with a dynamic batch axis, and `OnnxVint` offers the same
three methods on torch tensors: `VintGoalScorer` and everything above it are unchanged.

Exported once per checkpoint (keyed by its sha256) into a cache folder; outputs match PyTorch
within `TOLERANCE` (tests/unit/models/test_planner_onnx.py compares them on the committed
checkpoint).
"""

from __future__ import annotations

import copy
import logging
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.planner.vint import ViNT

log = logging.getLogger(__name__)

GRAPHS = ("encode_obs", "encode_goal", "decode")
OPSET = 17
# Part of the cache key: graphs exported by an older exporter are never reused. 2: exported
# in eval mode and with Lite0's ReLU6 kept (version 1 had neither).
EXPORT_VERSION = 2
# Largest |torch - onnxruntime| seen on the committed checkpoint is ~1e-5 (float32 kernels
# differ in summation order); a waypoint unit is the training spacing (~0.25 m).
TOLERANCE = 1e-3


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "vlfly" / "onnx"


def checkpoint_digest(path: str | Path) -> str:
    from models.planner.checkpoint import file_sha256

    return file_sha256(path)[:16]


class _Graph(torch.nn.Module):
    """One of ViNT's three calls as a module, for `torch.onnx.export`."""

    def __init__(self, model: ViNT, method: str) -> None:
        super().__init__()
        self.model, self.method = model, method

    def forward(self, *inputs: torch.Tensor) -> Any:
        return getattr(self.model, self.method)(*inputs)


def _examples(model: ViNT) -> dict[str, tuple[tuple[torch.Tensor, ...], list[str], list[str]]]:
    frame = torch.zeros(2, 3, 64, 85)
    tokens = model.obs_encoding_size
    context = torch.zeros(2, model.context_size + 1, tokens)
    return {
        "encode_obs": ((frame,), ["images"], ["tokens"]),
        "encode_goal": ((frame, frame), ["current", "goal"], ["goal_token"]),
        "decode": ((context, torch.zeros(2, tokens)), ["obs_tokens", "goal_token"],
                   ["dist", "actions"]),
    }  # fmt: skip


def _plain_swish(model: torch.nn.Module) -> None:
    """The memory-efficient swish (EfficientNet-B*) is a custom autograd op ONNX cannot trace:
    swap in the library's plain one. Only there: the libraries' `set_swish` would also turn
    EfficientNet-Lite's ReLU6 into a swish, another function."""
    for module in model.modules():
        activation = getattr(module, "_swish", None)
        if type(activation).__name__ == "MemoryEfficientSwish":
            module._swish = sys.modules[type(activation).__module__].Swish()


def export(model: ViNT, out_dir: str | Path) -> dict[str, Path]:
    """Write the three graphs (``<name>.onnx``) into ``out_dir``; their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # A copy: the exporter puts the module it is given back in that module's training mode,
    # and a fresh wrapper module starts in training mode; the flying model must never be
    # touched (in training mode its batch norms use the batch's statistics).
    model = copy.deepcopy(model).eval()
    _plain_swish(model)
    paths = {}
    # The transformer's inference fast path is one fused op ONNX has no symbol for.
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        for name, (inputs, input_names, output_names) in _examples(model).items():
            paths[name] = _export_graph(model, name, inputs, input_names, output_names, out)
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)
    return paths


def _export_graph(
    model: ViNT,
    name: str,
    inputs: tuple[torch.Tensor, ...],
    input_names: list[str],
    output_names: list[str],
    out: Path,
) -> Path:
    path = out / f"{name}.onnx"
    tmp = path.with_suffix(".onnx.tmp")
    axes = {n: {0: "batch"} for n in (*input_names, *output_names)}
    with torch.no_grad():
        torch.onnx.export(
            _Graph(model, name).eval(), inputs, str(tmp), input_names=input_names,
            output_names=output_names, dynamic_axes=axes, opset_version=OPSET, dynamo=False,
            training=torch.onnx.TrainingMode.EVAL,
        )  # fmt: skip
    tmp.replace(path)  # a half-written graph is never mistaken for a whole one
    return path


class OnnxVint:
    """ViNT's `encode_obs` / `encode_goal` / `decode` on ONNX Runtime (CPU), torch in and out."""

    def __init__(self, graphs: dict[str, Path], context_size: int, threads: int = 2) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        # No busy-waiting between runs: on a companion computer's few cores the setpoint
        # stream, the camera decoder and the MAVLink reader need the time (and PyTorch beside
        # it in the benchmark ran 2.8x slower with spinning threads).
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.sessions = {
            name: ort.InferenceSession(
                str(graphs[name]), options, providers=["CPUExecutionProvider"]
            )
            for name in GRAPHS
        }
        self.context_size = context_size

    def _run(self, name: str, *inputs: torch.Tensor) -> list[np.ndarray]:
        session = self.sessions[name]
        feeds = {
            arg.name: np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)
            for arg, x in zip(session.get_inputs(), inputs, strict=True)
        }
        return session.run(None, feeds)

    def encode_obs(self, images: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self._run("encode_obs", images)[0])

    def encode_goal(self, current: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self._run("encode_goal", current, goal)[0])

    def decode(
        self, obs_tokens: torch.Tensor, goal_token: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        dist, actions = self._run("decode", obs_tokens, goal_token)
        return torch.from_numpy(dist), torch.from_numpy(actions)


class OnnxPlanner:
    """What `VintGoalScorer` reads of a planner (``model``, ``device``, ``context_size``)."""

    def __init__(self, model: OnnxVint) -> None:
        self.model = model
        self.device = torch.device("cpu")
        self.context_size = model.context_size


def onnx_planner(
    model: ViNT, checkpoint: str | Path, threads: int = 2, cache_dir: str | Path | None = None
) -> OnnxPlanner:
    """The checkpoint's graphs from the cache, exported first if they are not there yet."""
    folder = Path(cache_dir or default_cache_dir()) / (
        f"{checkpoint_digest(checkpoint)}-v{EXPORT_VERSION}"
    )
    graphs = {name: folder / f"{name}.onnx" for name in GRAPHS}
    if not all(path.is_file() for path in graphs.values()):
        log.info("exporting %s to ONNX in %s", checkpoint, folder)
        graphs = export(model, folder)
    return OnnxPlanner(OnnxVint(graphs, model.context_size, threads))
