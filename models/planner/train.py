"""Train the ViNT planner on trajectory folders (``python -m models.planner.train``).

``python -m models.planner.train --config models/planner/train_config.yaml --data DIR --out DIR
[--resume CKPT | --init MODEL] [--steps N]`` optimises upstream ViNT's objective
``alpha * 1e-2 * dist_MSE + (1 - alpha) * masked action_MSE`` with AdamW and writes to ``--out``:

- ``last.pt``: resumable state ``{"step", "model", "optimizer", "losses", "train_config"}``
  (tensors and builtins only, so it loads with ``weights_only=True``), every
  ``checkpoint_every`` steps and at the end;
- ``loss_curves.png``: total / distance / action losses per step;
- ``vint.pt`` (or ``vint_lite.pt``): the final model via ``save_checkpoint`` (what
  ``load_checkpoint`` and the companion read).

``freeze_obs_encoder: true`` (the default config, ViNTLite only) keeps the observation encoder
at its shipped ImageNet weights. Its pooled features never change, so they are computed once
per dataset frame before training (`encode_dataset_frames`, on the frames the dataset then
serves from memory) and each step trains only the compression layer, the goal-fusion encoder
and the transformer: 6 of the 7 EfficientNet passes per sample disappear, which is what makes
training fit in an hour on 2 CPU cores. The written
checkpoint then omits the frozen encoder (it is rebuilt from the package at load time, checked
by hash), which with ``checkpoint_dtype: float16`` keeps the file small enough to commit.
``train_obs_blocks: N`` (with the encoder frozen) trains its last N blocks and head as well:
the cache then holds each frame's feature map entering those blocks, and each step runs only
them (at 1/16 of the input resolution) before the compression layer. The file then stores
those blocks and leaves out only the frozen rest.

Distributed: under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) it joins the process
group (NCCL on CUDA, else gloo), wraps the model in DDP and shards data with a
DistributedSampler; only rank 0 writes files. Without torchrun it is a plain single process.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
import yaml
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler

from models.planner.checkpoint import (
    ModelUnavailable,
    lineage_of,
    load_checkpoint_with_meta,
    save_checkpoint,
)
from models.planner.dataset import ViNTDataset
from models.planner.vint import (
    B0,
    LITE0,
    ViNT,
    ViNTConfig,
    build_vint,
    normalize_frames,
    pool_features,
    shipped_obs_prefixes,
    trunk_from,
    trunk_until,
)

DEFAULTS: dict[str, Any] = {
    "model": "vint_lite",
    "pretrained": True,
    "lr": 1e-4,
    "weight_decay": 1e-2,
    "batch_size": 32,
    "steps": 4000,
    "context": 5,
    "len_traj_pred": 5,
    "min_dist": 0,
    "max_dist": 20,
    "p_negative": 0.1,
    "negative_distance": 20,
    "alpha": 0.5,
    "waypoint_spacing_m": None,
    "seed": 0,
    "num_workers": 0,
    "threads": 2,
    "log_every": 10,
    "checkpoint_every": 250,
    "encoding_size": 512,
    "freeze_obs_encoder": False,
    "checkpoint_dtype": "float32",
    "lr_decay_start": None,
    "lr_final_fraction": 0.1,
    "p_static_context": 0.0,
    "start_samples": 0,
    "p_flip": 0.0,
    "train_obs_blocks": 0,
}
DTYPES = {"float32": torch.float32, "float16": torch.float16}
MODELS = {"vint_lite": LITE0, "vint": B0}


def load_config(path: Path | None, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Defaults, then the YAML file, then CLI overrides; unknown keys are an error."""
    cfg = dict(DEFAULTS)
    if path is not None:
        data = yaml.safe_load(Path(path).read_text()) or {}
        unknown = set(data) - set(DEFAULTS)
        if unknown:
            raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
        cfg.update(data)
    cfg.update({k: v for k, v in (overrides or {}).items() if v is not None})
    if cfg["model"] not in MODELS:
        raise ValueError(f"model must be one of {sorted(MODELS)}, got {cfg['model']!r}")
    if cfg["checkpoint_dtype"] not in DTYPES:
        raise ValueError(f"checkpoint_dtype must be one of {sorted(DTYPES)}")
    if cfg["freeze_obs_encoder"] and not (cfg["model"] == "vint_lite" and cfg["pretrained"]):
        raise ValueError("freeze_obs_encoder needs model: vint_lite with pretrained: true")
    blocks = cfg["train_obs_blocks"]
    if not isinstance(blocks, int) or not 0 <= blocks <= 16:
        raise ValueError(f"train_obs_blocks must be an integer 0..16, got {blocks!r}")
    if blocks and not cfg["freeze_obs_encoder"]:
        raise ValueError("train_obs_blocks needs freeze_obs_encoder: true (else all of it trains)")
    return cfg


