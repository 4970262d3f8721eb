"""high_arrange's Q-network view: high_stacking's end-effector-centred window plus derived channels.

Any goal of three cells is possible here, so what matters at a cell is how cube and goal relate:
in a 5x5x5 window around the EE (which covers the whole 3x3x3 grid from any EE cell) the extractor
shows "goal cell filled", "goal cell empty" and "cube off the goal" (together they hold the cubes
and goal windows, in the terms the task is decided in), an inside-the-grid mask, a holding flag and
the count of filled goal cells. All are fixed ops on the
raw observation inside the graph, so the ONNX takes obs [B,3,3,3,3] -> q [B,29] like high_stacking.
"""
from __future__ import annotations

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from agentpkg.agents.high_stacking.network import OFFSETS, _window_tables

WINDOW = len(OFFSETS)


class ArrangeExtractor(BaseFeaturesExtractor):
    """obs (B,3,3,3,3) -> [filled, empty goal, misplaced, inside] x 125, holding, filled/3."""

    def __init__(self, observation_space: spaces.Box):
        super().__init__(observation_space, features_dim=4 * WINDOW + 2)
        index, inside = _window_tables()
        self.register_buffer("index", torch.as_tensor(index), persistent=False)
        self.register_buffer("inside", torch.as_tensor(inside), persistent=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        flat = obs.reshape(-1, 3, 27)
        ee = torch.argmax(flat[:, 1, :], dim=1)
        window, inside = self.index[ee], self.inside[ee]
        cubes = torch.gather(flat[:, 0, :], 1, window) * inside
        goal = torch.gather(flat[:, 2, :], 1, window) * inside
        filled = cubes * goal
        holding = (3.0 - flat[:, 0, :].sum(dim=1, keepdim=True)).clamp(0.0, 1.0)
        count = (flat[:, 0, :] * flat[:, 2, :]).sum(dim=1, keepdim=True) / 3.0
        return torch.cat([filled, goal - filled, cubes - filled, inside, holding, count], dim=1)
