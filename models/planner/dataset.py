"""ViNT training samples from trajectory folders (``<traj>/0.jpg ... traj_data.pkl``).

A sample is (context frames t-C..t, a goal image, labels), as upstream ViNT's `ViNT_Dataset`:

- positive (probability 1 - p_negative): the goal is frame t+d of the same trajectory with d
  uniform in [min_dist, min(max_dist, T-1-t)]; distance label d; action label the next
  ``len_traj_pred`` positions relative to the pose at t, rotated into the robot frame (x
  forward, y left), divided by the metric waypoint spacing, with (cos, sin) of the relative
  yaw; positions past the end repeat the last pose (the robot has stopped at the goal);
- negative (probability p_negative, when there are >= 2 trajectories): a random frame of
  another trajectory; distance label ``negative_distance`` (20), action mask 0.

Randomness is a function of (seed, epoch, index), so a sample is reproducible and DataLoader
workers need no shared RNG. The pkl files are read with a restricted unpickler: only numpy
arrays and builtins, since a dataset downloaded from elsewhere must not run code.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset

from models.planner.vint import (
    IMAGE_SIZE_WH,
    mirror_waypoints,
    normalize_frames,
    preprocess,
    resize_frames,
)

DEFAULT_WAYPOINT_SPACING_M = 0.25  # 1 m/s expert at 4 Hz (sitl.datagen's defaults)

_ALLOWED_GLOBALS = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("collections", "OrderedDict"),
}


def decode_frames(paths: list[Path]) -> np.ndarray:
    """RGB uint8 [N, H, W, 3] from image files (all of one size)."""
    return np.stack([np.asarray(Image.open(p).convert("RGB")) for p in paths])


class _ArrayUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"traj_data.pkl names {module}.{name}: not allowed")


def load_traj_data(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``position`` [T, 2] and ``yaw`` [T] of one trajectory, checked for shape."""
    with open(path, "rb") as f:
        data = _ArrayUnpickler(f).load()
    pos = np.asarray(data["position"], dtype=np.float64)
    yaw = np.asarray(data["yaw"], dtype=np.float64).reshape(-1)
    if pos.ndim != 2 or pos.shape[1] < 2 or len(pos) != len(yaw):
        raise ValueError(f"{path}: position {pos.shape} / yaw {yaw.shape} do not match")
    return pos[:, :2], yaw


