"""Step-wise ViNT inference with a cache of observation encodings.

ViNT encodes each of its 6 context frames independently, so a frame's token never changes once
computed: the planner keeps the latest tokens in a deque and per step runs the observation
encoder on the newest frame only, the fusion encoder on (newest frame, goal), and the small
transformer head. `use_cache=False` keeps frames instead and runs the full forward every step
(for benchmarks and for checking the cache gives the same answer).

Until context+1 frames have been seen, the context is padded by repeating the oldest frame
(upstream's deploy code instead waits for a full queue before planning).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from models.planner.vint import ViNT, preprocess

_threads_set: int | None = None


@dataclass(frozen=True)
class PlannerOutput:
    """One plan: temporal distance to the goal (steps) and waypoints [5, (x, y, cos, sin)].

    x forward, y left, in units of the training waypoint spacing (scale by v_max / f_c).
    """

    distance: float
    waypoints: np.ndarray


class VintPlanner:
    """Feed camera frames one at a time; get a distance and 5 waypoints towards the goal."""

    def __init__(
        self,
        model: ViNT,
        context_size: int = 5,
        device: str = "cpu",
        threads: int = 2,
        use_cache: bool = True,
    ) -> None:
        if context_size != model.context_size:
            raise ValueError(f"context_size {context_size} != model's {model.context_size}")
        global _threads_set
        if _threads_set != threads:  # process-wide setting; set once, not per step
            torch.set_num_threads(threads)
            _threads_set = threads
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.context_size = context_size
        self.use_cache = use_cache
        self._context: deque[torch.Tensor] = deque(maxlen=context_size + 1)
        self._goal: torch.Tensor | None = None

    def reset(self) -> None:
        """Forget the context (new episode); the goal stays."""
        self._context.clear()

    def set_goal(self, image_uint8: np.ndarray) -> None:
        """RGB uint8 goal image [H, W, 3]; any size, preprocessed like frames."""
        self._goal = preprocess(image_uint8).to(self.device)

    @torch.inference_mode()
    def step(self, frame_uint8: np.ndarray) -> PlannerOutput:
        """Add the newest RGB uint8 frame [H, W, 3] and plan towards the goal."""
        if self._goal is None:
            raise RuntimeError("set_goal() before step()")
        frame = preprocess(frame_uint8).to(self.device)
        self._context.append(self.model.encode_obs(frame)[0] if self.use_cache else frame[0])
        items = list(self._context)
        items = [items[0]] * (self.context_size + 1 - len(items)) + items
        if self.use_cache:
            goal_token = self.model.encode_goal(frame, self._goal)
            dist, actions = self.model.decode(torch.stack(items).unsqueeze(0), goal_token)
        else:
            obs = torch.cat(items, dim=0).unsqueeze(0)
            dist, actions = self.model(obs, self._goal)
        return PlannerOutput(
            distance=float(dist[0, 0]), waypoints=actions[0].cpu().numpy().astype(np.float64)
        )
