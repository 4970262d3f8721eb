"""The high-level Q-network's end-effector-centred view, and ONNX export of an SB3 DQN's Q-network.

Measured on this task: a flat MLP on the raw grids does not learn this task in reasonable time, an
end-effector-centred view does. The view is built INSIDE the network from fixed ops (argmax to find
the EE, a gather with a constant index table), so the ONNX still takes the raw observation
obs [B,3,3,3,3] and returns q [B,29], and the runtime needs no feature code of its own.
"""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

CELLS = [(r, c, h) for r in range(3) for c in range(3) for h in range(3)]
OFFSETS = list(itertools.product(range(-2, 3), repeat=3))  # 5x5x5 window around the EE


def _window_tables() -> tuple[np.ndarray, np.ndarray]:
    """For each EE cell p and window offset o: the flat cell index seen there (0 when outside) and
    whether it is inside the grid."""
    index = np.zeros((27, len(OFFSETS)), dtype=np.int64)
    inside = np.zeros((27, len(OFFSETS)), dtype=np.float32)
    for p, (r, c, h) in enumerate(CELLS):
        for o, (dr, dc, dh) in enumerate(OFFSETS):
            cell = (r + dr, c + dc, h + dh)
            if all(0 <= x < 3 for x in cell):
                index[p, o] = 9 * cell[0] + 3 * cell[1] + cell[2]
                inside[p, o] = 1.0
    return index, inside


class EECentredExtractor(BaseFeaturesExtractor):
    """obs (B,3,3,3,3) -> [cubes 5x5x5, goal 5x5x5, inside mask 5x5x5, holding] around the EE.

    The EE channel itself is left out: centred, it is always the middle cell. Holding is 1 when
    the cubes channel shows two cubes (the env hides the held one).
    """

    def __init__(self, observation_space: spaces.Box):
        super().__init__(observation_space, features_dim=3 * len(OFFSETS) + 1)
        index, inside = _window_tables()
        self.register_buffer("index", torch.as_tensor(index), persistent=False)
        self.register_buffer("inside", torch.as_tensor(inside), persistent=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        # Constant shapes and no padding (outside cells read cell 0, then the mask zeroes them):
        # every dynamic-shape op becomes extra ONNX nodes, and at batch 1 node overhead is most
        # of the decision latency.
        flat = obs.reshape(-1, 3, 27)
        ee = torch.argmax(flat[:, 1, :], dim=1)  # (B,)
        window, inside = self.index[ee], self.inside[ee]  # (B, 125) each
        cubes = torch.gather(flat[:, 0, :], 1, window) * inside
        goal = torch.gather(flat[:, 2, :], 1, window) * inside
        holding = (3.0 - flat[:, 0, :].sum(dim=1, keepdim=True)).clamp(0.0, 1.0)
        return torch.cat([cubes, goal, inside, holding], dim=1)


class QOnly(nn.Module):
    """Wraps an SB3 QNetwork so the exported graph is exactly obs -> q."""

    def __init__(self, q_net: nn.Module):
        super().__init__()
        self.q_net = q_net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.q_net(obs)


def export_onnx(q_net: nn.Module, path: str | Path, opset: int = 17) -> None:
    """Export obs float32 [B,3,3,3,3] -> q float32 [B,29] with a dynamic batch axis."""
    module = QOnly(q_net).eval()
    dummy = torch.zeros((1, 3, 3, 3, 3), dtype=torch.float32)
    dummy[0, 1, 1, 1, 2] = 1.0
    with torch.no_grad():
        torch.onnx.export(
            module,
            (dummy,),
            str(path),
            input_names=["obs"],
            output_names=["q"],
            dynamic_axes={"obs": {0: "batch"}, "q": {0: "batch"}},
            opset_version=opset,
            dynamo=False,
        )
