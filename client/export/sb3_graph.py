"""An SB3 policy's deterministic action path as one torch module with explicit state: `PolicyGraph`.

Its ONNX inputs are one per observation port (what the environment gives: one frame, channels
where the environment has them), then one per frame history, then the LSTM's hidden and cell
state for a recurrent policy; its outputs are the action (or a discrete action's scores) and then
the next value of every state, in the same order. Inside, as SB3 runs it:

1. a frame history shifts the new observation in (VecFrameStack: drop the oldest frame, append
   the newest) and is returned as the next history;
2. an image is transposed to channels first where SB3's VecTransposeImage did it;
3. preprocessing as `preprocess_obs` (float, images / 255 under normalize_images, one-hot for
   discrete observations) and VecNormalize's statistics (client/export/graph.py);
4. the features extractor (flatten, NatureCNN, combined, or the user's own, traced);
5. RecurrentPPO: one step of the actor's LSTM from the given state;
6. the head (client/export/sb3_algorithms.py), then the action as `predict` returns it: a Box
   rescaled or clipped to its bounds, MultiDiscrete / MultiBinary chosen in the graph, Discrete
   scores left for `transform = "argmax"`.

The runner (manifests/policy_runner.py) carries every state from one call to the next and sets
it back to zeros at the start of an episode: exactly what VecFrameStack and RecurrentPPO's
`episode_start` do.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from agentpkg.client.export.graph import ActionBounds, Choices, Normalise, Preprocess
from agentpkg.client.export.observed import Observed
from agentpkg.client.export.sb3_algorithms import Algorithm


@dataclass
class StateTensor:
    """A state the graph carries: its port (a manifest [[ports]] table), ONNX input and output names."""

    port: dict
    input: str
    output: str


@dataclass
class GraphIO:
    """The ONNX names, in the module's argument and return order."""

    inputs: list[str]
    output: str
    states: list[StateTensor] = field(default_factory=list)

    @property
    def outputs(self) -> list[str]:
        return [self.output, *(s.output for s in self.states)]


def early_normalised(vecnorm, observed: list[Observed]) -> set[str]:
    """The stacked ports whose VecNormalize statistics are of one frame: normalised before stacking."""
    if vecnorm is None or not vecnorm.norm_obs:
        return set()
    found = set()
    for o in observed:
        rms = vecnorm.obs_rms if o.key is None else vecnorm.obs_rms.get(o.key)
        if o.frames > 1 and rms is not None and tuple(np.shape(rms.mean)) == o.port_shape:
            found.add(o.name)
    return found


def _normaliser(vecnorm, key: str | None) -> Normalise | None:
    if vecnorm is None or not vecnorm.norm_obs:
        return None
    rms = vecnorm.obs_rms if key is None else vecnorm.obs_rms.get(key) if key in (vecnorm.norm_obs_keys or []) else None
    return None if rms is None else Normalise(rms.mean, rms.var, vecnorm.epsilon, vecnorm.clip_obs)


