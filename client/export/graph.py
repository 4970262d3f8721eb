"""The torch side of an export: observation preprocessing as graph-friendly modules, and `to_onnx`.

SB3's own `preprocess_obs` one-hot encodes with `F.one_hot`, which exports to the ONNX `OneHot`
operator; here the same encoding is a comparison with a constant range (`Equal` + `Cast`), and a
VecNormalize's mean / var / clip are constants (`Sub`, `Div`, `Clip`). The traced graph is the
model's deterministic action path with these folded in, exported with `torch.onnx.export(...,
dynamo=False)` at opset 17 with a dynamic batch axis on every input and on the output.
"""
from __future__ import annotations

import io
import warnings
from typing import cast

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

OPSET = 17


class Normalise(nn.Module):
    """VecNormalize's observation normalisation: clip((x - mean) / sqrt(var + eps), -clip, clip)."""

    mean: torch.Tensor  # buffers (register_buffer): constants in the graph
    std: torch.Tensor

    def __init__(self, mean: np.ndarray, var: np.ndarray, epsilon: float, clip: float):
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean, dtype=np.float32)))
        std = np.sqrt(np.asarray(var, dtype=np.float64) + epsilon).astype(np.float32)
        self.register_buffer("std", torch.as_tensor(std))
        self.clip = float(clip)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp((x - self.mean) / self.std, -self.clip, self.clip)


class Preprocess(nn.Module):
    """One observation (port) -> the float tensor SB3's network sees, as `preprocess_obs` makes it."""

    classes: torch.Tensor  # a buffer, for Discrete and MultiDiscrete spaces

    def __init__(self, space: object, normalise: Normalise | None = None, normalize_images: bool = True):
        super().__init__()
        from stable_baselines3.common.preprocessing import is_image_space

        self.kind = type(space).__name__
        self.normalise = normalise
        # SB3's preprocess_obs: an image space (uint8, bounds 0..255) is scaled to [0, 1] under normalize_images
        self.image_scale = bool(normalize_images and isinstance(space, spaces.Box)
                                and is_image_space(space, check_channels=False))
        if isinstance(space, spaces.Discrete):
            self.register_buffer("classes", torch.arange(int(space.n), dtype=torch.int64))
        elif isinstance(space, spaces.MultiDiscrete):
            self.sizes = [int(n) for n in space.nvec]
            self.register_buffer("classes", torch.arange(max(self.sizes), dtype=torch.int64))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.kind == "Discrete":
            # [B, 1] int64 -> [B, n] one-hot; an index outside [0, n) encodes as all zeros
            return (x.reshape(-1, 1) == self.classes).float()
        if self.kind == "MultiDiscrete":
            x = x.long()  # truncates like SB3's obs.long()
            parts = [(x[:, i:i + 1] == self.classes[:n]).float() for i, n in enumerate(self.sizes)]
            return torch.cat(parts, dim=1)
        x = x.float()
        if self.image_scale:
            x = x / 255.0
        return x if self.normalise is None else self.normalise(x)


class Choices(nn.Module):
    """What `predict` does to the logits of a MultiDiscrete action (the best of each element's choices) or a
    MultiBinary one (1 where the Bernoulli's probability is over 0.5, i.e. its logit over 0): int64 actions."""

    def __init__(self, space: spaces.MultiDiscrete | spaces.MultiBinary):
        super().__init__()
        self.sizes = [int(n) for n in space.nvec] if isinstance(space, spaces.MultiDiscrete) else None

    def forward(self, logits: torch.Tensor) -> torch.Tensor:
        if self.sizes is None:
            return (logits > 0).long()
        return torch.stack([part.argmax(dim=1) for part in torch.split(logits, self.sizes, dim=1)], dim=1)


class ActionBounds(nn.Module):
    """What `predict` does to a Box action: tanh-squashed -> rescaled to [low, high]; otherwise clipped."""

    low: torch.Tensor  # buffers
    high: torch.Tensor
    half_range: torch.Tensor

    def __init__(self, space: spaces.Box, squashed: bool):
        super().__init__()
        self.squashed = squashed
        self.shape = tuple(int(d) for d in space.shape)
        low, high = (np.broadcast_to(np.asarray(b, dtype=np.float32), self.shape).copy() for b in (space.low, space.high))
        self.register_buffer("low", torch.as_tensor(low))
        self.register_buffer("high", torch.as_tensor(high))
        self.register_buffer("half_range", torch.as_tensor((0.5 * (high.astype(np.float64) - low)).astype(np.float32)))

    def forward(self, a: torch.Tensor) -> torch.Tensor:
        if len(self.shape) > 1:  # the network's flat action -> the space's shape (a constant Reshape)
            a = a.reshape(-1, *self.shape)
        if self.squashed:
            # SB3's unscale_action; float rounding can overshoot a bound by an ulp, so clip as well: the
            # output then never leaves the action port's declared range
            a = self.low + (a + 1.0) * self.half_range
        # np.clip(a, low, high) is minimum(maximum(a, low), high): the same, element for element
        return torch.minimum(torch.maximum(a, self.low), self.high)


TORCH_DTYPES = {"float32": torch.float32, "float64": torch.float64, "int64": torch.int64, "int32": torch.int32,
                "uint8": torch.uint8, "uint16": torch.uint16}


def example_input(port: dict, batch: int = 2) -> torch.Tensor:
    return torch.zeros((batch, *port["shape"]), dtype=TORCH_DTYPES[port["dtype"]])


def to_onnx(module: nn.Module, inputs: list[tuple[str, torch.Tensor]], output: str | list[str],
            output_shape: list[int] | list[list[int]] | None = None) -> bytes:
    """The traced module as ONNX bytes: opset 17, dynamic batch on every input and every output.

    `output` names the module's output, or its outputs in order (the action, then recurrent states);
    `output_shape` (without batch; one per output) is written into the graph's outputs where the
    exporter left symbolic names for fixed sizes (it does after a Reshape to a multi-dimensional action).
    """
    module.eval()
    outputs = [output] if isinstance(output, str) else list(output)
    shapes: list[list[int]] | None = None
    if output_shape is not None:
        shapes = [cast(list[int], output_shape)] if isinstance(output, str) else cast(list[list[int]], output_shape)
    names = [name for name, _ in inputs]
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer chatter about Python values becoming constants
        torch.onnx.export(
            # torch annotates `f` as a path; the TorchScript exporter (dynamo=False) writes a file object too
            module, tuple(t for _, t in inputs), buffer,  # type: ignore[arg-type]
            input_names=names, output_names=outputs,
            dynamic_axes={n: {0: "batch"} for n in [*names, *outputs]}, opset_version=OPSET,
            do_constant_folding=True, dynamo=False,
        )
    if shapes is None:
        return buffer.getvalue()
    import onnx

    model = onnx.load_model_from_string(buffer.getvalue())
    fixed = dict(zip(outputs, shapes))
    for info in model.graph.output:
        if info.name in fixed:
            dims = info.type.tensor_type.shape.dim
            if len(dims) == len(fixed[info.name]) + 1:
                for dim, size in zip(list(dims)[1:], fixed[info.name]):
                    dim.Clear()
                    dim.dim_value = int(size)
    return model.SerializeToString()


def onnx_ops(model_bytes: bytes) -> list[str]:
    import onnx

    return sorted({node.op_type for node in onnx.load_model_from_string(model_bytes).graph.node})
