"""Making an agent folder from a trained model: `export_sb3` (a Stable-Baselines3 zip) and `export_torch`.

The exporters trace the model's deterministic action path to ONNX with observation preprocessing,
normalisation and action squashing / rescaling folded into the graph, check parity with the
original model on sampled observations, and write `agent.toml`, `policy.onnx` and `README.md` that
pass `agentpkg verify`. torch and stable-baselines3 are imported only when an exporter runs, so the
core CLI never needs them; `scaffold` (the commented manifest text and the card) needs neither.
"""
from __future__ import annotations

from agentpkg.client.export.base import TRAIN_EXTRA, ExportError, ExportResult, require

__all__ = ["TRAIN_EXTRA", "ExportError", "ExportResult", "export_sb3", "export_torch", "require"]


def export_sb3(model_path, out_dir, **options) -> ExportResult:
    """A Stable-Baselines3 model zip -> an agent folder. See `client.export.sb3.export_sb3`."""
    from agentpkg.client.export.sb3 import export_sb3 as run

    return run(model_path, out_dir, **options)


def export_torch(module_or_torchscript_path, out_dir, **options) -> ExportResult:
    """A torch.nn.Module or a TorchScript file -> an agent folder. See `client.export.torch_module`."""
    from agentpkg.client.export.torch_module import export_torch as run

    return run(module_or_torchscript_path, out_dir, **options)
