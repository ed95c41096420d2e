"""ViNT planner model: shapes, determinism, output geometry, checkpoints, cached inference."""

from __future__ import annotations

import os
import pickle
import sys
import types

import numpy as np
import pytest
import torch

from companion.errors import ModelUnavailable
from models.planner import vint as vint_mod
from models.planner.checkpoint import (
    FORMAT,
    CheckpointMismatch,
    UnsafeCheckpoint,
    load_checkpoint,
    load_upstream_checkpoint,
    save_checkpoint,
)
from models.planner.inference import PlannerOutput, VintPlanner
from models.planner.vint import ViNT, ViNTConfig, ViNTLite, lite0_imagenet_state_dict, preprocess

torch.set_num_threads(2)


def _inputs(batch: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(batch, 18, 64, 85, generator=gen), torch.randn(
        batch, 3, 64, 85, generator=gen
    )


def _seeded_vint(seed: int = 0) -> ViNT:
    torch.manual_seed(seed)
    return ViNT().eval()


@pytest.fixture(scope="module")
def model() -> ViNT:
    return _seeded_vint(0)


@pytest.mark.parametrize("batch", [1, 3])
def test_output_shapes(model: ViNT, batch: int) -> None:
    obs, goal = _inputs(batch)
    with torch.inference_mode():
        dist, actions = model(obs, goal)
    assert dist.shape == (batch, 1)
    assert actions.shape == (batch, 5, 4)
    assert torch.isfinite(dist).all() and torch.isfinite(actions).all()


def test_same_seed_same_weights_same_output(model: ViNT) -> None:
    other = _seeded_vint(0)
    for (key, a), b in zip(model.state_dict().items(), other.state_dict().values(), strict=True):
        assert torch.equal(a, b), key
    obs, goal = _inputs(2)
    with torch.inference_mode():
        first, second = model(obs, goal), other(obs, goal)
        again = model(obs, goal)
    assert torch.equal(first[1], second[1]) and torch.equal(first[1], again[1])
    assert not torch.equal(_seeded_vint(1).compress_obs_enc.weight, model.compress_obs_enc.weight)


def test_waypoints_are_cumsum_and_unit_yaw(model: ViNT) -> None:
    raw: list[torch.Tensor] = []
    hook = model.action_predictor.register_forward_hook(lambda m, i, o: raw.append(o.clone()))
    try:
        with torch.inference_mode():
            _, actions = model(*_inputs(3))
    finally:
        hook.remove()
    deltas = raw[0].reshape(3, 5, 4)
    torch.testing.assert_close(actions[..., :2], torch.cumsum(deltas[..., :2], dim=1))
    torch.testing.assert_close(actions[..., 2:].norm(dim=-1), torch.ones(3, 5))
    unit = deltas[..., 2:] / deltas[..., 2:].norm(dim=-1, keepdim=True)
    torch.testing.assert_close(actions[..., 2:], unit)


def test_state_dict_names_match_upstream(model: ViNT) -> None:
    keys = model.state_dict().keys()
    for key in (
        "obs_encoder._conv_stem.weight",
        "goal_encoder._conv_stem.weight",
        "compress_obs_enc.weight",
        "compress_goal_enc.bias",
        "decoder.positional_encoding.pos_enc",
        "decoder.sa_layer.self_attn.in_proj_weight",
        "decoder.sa_decoder.layers.3.linear2.weight",
        "decoder.output_layers.0.weight",
        "decoder.output_layers.4.bias",
        "dist_predictor.0.weight",
        "action_predictor.0.bias",
    ):
        assert key in keys, key
    assert model.goal_encoder._conv_stem.weight.shape[1] == 6
    assert [m.out_features for m in model.decoder.output_layers] == [512, 256, 128, 64, 32]
    assert model.decoder.output_layers[0].in_features == 7 * 512
    assert model.decoder.positional_encoding.pos_enc.shape == (1, 7, 512)


def test_preprocess_crops_resizes_normalises() -> None:
    frames = np.zeros((2, 120, 200, 3), dtype=np.uint8)  # wider than 4:3: centre-cropped
    out = preprocess(frames)
    assert out.shape == (2, 3, 64, 85) and out.dtype == torch.float32
    expected = -torch.tensor(vint_mod.IMAGENET_MEAN) / torch.tensor(vint_mod.IMAGENET_STD)
    torch.testing.assert_close(out[0, :, 10, 10], expected)
    with pytest.raises(ValueError):
        preprocess(np.zeros((64, 85, 3), dtype=np.float32))


def test_own_checkpoint_round_trip(model: ViNT, tmp_path) -> None:
    path = save_checkpoint(model, tmp_path / "p.pt", meta={"steps": 7})
    blob = torch.load(path, weights_only=True)
    assert blob["format"] == FORMAT and blob["meta"] == {"steps": 7}
    loaded = load_checkpoint(path)
    assert not loaded.training and loaded.config == model.config
    obs, goal = _inputs(1)
    with torch.inference_mode():
        torch.testing.assert_close(loaded(obs, goal), model(obs, goal), rtol=0, atol=0)
    torch.save({"format": "other"}, tmp_path / "bad.pt")
    with pytest.raises(ModelUnavailable, match="format"):
        load_checkpoint(tmp_path / "bad.pt")


_FAKE_MODULES = ("vint_train", "vint_train.models", "vint_train.models.vint")


def _save_upstream_layout(model: ViNT, path, mutate=None) -> None:
    """torch.save({"model": <module>}) exactly as upstream, from classes under upstream's names."""
    vint_py = types.ModuleType("vint_train.models.vint.vint")
    attn_py = types.ModuleType("vint_train.models.vint.self_attention")
    fakes = {}
    for module, base in ((vint_py, ViNT), (attn_py, vint_mod.MultiLayerDecoder)):
        fakes[base] = type(base.__name__, (base,), {"__module__": module.__name__})
        setattr(module, base.__name__, fakes[base])
    fakes[vint_mod.PositionalEncoding] = type(
        "PositionalEncoding", (vint_mod.PositionalEncoding,), {"__module__": attn_py.__name__}
    )
    attn_py.PositionalEncoding = fakes[vint_mod.PositionalEncoding]
    added = {name: types.ModuleType(name) for name in _FAKE_MODULES}
    added[vint_py.__name__], added[attn_py.__name__] = vint_py, attn_py
    copy = _seeded_vint(0)
    copy.load_state_dict(model.state_dict())
    copy.__class__ = fakes[ViNT]
    copy.decoder.__class__ = fakes[vint_mod.MultiLayerDecoder]
    copy.decoder.positional_encoding.__class__ = fakes[vint_mod.PositionalEncoding]
    del copy.config  # upstream's module has no config attribute
    if mutate:
        mutate(copy)
    sys.modules.update(added)
    try:
        torch.save({"model": copy, "epoch": 3}, path)
    finally:
        for name in added:
            del sys.modules[name]
    assert "vint_train.models.vint.vint" not in sys.modules


def test_upstream_checkpoint_loads_with_strict_keys(model: ViNT, tmp_path) -> None:
    path = tmp_path / "vint.pth"
    _save_upstream_layout(model, path)
    with open(path, "rb") as handle:  # really the upstream class names in the pickle
        assert b"vint_train.models.vint.vint" in handle.read()
    loaded = load_upstream_checkpoint(path)
    assert loaded.config == ViNTConfig()
    obs, goal = _inputs(1)
    with torch.inference_mode():
        torch.testing.assert_close(loaded(obs, goal), model(obs, goal), rtol=0, atol=0)
    assert isinstance(load_checkpoint(path), ViNT)  # our loader falls back to this layout


def test_upstream_checkpoint_key_mismatch_is_reported(model: ViNT, tmp_path) -> None:
    def drop_head(m):
        del m.dist_predictor[0]._parameters["bias"]

    path = tmp_path / "vint.pth"
    _save_upstream_layout(model, path, mutate=drop_head)
    with pytest.raises(CheckpointMismatch, match=r"missing: dist_predictor\.0\.bias") as info:
        load_upstream_checkpoint(path)
    assert info.value.missing == ["dist_predictor.0.bias"] and not info.value.unexpected


class _Hostile:
    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (os.system, (f"echo pwned > {self.target}",))


@pytest.mark.parametrize("writer", ["torch_zip", "plain_pickle"])
def test_hostile_pickle_is_refused(tmp_path, writer: str) -> None:
    marker = tmp_path / "FILE"
    path = tmp_path / "vint.pth"
    blob = {"model": _Hostile(str(marker)), "epoch": 1}
    if writer == "torch_zip":
        torch.save(blob, path)
    else:
        path.write_bytes(pickle.dumps(blob, protocol=2))
    for loader in (load_checkpoint, load_upstream_checkpoint):
        with pytest.raises(UnsafeCheckpoint, match="system") as info:
            loader(path)
        assert info.value.global_name.endswith(".system")
        assert isinstance(info.value, ModelUnavailable)
    assert not marker.exists()


def test_lite_starts_from_shipped_imagenet_weights() -> None:
    shipped = lite0_imagenet_state_dict()
    lite = ViNTLite()
    stem = shipped["_conv_stem.weight"]
    assert torch.equal(lite.obs_encoder._conv_stem.weight, stem)
    assert torch.equal(
        lite.obs_encoder._blocks[3]._project_conv.weight, shipped["_blocks.3._project_conv.weight"]
    )
    fused = lite.goal_encoder._conv_stem.weight
    assert fused.shape == (32, 6, 3, 3)
    torch.testing.assert_close(fused[:, :3] + fused[:, 3:], stem)
    torch.testing.assert_close(fused[:, :3], fused[:, 3:])
    assert torch.equal(lite.goal_encoder._bn1.running_mean, shipped["_bn1.running_mean"])
    with torch.inference_mode():
        dist, actions = lite.eval()(*_inputs(1))
    assert dist.shape == (1, 1) and actions.shape == (1, 5, 4)


def test_cached_planner_matches_full_forward(model: ViNT) -> None:
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, size=(8, 96, 128, 3), dtype=np.uint8)
    goal = rng.integers(0, 256, size=(96, 128, 3), dtype=np.uint8)
    cached, full = VintPlanner(model), VintPlanner(model, use_cache=False)
    for planner in (cached, full):
        planner.set_goal(goal)
    for i, frame in enumerate(frames):
        a, b = cached.step(frame), full.step(frame)
        if i == 0:
            first = a
        assert isinstance(a, PlannerOutput) and a.waypoints.shape == (5, 4)
        np.testing.assert_allclose(a.waypoints, b.waypoints, rtol=1e-4, atol=1e-5, err_msg=f"{i}")
        assert a.distance == pytest.approx(b.distance, rel=1e-4, abs=1e-5)
    # ... and the same as the model on the last 6 frames, built by hand.
    context = preprocess(frames[-6:]).reshape(1, 18, 64, 85)
    with torch.inference_mode():
        dist, actions = model(context, preprocess(goal))
    np.testing.assert_allclose(a.waypoints, actions[0].numpy(), rtol=1e-4, atol=1e-5)
    assert a.distance == pytest.approx(float(dist[0, 0]), rel=1e-4, abs=1e-5)
    cached.reset()  # a new episode starts from an empty context, as a fresh planner does
    np.testing.assert_allclose(cached.step(frames[0]).waypoints, first.waypoints, atol=1e-6)
    with pytest.raises(RuntimeError):
        VintPlanner(model).step(frames[0])
