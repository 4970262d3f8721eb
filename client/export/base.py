"""What every exporter shares: the result it returns, its error and the import of torch / SB3 it needs."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agentpkg.manifests.errors import AgentpkgError

TRAIN_EXTRA = "pip install 'agentpkg[train]'"


class ExportError(AgentpkgError):
    """A model the exporter cannot turn into an agent (unsupported algorithm, failed parity...)."""

    code = "export_failed"
    status = 422


@dataclass
class ExportResult:
    folder: Path
    manifest_path: Path
    policy_path: Path
    card_path: Path
    name: str
    version: str
    algorithm: str
    parity_samples: int
    max_abs_diff: float
    near_ties: int = 0
    mismatches: int = 0  # discrete actions: how many differ from the model's (near-ties aside)
    discrete: bool = False  # whole-number actions: parity counts differing actions, not |difference|
    onnx_ops: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"folder": str(self.folder), "manifest": str(self.manifest_path), "policy": str(self.policy_path),
                "card": str(self.card_path), "name": self.name, "version": self.version,
                "algorithm": self.algorithm, "parity_samples": self.parity_samples,
                "max_abs_diff": self.max_abs_diff, "near_ties": self.near_ties,
                "differing_actions": self.mismatches, "discrete": self.discrete,
                "onnx_ops": self.onnx_ops, "warnings": self.warnings}


def require(module: str) -> Any:
    """Imports torch / stable_baselines3 for an exporter, or says how to install them."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ExportError(f"exporting a model needs {module.split('.')[0]}, which is not installed",
                          hint=f"Install the training extras: {TRAIN_EXTRA}") from None
