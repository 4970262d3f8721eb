"""The shipped high_stacking package: its manifest, its ONNX graph and what it does, via onnxruntime only."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from typer.testing import CliRunner

from agentpkg.agents.grid_package import onnx_q_function
from agentpkg.agents.high_stacking.evaluate import evaluate
from agentpkg.client.cli.app import _register, app
from agentpkg.manifests.manifest import load_manifest
from agentpkg.runtime.tasks.stacking import grid

AGENT = Path(__file__).resolve().parents[1] / "agents" / "high_stacking"


def test_shipped_manifest_declares_the_grid_ports():
    manifest = load_manifest(AGENT)
    occupancy = manifest.port("occupancy")
    assert occupancy.shape == [3, 3, 3, 3] and occupancy.channels == list(grid.CHANNELS)
    assert manifest.action_port.labels == grid.action_labels()
    assert manifest.training.config == "default" and manifest.training.steps > 0


def test_shipped_onnx_takes_obs_and_returns_q_with_a_dynamic_batch():
    model = onnx.load(str(AGENT / "policy.onnx"))
    assert [i.name for i in model.graph.input] == ["obs"] and [o.name for o in model.graph.output] == ["q"]
    assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) >= 17
    q = onnx_q_function(str(AGENT / "policy.onnx"))(np.zeros((5, 3, 3, 3, 3), dtype=np.float32))
    assert q.shape == (5, 29)


def test_shipped_policy_solves_50_fixed_starts_near_optimally():
    starts = grid.standard_starts()[::15][:50]
    result = evaluate(onnx_q_function(str(AGENT / "policy.onnx")), starts)
    assert result["episodes"] == 50
    assert result["success_rate"] == 1.0
    assert result["plan_length_ratio"] <= 1.05


def test_shipped_manifest_figures_come_from_the_training_run():
    import json

    metrics = json.loads((AGENT / "metrics.json").read_text())
    manifest = load_manifest(AGENT)
    success = next(e for e in manifest.evaluation if e.metric == "success_rate")
    assert success.value == pytest.approx(metrics["evaluation"]["success_rate"])
    assert manifest.training.steps == metrics["steps"]


def test_shipped_weights_are_the_ones_after_the_dqn_phase():
    import json

    metrics = json.loads((AGENT / "metrics.json").read_text())
    assert metrics["steps"] > 0 and metrics["dqn_updates"] > 0 and metrics["config"]["demo_margin_weight"] > 0
    assert metrics["shipped_step"] == metrics["steps"] == metrics["curve"][-1]["steps"]
    assert metrics["curve"][-1]["success_rate"] == metrics["evaluation"]["success_rate"] == 1.0


def test_shipped_package_passes_agentpkg_verify():
    _register()
    result = CliRunner().invoke(app, ["verify", str(AGENT)])
    assert result.exit_code == 0, result.output
    assert "ok high_stacking" in result.output