def to_local(positions: np.ndarray, origin: np.ndarray, yaw: float) -> np.ndarray:
    """World positions into the robot frame at (origin, yaw): upstream's `to_local_coords`."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    return (positions - origin) @ rot


def action_label(
    positions: np.ndarray, yaws: np.ndarray, t: int, horizon: int, spacing_m: float
) -> np.ndarray:
    """[horizon, 4]: (x forward, y left) / spacing and (cos, sin) of relative yaw, steps t+1..."""
    idx = np.minimum(np.arange(t + 1, t + 1 + horizon), len(positions) - 1)
    xy = to_local(positions[idx], positions[t], yaws[t]) / spacing_m
    rel = yaws[idx] - yaws[t]
    return np.concatenate([xy, np.cos(rel)[:, None], np.sin(rel)[:, None]], axis=1)


@dataclass
class _Trajectory:
    folder: Path
    positions: np.ndarray
    yaws: np.ndarray

    def __len__(self) -> int:
        return len(self.positions)


def _as_list(roots: Path | list[Path]) -> list[Path]:
    return [roots] if isinstance(roots, str | Path) else list(roots)


def find_trajectories(roots: Path | list[Path]) -> list[Path]:
    found = []
    for root in _as_list(roots):
        found += sorted(p.parent for p in Path(root).glob("*/traj_data.pkl"))
    return found


def waypoint_spacing_from(root: Path) -> float:
    """The metric spacing recorded by ``sitl.datagen`` in ``dataset.json``, else the default."""
    meta = Path(root) / "dataset.json"
    if meta.is_file():
        return float(json.loads(meta.read_text())["metric_waypoint_spacing_m"])
    return DEFAULT_WAYPOINT_SPACING_M


def starts_at_episode_start(root: Path) -> bool:
    """Whether a folder's trajectories begin where their episodes began (expert
    demonstrations), read from ``dataset.json``: recovery data (a ``learner_checkpoint``)
    begins a few learner frames before the hand-over, and a folder without the file is of
    unknown origin, so neither counts."""
    meta = Path(root) / "dataset.json"
    if not meta.is_file():
        return False
    return json.loads(meta.read_text()).get("learner_checkpoint") is None


def hovered_context(context: np.ndarray, frames: int) -> np.ndarray:
    """The context as if the vehicle had hovered for the last ``frames`` frames: those are
    replaced by the current (last) one.

    Why: expert demonstrations never stand still, but a vehicle slowing down at the goal (or
    hovering on a stale frame) fills its context with near-identical frames, which training
    never showed. The planner's goal distance swings from 0.5 to 5-18 frames while it hovers on
    the goal; this augmentation was a guess at that cause and did not remove the swings
    (model card), so arrival also has a stop test (`companion.control.route`). Labels are
    unchanged: the current frame, its goal distance and its future path are the same.
    """
    out = context.copy()
    out[max(len(out) - 1 - frames, 0) : -1] = out[-1]
    return out


class ViNTDataset(Dataset):
    """Samples over every (trajectory, t >= context_size) pair of the given folders.

    ``start_samples`` (copies, 0 = none) adds t = 0 .. context_size - 1 of every trajectory that
    begins at its episode's start (`starts_at_episode_start`), the context padded with frame 0 as
    `VintPlanner` pads it before it has seen context + 1 frames. Why: without them the first
    1.25 s of a flight, where the vehicle often has to turn hardest (the path can leave the
    start 80 degrees off the start heading), is a context training never showed; a third of
    the validation crashes happen in the first 3 s. With 1 or 4 copies the take-off turns
    improved only a little (model card), so the shipped configs keep 0. They are appended
    after the other samples, so those stay exactly as before.

    Items are dicts of tensors: ``obs_img`` [3*(C+1), 64, 85], ``goal_img`` [3, 64, 85] (both
    as `preprocess` makes them, ready for `ViNT.forward`), ``dist_label`` [] float,
    ``action_label`` [len_traj_pred, 4] float, ``action_mask`` [] float (0 for negatives), and
    ``obs_ids`` [C+1] int64: the context frames' indices into `frame_paths()` (for training
    with a cache of frozen-encoder features). With ``context_images=False`` the context images
    are not decoded at all and ``obs_img`` holds only the current frame [3, 64, 85].
    ``p_static_context`` is the share of samples whose context is `hovered_context`.

    ``p_flip`` is the share of samples mirrored left-right: every image (context, current,
    goal) flipped and the labels mirrored (`mirror_waypoints`). Why: lateral errors are what
    most closed-loop failures are made of and the layouts have no left or right bias, so a
    mirrored sample is as real as any; the deploy code's mirror averaging (a test-time
    flip) gained most where the model turns wrong. A flipped sample's ``obs_ids`` are offset by
    `frame_count`: a feature cache then holds the flipped frames' features after the others'.
    """

    def __init__(
        self,
        roots: Path | list[Path],
        context_size: int = 5,
        len_traj_pred: int = 5,
        min_dist: int = 0,
        max_dist: int = 20,
        p_negative: float = 0.05,
        negative_distance: float = 20.0,
        waypoint_spacing_m: float | None = None,
        seed: int = 0,
        context_images: bool = True,
        p_static_context: float = 0.0,
        start_samples: int = 0,
        p_flip: float = 0.0,
    ) -> None:
        folders = find_trajectories(roots)
        if not folders:
            raise FileNotFoundError(f"no <traj>/traj_data.pkl under {roots}")
        if not 0 <= min_dist <= max_dist:
            raise ValueError("need 0 <= min_dist <= max_dist")
        if not 0.0 <= p_static_context <= 1.0:
            raise ValueError(f"p_static_context must be in [0, 1], got {p_static_context}")
        if not 0.0 <= p_flip <= 1.0:
            raise ValueError(f"p_flip must be in [0, 1], got {p_flip}")
        if start_samples < 0:
            raise ValueError(f"start_samples must be >= 0 copies, got {start_samples}")
        first_root = _as_list(roots)[0]
        self.waypoint_spacing_m = waypoint_spacing_m or waypoint_spacing_from(Path(first_root))
        self.context_size, self.len_traj_pred = context_size, len_traj_pred
        self.min_dist, self.max_dist = min_dist, max_dist
        self.p_negative, self.negative_distance = p_negative, negative_distance
        self.seed, self.epoch = seed, 0
        self.context_images = context_images
        self.p_static_context = p_static_context
        self.p_flip = p_flip
        self.frame_cache: torch.Tensor | None = None
        self.trajectories = [_Trajectory(f, *load_traj_data(f / "traj_data.pkl")) for f in folders]
        lengths = [len(tr) for tr in self.trajectories]
        self.frame_offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        self.frame_count = int(sum(lengths))
        self.index = [
            (k, t)
            for k, tr in enumerate(self.trajectories)
            for t in range(context_size, len(tr) - min_dist)
        ]
        if not self.index:
            raise ValueError(f"trajectories are all shorter than context_size + 1 = {context_size}")
        self.start_sample_count = 0
        if start_samples:
            from_start = {Path(r): starts_at_episode_start(Path(r)) for r in _as_list(roots)}
            starts = [
                (k, t)
                for k, tr in enumerate(self.trajectories)
                if from_start.get(tr.folder.parent, False)
                for t in range(min(context_size, len(tr) - min_dist))
            ]
            self.index += starts * int(start_samples)  # copies draw their own goals
            self.start_sample_count = len(starts) * int(start_samples)

    def set_epoch(self, epoch: int) -> None:
        """Fresh goal / negative draws per epoch (call it as for a DistributedSampler)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.index)

    def frame_paths(self) -> list[Path]:
        """Every frame of every trajectory, in the order `obs_ids` index."""
        return [tr.folder / f"{i}.jpg" for tr in self.trajectories for i in range(len(tr))]

    def load_frames_into_memory(self, chunk: int = 256) -> torch.Tensor:
        """Decode every frame once and serve samples from memory from then on (uint8
        [N, 3, 64, 85] in `frame_paths()` order, `models.planner.vint.resize_frames`' format):
        decoding JPEGs per sample took about 70 ms of a 475 ms training step on 2 cores.
        Returns the frames (the trainer encodes them for its feature cache)."""
        paths = self.frame_paths()
        width, height = IMAGE_SIZE_WH
        frames = torch.empty((len(paths), 3, height, width), dtype=torch.uint8)
        for start in range(0, len(paths), chunk):
            batch = resize_frames(decode_frames(paths[start : start + chunk]))
            frames[start : start + len(batch)] = batch
        self.frame_cache = frames
        return frames

    def _frames(self, k: int, indices: list[int]) -> torch.Tensor:
        """Preprocessed frames `indices` of trajectory `k`."""
        if self.frame_cache is not None:
            return normalize_frames(self.frame_cache[self.frame_offsets[k] + np.asarray(indices)])
        folder = self.trajectories[k].folder
        return preprocess(decode_frames([folder / f"{i}.jpg" for i in indices]))

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        k, t = self.index[i]
        traj = self.trajectories[k]
        rng = np.random.default_rng([self.seed, self.epoch, i])
        negative = len(self.trajectories) > 1 and rng.random() < self.p_negative
        if negative:
            goal_k = int(rng.integers(len(self.trajectories) - 1))
            goal_k += goal_k >= k
            goal_t = int(rng.integers(len(self.trajectories[goal_k])))
            dist = self.negative_distance
        else:
            goal_k = k
            d = int(rng.integers(self.min_dist, min(self.max_dist, len(traj) - 1 - t) + 1))
            goal_t, dist = t + d, float(d)
        # Clipped at 0: a start sample's context is padded with frame 0 (as VintPlanner pads).
        context = np.maximum(np.arange(t - self.context_size, t + 1), 0)
        # Drawn last, so samples without it are the same as before it existed.
        if self.context_size and rng.random() < self.p_static_context:
            context = hovered_context(context, int(rng.integers(1, self.context_size + 1)))
        flip = self.p_flip > 0 and rng.random() < self.p_flip  # drawn last, as above
        obs = self._frames(k, list(context) if self.context_images else [t])
        goal = self._frames(goal_k, [goal_t])[0]
        actions = action_label(
            traj.positions, traj.yaws, t, self.len_traj_pred, self.waypoint_spacing_m
        )
        if flip:
            obs, goal, actions = obs.flip(-1), goal.flip(-1), mirror_waypoints(actions)
        obs_ids = self.frame_offsets[k] + np.array(context) + (self.frame_count if flip else 0)
        return {
            "obs_img": obs.reshape(-1, *obs.shape[-2:]),
            "goal_img": goal,
            "dist_label": torch.tensor(dist, dtype=torch.float32),
            "action_label": torch.as_tensor(actions, dtype=torch.float32),
            "action_mask": torch.tensor(0.0 if negative else 1.0),
            "obs_ids": torch.as_tensor(obs_ids, dtype=torch.int64),
        }