class PolicyGraph(nn.Module):
    """See the module docstring; `forward(*observations, *histories, [h, c]) -> (action, *next states)`."""

    def __init__(self, model, algorithm: Algorithm, actor, observed: list[Observed], vecnorm, early: set[str]):
        super().__init__()
        policy = model.policy
        self.policy = policy  # registered so that .eval() reaches every layer the path uses
        self.observed = observed
        self.single = observed[0].key is None
        self.actor = actor
        normalize_images = bool(getattr(policy, "normalize_images", True))
        # `early`: ports whose VecNormalize statistics are of one frame (VecFrameStack wrapped VecNormalize,
        # as RL Zoo does): normalised before they are stacked, the rest after
        self.early = nn.ModuleDict({o.name: norm for o in observed
                                    if o.name in early and (norm := _normaliser(vecnorm, o.key)) is not None})
        self.pre = nn.ModuleDict({o.name: Preprocess(o.model_space, None if o.name in early
                                                     else _normaliser(vecnorm, o.key), normalize_images)
                                  for o in observed})
        self.lstm = policy.lstm_actor if algorithm.recurrent else None
        act_space = model.action_space
        self.out = (ActionBounds(act_space, actor.squashed) if isinstance(act_space, spaces.Box)
                    else Choices(act_space) if isinstance(act_space, (spaces.MultiDiscrete, spaces.MultiBinary))
                    else None)

    def forward(self, *tensors: torch.Tensor):
        count = len(self.observed)
        rest = list(tensors[count:])
        seen, histories = {}, []
        for o, x in zip(self.observed, tensors[:count]):
            if o.name in self.early:
                x = self.early[o.name](x.float())
            if o.frames > 1:
                history, dim, size = rest.pop(0), o.axis + 1, o.port_shape[o.axis]
                x = torch.cat([history.narrow(dim, size, size * (o.frames - 1)), x], dim=dim)
                histories.append(x)
            if o.transpose:
                x = x.permute(0, 3, 1, 2)
            seen[o.key] = self.pre[o.name](x)
        features = self.actor.extractor(seen[None] if self.single else seen)
        states: list[torch.Tensor] = []
        if self.lstm is not None:
            features, states = lstm_step(self.lstm, features, *rest)
        out = self.actor.head(features)
        return (out if self.out is None else self.out(out), *histories, *states)


def lstm_step(lstm: nn.LSTM, x: torch.Tensor, hidden: torch.Tensor, cell: torch.Tensor):
    """One step of `lstm` from states [B, layers, H], written out in plain operators (MatMul, Sigmoid, Tanh):
    the verifier's allow-list keeps ONNX's LSTM operator (a loop inside one node) out. torch's gate order
    is input, forget, cell, output."""
    hiddens, cells = [], []
    for layer in range(lstm.num_layers):
        h, c = hidden[:, layer], cell[:, layer]
        gates = (x @ getattr(lstm, f"weight_ih_l{layer}").t() + h @ getattr(lstm, f"weight_hh_l{layer}").t()
                 + getattr(lstm, f"bias_ih_l{layer}") + getattr(lstm, f"bias_hh_l{layer}"))
        i, f, g, o = gates.chunk(4, dim=1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        x = h = torch.sigmoid(o) * torch.tanh(c)
        hiddens.append(h)
        cells.append(c)
    return x, [torch.stack(hiddens, dim=1), torch.stack(cells, dim=1)]


def graph_io(observed: list[Observed], inputs: list[dict], output: str, model, algorithm: Algorithm,
             early: set[str]) -> GraphIO:
    """The ONNX names and the state ports of a PolicyGraph over these observation ports."""
    states = []
    for o in observed:
        if o.frames > 1:
            dtype = "float32" if o.name in early else str(np.dtype(o.port_space.dtype))
            port = {"name": f"{o.name}_history", "role": "state", "type": "observation_history",
                    "shape": o.stacked_shape, "dtype": dtype, "unit": "1", "stacks": o.name, "frames": o.frames,
                    "axis": o.axis, "description": f"the last {o.frames} values of '{o.name}' (VecFrameStack), "
                                                   "newest last"}
            states.append(StateTensor(port, f"{o.name}_history_in", f"{o.name}_history_out"))
    if algorithm.recurrent:
        lstm = model.policy.lstm_actor
        shape = [int(lstm.num_layers), int(lstm.hidden_size)]
        for part in ("hidden", "cell"):
            port = {"name": f"lstm_{part}", "role": "state", "type": "recurrent_state", "shape": shape,
                    "dtype": "float32", "unit": "1", "description": f"the actor LSTM's {part} state, per layer"}
            states.append(StateTensor(port, f"lstm_{part}_in", f"lstm_{part}_out"))
    return GraphIO([i["name"] for i in inputs], output, states)