@torch.no_grad()
def encode_dataset_frames(
    model: ViNT,
    frames: torch.Tensor,
    device: torch.device,
    batch_size: int = 256,
    mirrored: bool = False,
    until_block: int | None = None,
) -> torch.Tensor:
    """Pooled observation-encoder features [N frames, F] of the dataset's in-memory frames
    (`ViNTDataset.load_frames_into_memory`), or of their left-right mirror images (flipped a
    batch at a time, so no mirrored copy of all frames is ever held). With ``until_block``:
    the feature maps [N, C, H, W] entering that block instead (its blocks on are trained)."""
    encoder = model.obs_encoder.eval()

    def encode(images: torch.Tensor) -> torch.Tensor:
        if until_block is None:
            return pool_features(encoder, images)
        return trunk_until(encoder, images, until_block)

    batches = (frames[start : start + batch_size] for start in range(0, len(frames), batch_size))
    return torch.cat(
        [encode(normalize_frames(b.flip(-1) if mirrored else b).to(device)) for b in batches]
    )


class CachedObsViNT(nn.Module):
    """ViNT's forward with the frozen observation encoder replaced by a feature lookup.

    Wraps the model (its parameters are the ones trained, and DDP sees them through this
    module); `features` is a buffer-like tensor that is not a parameter and not saved. With
    ``from_block``, `features` are the maps entering that block, and the encoder's blocks from
    there on run here (in eval mode: batch-norm statistics stay ImageNet's, as at inference,
    where a context's frames are not a batch of independent images).
    """

    def __init__(self, model: ViNT, features: torch.Tensor, from_block: int | None = None) -> None:
        super().__init__()
        self.model = model
        self.features = features
        self.from_block = from_block

    def train(self, mode: bool = True) -> CachedObsViNT:
        super().train(mode)
        self.model.obs_encoder.eval()
        return self

    def forward(
        self, obs_ids: torch.Tensor, current_img: torch.Tensor, goal_img: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.features[obs_ids]
        if self.from_block is not None:
            maps = features.flatten(0, 1).contiguous(memory_format=torch.channels_last)
            pooled = trunk_from(self.model.obs_encoder, maps, self.from_block)
            features = pooled.view(*obs_ids.shape, -1)
        obs_tokens = self.model.compress_obs_enc(features)
        goal_token = self.model.encode_goal(current_img, goal_img)
        return self.model.decode(obs_tokens, goal_token)


def vint_loss(
    dist_pred: torch.Tensor,
    action_pred: torch.Tensor,
    batch: dict[str, torch.Tensor],
    alpha: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(total, dist_MSE, action_MSE) as upstream `_compute_losses`; actions averaged over the
    unmasked samples only (negatives carry no action supervision)."""
    dist_loss = F.mse_loss(dist_pred.squeeze(-1), batch["dist_label"])
    mask = batch["action_mask"]
    per_sample = F.mse_loss(action_pred, batch["action_label"], reduction="none").mean(dim=(1, 2))
    action_loss = (per_sample * mask).sum() / (mask.sum() + 1e-2)
    total = alpha * 1e-2 * dist_loss + (1 - alpha) * action_loss
    return total, dist_loss, action_loss


def _distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank); joins the process group only under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, 0
    import torch.distributed as dist

    dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_rank(), world, int(os.environ.get("LOCAL_RANK", "0"))


def _batches(loader: DataLoader, dataset: ViNTDataset, epoch: int) -> Iterator[dict]:
    """Endless batches; each pass is a new epoch (fresh goal draws and shuffle)."""
    while True:
        dataset.set_epoch(epoch)
        if isinstance(loader.sampler, DistributedSampler):
            loader.sampler.set_epoch(epoch)
        elif isinstance(loader.sampler, RandomSampler) and loader.sampler.generator is not None:
            loader.sampler.generator.manual_seed(dataset.seed * 100_003 + epoch)
        yield from loader
        epoch += 1


def lr_at(step: int, cfg: dict[str, Any]) -> float:
    """Constant ``lr`` until ``lr_decay_start`` (None: never), then a cosine down to
    ``lr * lr_final_fraction`` at ``steps``. A function of the step alone, so a resumed run
    continues the same schedule without any scheduler state."""
    base, start, total = float(cfg["lr"]), cfg["lr_decay_start"], int(cfg["steps"])
    if start is None or step < int(start) or total <= int(start):
        return base
    progress = min(1.0, (step - int(start)) / (total - int(start)))
    final = float(cfg["lr_final_fraction"])
    return base * (final + (1 - final) * 0.5 * (1 + math.cos(math.pi * progress)))


def plot_losses(losses: list[list[float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    if losses:
        table = np.asarray(losses, dtype=float)
        # Per-step losses of batch 32 scatter over an order of magnitude: draw them faint and
        # a running mean over 1 % of the run on top, so trends are readable at 10,000+ steps.
        window = max(1, len(table) // 100)  # <= len(table), so the mean has >= 1 point
        kernel = np.ones(window) / window
        for col, label in ((1, "total"), (2, "distance MSE x alpha*1e-2"), (3, "action MSE")):
            (raw,) = ax.plot(table[:, 0], table[:, col], alpha=0.25, linewidth=0.5)
            mean = np.convolve(table[:, col], kernel, mode="valid")
            ax.plot(table[window - 1 :, 0], mean, color=raw.get_color(), label=label)
        ax.legend()
        ax.set_title(f"ViNT training (lines: running mean over {window} steps)")
    else:
        ax.set_title("ViNT training")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _progress(total: int, initial: int, enabled: bool) -> Any:
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=initial, disable=not enabled, dynamic_ncols=True)


def frame_rate_of(data: Path | list[Path]) -> float | None:
    """The recording rate from ``sitl.datagen``'s dataset.json (the planner's step rate)."""
    import json

    first = Path(data[0] if isinstance(data, list) else data) / "dataset.json"
    if not first.is_file():
        return None
    return float(json.loads(first.read_text()).get("rate_hz", 0)) or None


def _load_initial_weights(model: ViNT, path: Path, frozen: tuple[str, ...]) -> dict[str, Any]:
    """Copy a model file's weights into ``model``; a file of another shape (context, token
    width, encoder) is refused by name rather than half loaded. With the encoder frozen (the
    state-dict prefixes in ``frozen``) those parts of the file's observation encoder must be
    the shipped ImageNet ones: the written checkpoint leaves them out and rebuilds them from the
    package, which would silently swap fine-tuned ones.

    Returns the file's lineage for the new checkpoint's meta: its path and, for our files, the
    steps, data and lineage it was trained with (so a chain of fine-tunes stays traceable)."""
    # frozen implies the pretrained Lite0 build: the model holds the shipped weights right now
    shipped = {
        k: v.clone() for k, v in model.state_dict().items() if frozen and k.startswith(frozen)
    }
    source, source_meta = load_checkpoint_with_meta(path)
    try:
        model.load_state_dict(source.state_dict())
    except RuntimeError as exc:
        # torch's message opens with a header line; the next names the first mismatch
        lines = [line.strip() for line in str(exc).strip().splitlines()]
        detail = " ".join(lines[:2])[:300]
        raise ValueError(f"{path}: does not fit the configured model ({detail})") from exc
    for key, value in model.state_dict().items():
        if key in shipped and not torch.equal(value, shipped[key]):
            raise ValueError(
                f"{path}: its observation encoder is not the shipped ImageNet one "
                f"({key} differs); fine-tune it with freeze_obs_encoder: false, or with "
                "the train_obs_blocks it was trained with"
            )
    return lineage_of(path, source_meta)


def train(
    cfg: dict[str, Any],
    data: Path | list[Path],
    out: Path,
    resume: Path | None = None,
    init: Path | None = None,
) -> dict[str, Any]:
    """Run training; returns ``{"step", "losses", "final", "last"}`` (paths on rank 0).

    ``resume``: a ``last.pt`` (weights, optimizer, step). ``init``: a model file that
    ``load_checkpoint`` reads (ours, or upstream's ``vint.pth``) whose weights start a new run
    (step 0, fresh optimizer): fine-tuning, e.g. with the observation encoder unfrozen."""
    if resume is not None and init is not None:
        raise ValueError("give --resume or --init, not both")
    rank, world, local_rank = _distributed()
    if torch.cuda.is_available():
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
        torch.set_num_threads(int(cfg["threads"]))
    torch.manual_seed(int(cfg["seed"]) + rank)

    vint_config = ViNTConfig(
        context_size=int(cfg["context"]),
        len_traj_pred=int(cfg["len_traj_pred"]),
        obs_encoder=MODELS[cfg["model"]],
        obs_encoding_size=int(cfg["encoding_size"]),
    )
    model: ViNT = build_vint(
        vint_config, pretrained=bool(cfg["pretrained"]) and cfg["model"] != "vint"
    )
    # channels_last: a quarter faster convolutions on the CPU (oneDNN), faster on GPUs too.
    model.to(device, memory_format=torch.channels_last)
    # Kept only for upstream state_dict parity, never in the forward pass: frozen, so DDP does
    # not wait for their gradients and AdamW's weight decay leaves them as loaded.
    for unused in (model.obs_encoder._fc, model.goal_encoder._fc, model.decoder.sa_layer):
        unused.requires_grad_(False)
    frozen = bool(cfg["freeze_obs_encoder"])
    trained_blocks = int(cfg["train_obs_blocks"])
    from_block = len(model.obs_encoder._blocks) - trained_blocks if trained_blocks else None
    frozen_prefixes = shipped_obs_prefixes(trained_blocks) if frozen else ()
    for name, param in model.named_parameters():
        if frozen and name.startswith(frozen_prefixes):
            param.requires_grad_(False)
    optimizer = torch.optim.AdamW(
        [p for p in model.parameters() if p.requires_grad],
        lr=float(cfg["lr"]),
        weight_decay=float(cfg["weight_decay"]),
    )
    step, losses = 0, []
    init_lineage = None if init is None else _load_initial_weights(model, init, frozen_prefixes)
    if resume is not None:
        state = torch.load(resume, map_location=device, weights_only=True)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        step, losses = int(state["step"]), [list(r) for r in state["losses"]]
        init_lineage = state.get("init")  # a resumed fine-tune keeps its lineage
    dataset = ViNTDataset(
        data,
        context_size=vint_config.context_size,
        len_traj_pred=vint_config.len_traj_pred,
        min_dist=int(cfg["min_dist"]),
        max_dist=int(cfg["max_dist"]),
        p_negative=float(cfg["p_negative"]),
        negative_distance=float(cfg["negative_distance"]),
        waypoint_spacing_m=cfg["waypoint_spacing_m"],
        seed=int(cfg["seed"]),
        context_images=not frozen,
        p_static_context=float(cfg["p_static_context"]),
        start_samples=int(cfg["start_samples"]),
        p_flip=float(cfg["p_flip"]),
    )
    net: nn.Module = model
    if frozen:
        t0 = time.monotonic()
        frames = dataset.load_frames_into_memory()
        features = encode_dataset_frames(model, frames, device, until_block=from_block)
        if dataset.p_flip > 0:  # flipped samples look their features up after the originals
            mirrored = encode_dataset_frames(
                model, frames, device, mirrored=True, until_block=from_block
            )
            features = torch.cat([features, mirrored])
        if rank == 0:
            print(
                f"cached frozen encoder features of {len(features)} frames "
                f"in {time.monotonic() - t0:.0f} s",
                flush=True,
            )
        net = CachedObsViNT(model, features, from_block)
    if world > 1:
        net = nn.parallel.DistributedDataParallel(
            net, device_ids=[local_rank] if device.type == "cuda" else None
        )
    if world > 1:
        sampler = DistributedSampler(dataset, num_replicas=world, rank=rank, seed=int(cfg["seed"]))
    else:
        sampler = RandomSampler(dataset, generator=torch.Generator())
    loader = DataLoader(
        dataset,
        batch_size=int(cfg["batch_size"]),
        sampler=sampler,
        num_workers=int(cfg["num_workers"]),
        drop_last=len(dataset) >= int(cfg["batch_size"]) * world,
        pin_memory=device.type == "cuda",
    )
    out.mkdir(parents=True, exist_ok=True)
    is_main = rank == 0
    total_steps = int(cfg["steps"])
    batches_per_epoch = max(1, len(loader))
    # A resumed run starts a fresh epoch rather than replaying the partial one's batches.
    batches = _batches(loader, dataset, epoch=-(-step // batches_per_epoch))
    bar = _progress(total_steps, step, is_main)
    last = out / "last.pt"

    def save_state() -> None:
        if is_main:
            torch.save(
                {
                    "step": step,
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "losses": losses,
                    "train_config": {k: v for k, v in cfg.items()},
                    "init": init_lineage,
                },
                last,
            )
            plot_losses(losses, out / "loss_curves.png")

    net.train()
    started = time.monotonic()
    while step < total_steps:
        batch = {k: v.to(device, non_blocking=True) for k, v in next(batches).items()}
        for group in optimizer.param_groups:
            group["lr"] = lr_at(step, cfg)
        if frozen:
            dist_pred, action_pred = net(batch["obs_ids"], batch["obs_img"], batch["goal_img"])
        else:
            dist_pred, action_pred = net(batch["obs_img"], batch["goal_img"])
        loss, dist_loss, action_loss = vint_loss(dist_pred, action_pred, batch, cfg["alpha"])
        if not math.isfinite(loss.item()):
            raise FloatingPointError(f"loss is {loss.item()} at step {step}")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        step += 1
        alpha = float(cfg["alpha"])
        losses.append([step, loss.item(), alpha * 1e-2 * dist_loss.item(), action_loss.item()])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                loss=f"{loss.item():.3f}",
                dist=f"{dist_loss.item():.2f}",
                act=f"{action_loss.item():.3f}",
            )
        elif is_main and (step % int(cfg["log_every"]) == 0 or step == total_steps):
            print(
                f"step {step}/{total_steps} loss {loss.item():.4f} dist {dist_loss.item():.3f} "
                f"action {action_loss.item():.4f}",
                flush=True,
            )
        if step % int(cfg["checkpoint_every"]) == 0:
            save_state()
    if bar is not None:
        bar.close()
    save_state()
    final = out / f"{cfg['model']}.pt"
    if is_main:
        save_checkpoint(
            model,
            final,
            dtype=DTYPES[cfg["checkpoint_dtype"]],
            shipped_obs=frozen_prefixes,
            meta={
                "step": step,
                "final_loss": losses[-1][1] if losses else None,
                "train_config": {k: v for k, v in cfg.items()},
                "data": [str(d) for d in data] if isinstance(data, list) else str(data),
                "waypoint_spacing_m": dataset.waypoint_spacing_m,
                "frame_rate_hz": frame_rate_of(data),
                "trajectories": len(dataset.trajectories),
                "samples": len(dataset),
                "wall_s_this_run": round(time.monotonic() - started, 1),
                **({} if init_lineage is None else {"init": init_lineage}),
            },
        )
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()
    return {"step": step, "losses": losses, "final": final, "last": last}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m models.planner.train", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--config", type=Path, default=Path(__file__).with_name("train_config.yaml"))
    ap.add_argument(
        "--data", type=Path, nargs="+", required=True, help="folder(s) of <traj>/ folders"
    )
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--resume", type=Path, help="a last.pt to continue from")
    ap.add_argument(
        "--init", type=Path, help="a model file whose weights start a new run (fine-tuning)"
    )
    ap.add_argument("--steps", type=int, help="override the config's total steps")
    ap.add_argument("--batch-size", type=int, help="override the config's batch size")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config, {"steps": args.steps, "batch_size": args.batch_size})
    except (OSError, ValueError) as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2
    data = args.data[0] if len(args.data) == 1 else list(args.data)
    try:
        result = train(cfg, data, args.out, args.resume, args.init)
    except (ModelUnavailable, ValueError) as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2
    if result["losses"] and os.environ.get("RANK", "0") == "0":
        print(f"step {result['step']}: loss {result['losses'][-1][1]:.4f}; wrote {result['final']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
