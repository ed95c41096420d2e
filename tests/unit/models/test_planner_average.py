"""Weight averaging of planner checkpoints (`vlfly train average`)."""

from __future__ import annotations

import hashlib

import pytest
import torch

from models.planner.average import average_checkpoints
from models.planner.checkpoint import (
    DEFAULT_CHECKPOINT,
    load_checkpoint,
    load_checkpoint_with_meta,
    save_checkpoint,
)
from models.planner.vint import ViNT, ViNTConfig
from vlfly_tools.cli import main as vlfly

torch.set_num_threads(2)
DEPLOY = {"waypoint_spacing_m": 0.25, "frame_rate_hz": 4.0}


def _saved(tmp_path, name: str, seed: int, config: ViNTConfig | None = None, **meta) -> str:
    torch.manual_seed(seed)
    model = ViNT(config or ViNTConfig(obs_encoding_size=64, mha_num_attention_layers=1))
    return str(save_checkpoint(model, tmp_path / name, meta={**DEPLOY, "step": seed, **meta}))


def test_the_average_is_the_weighted_mean_with_each_input_in_its_meta(tmp_path) -> None:
    a, b = _saved(tmp_path, "a.pt", 0), _saved(tmp_path, "b.pt", 1)
    rc = vlfly(["train", "average", a, b, "--weights", "0.25", "0.75", "--out", f"{tmp_path}/m.pt"])
    assert rc == 0
    mean, meta = load_checkpoint_with_meta(tmp_path / "m.pt")
    first, second = load_checkpoint(a).state_dict(), load_checkpoint(b).state_dict()
    for key, value in mean.state_dict().items():
        if value.is_floating_point():
            torch.testing.assert_close(value, 0.25 * first[key] + 0.75 * second[key])
        else:
            assert torch.equal(value, first[key]), key
    assert not torch.equal(
        mean.state_dict()["dist_predictor.0.weight"], first["dist_predictor.0.weight"]
    )
    assert {k: meta[k] for k in DEPLOY} == DEPLOY  # the deploy code reads these
    sha_a = hashlib.sha256(open(a, "rb").read()).hexdigest()
    assert meta["averaged"][0] == {"file": a, "sha256": sha_a, "weight": 0.25, "step": 0}
    assert meta["averaged"][1]["weight"] == 0.75 and meta["averaged"][1]["step"] == 1


def test_files_that_do_not_fit_together_are_refused_by_name(tmp_path, capsys) -> None:
    a = _saved(tmp_path, "a.pt", 0)
    slower = _saved(tmp_path, "slower.pt", 1, frame_rate_hz=2.0)
    with pytest.raises(ValueError, match=r"slower\.pt: frame_rate_hz 2\.0 differs"):
        average_checkpoints([a, slower], tmp_path / "m.pt")
    other = ViNTConfig(obs_encoding_size=64, mha_num_attention_layers=2)
    deeper = _saved(tmp_path, "deeper.pt", 2, config=other)
    with pytest.raises(ValueError, match=r"deeper\.pt: a different architecture"):
        average_checkpoints([a, deeper], tmp_path / "m.pt")
    with pytest.raises(ValueError, match="sum to 1"):
        average_checkpoints([a, a], tmp_path / "m.pt", [0.5, 0.6])
    bare = tmp_path / "bare.pt"
    torch.save(dict(torch.load(a, weights_only=True), meta={}), bare)
    with pytest.raises(ValueError, match=r"bare\.pt: not one of our checkpoints"):
        average_checkpoints([a, bare], tmp_path / "m.pt")
    with pytest.raises(ValueError, match="at least two"):
        average_checkpoints([a], tmp_path / "m.pt")
    assert vlfly(["train", "average", a, str(tmp_path / "none.pt"), "--out", "m.pt"]) == 2
    assert "none.pt not found" in capsys.readouterr().err
    assert not (tmp_path / "m.pt").exists()


def test_the_committed_file_averaged_with_itself_flies_as_it_does(tmp_path) -> None:
    """Real weights: the compact layout (frozen encoder left out, float16) survives averaging."""
    out = average_checkpoints([DEFAULT_CHECKPOINT, DEFAULT_CHECKPOINT], tmp_path / "self.pt")
    assert out.stat().st_size < 1.01 * DEFAULT_CHECKPOINT.stat().st_size
    blob = torch.load(out, weights_only=True)
    assert "obs_encoder." in blob["shipped"]
    assert all(v.dtype == torch.float16 for v in blob["state_dict"].values()
               if v.is_floating_point())  # fmt: skip
    original, averaged = load_checkpoint(DEFAULT_CHECKPOINT), load_checkpoint(out)
    gen = torch.Generator().manual_seed(3)
    obs, goal = torch.randn(2, 18, 64, 85, generator=gen), torch.randn(2, 3, 64, 85, generator=gen)
    with torch.inference_mode():
        for want, got in zip(original(obs, goal), averaged(obs, goal), strict=True):
            torch.testing.assert_close(got, want, rtol=0, atol=0)


def test_files_whose_last_encoder_blocks_trained_average_those_blocks_too(tmp_path) -> None:
    """A file that stores its trained last blocks keeps that layout; a fully frozen file with
    it would mix a trained encoder part with a shipped one, so it is refused by name."""
    from models.planner.vint import LITE0, build_vint, shipped_obs_prefixes

    config = ViNTConfig(obs_encoder=LITE0, obs_encoding_size=64, mha_num_attention_layers=1)
    paths = []
    for seed in (0, 1):
        model = build_vint(config, pretrained=True)
        torch.manual_seed(seed)
        with torch.no_grad():
            model.obs_encoder._conv_head.weight.add_(
                torch.randn_like(model.obs_encoder._conv_head.weight)
            )
        path = tmp_path / f"partial{seed}.pt"
        save_checkpoint(model, path, meta=DEPLOY, shipped_obs=shipped_obs_prefixes(1))
        paths.append(path)
    out = average_checkpoints(paths, tmp_path / "mean.pt")
    assert (
        torch.load(out, weights_only=True)["shipped"]
        == torch.load(paths[0], weights_only=True)["shipped"]
    )
    key = "obs_encoder._conv_head.weight"
    first, second = (load_checkpoint(p).state_dict()[key] for p in paths)
    torch.testing.assert_close(load_checkpoint(out).state_dict()[key], (first + second) / 2)
    frozen = tmp_path / "frozen.pt"
    save_checkpoint(
        build_vint(config, pretrained=True),
        frozen,
        meta=DEPLOY,
        shipped_obs=shipped_obs_prefixes(0),
    )
    with pytest.raises(
        ValueError, match=r"frozen\.pt: stores other parts of its observation encoder"
    ):
        average_checkpoints([paths[0], frozen], tmp_path / "m.pt")
