"""high_arrange's reward-only recipe: a seconds-long real training run, its export and manifest, the
no-planner rule (checked on the import graph while training runs), and the shipped policy."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from agentpkg.agents.grid_package import onnx_q_function
from agentpkg.agents.high_arrange import learn, train
from agentpkg.agents.high_arrange.vecenv import greedy_rollout, start_arrays
from agentpkg.manifests.manifest import load_manifest
from agentpkg.runtime.tasks.stacking import grid

ROOT = Path(__file__).resolve().parents[1]
AGENT = ROOT / "agents" / "high_arrange"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("arrange_smoke")
    assert train.main(["--smoke", "--out", str(out)]) == 0
    return out, json.loads((out / "metrics.json").read_text(encoding="utf-8"))


def test_smoke_run_writes_policy_manifest_card_and_curve(smoke):
    out, metrics = smoke
    manifest = load_manifest(out)
    assert manifest.name == "high_arrange" and manifest.version == train.VERSION and manifest.level == "high"
    assert manifest.training.method == "reward"
    assert manifest.training.steps == metrics["steps"] > 0 and manifest.training.config == "smoke"
    assert metrics["gradient_steps"] > 0 and metrics["curve"][-1]["steps"] == metrics["steps"]
    success = next(e for e in manifest.evaluation if e.metric == "success_rate")
    assert success.episodes == len(grid.arrange_starts()[::50]) and success.value == metrics["evaluation"]["success_rate"]
    assert set(success.details) == set(grid.SHAPES)
    for name in manifest.packed_files():
        assert (out / name).is_file(), name
    card = (out / "README.md").read_text(encoding="utf-8")
    assert card.splitlines()[2].startswith("**Learned from: reward alone.**")
    assert "Start curriculum" in card and "No hindsight relabelling" in card


def test_a_smoke_run_from_every_stable_placement_claims_the_table_starts_and_says_the_rest(tmp_path):
    assert train.main(["--smoke", "--starts", "any", "--out", str(tmp_path)]) == 0
    manifest = load_manifest(tmp_path)
    claimed, every = [e for e in manifest.evaluation if e.metric == "success_rate"]
    assert claimed.evaluator == "grid_arrange_starts" and claimed.episodes == len(grid.arrange_starts()[::50])
    assert every.evaluator is None and every.episodes == len(grid.any_starts()[::50]) == 542
    assert "stacked cubes included" in every.where


def test_high_arrange_has_high_stacking_ports():
    """A stack swaps one for the other in one line: same ports (types, shapes, units), rate, policy IO."""
    arrange, stacking = load_manifest(AGENT), load_manifest(ROOT / "agents" / "high_stacking")
    keep = ("name", "role", "type", "shape", "dtype", "unit", "frame", "range", "channels", "n", "labels")
    assert [p.model_dump(include=set(keep)) for p in arrange.ports] == [p.model_dump(include=set(keep)) for p in stacking.ports]
    assert arrange.rate == stacking.rate
    assert arrange.policy.model_dump(exclude={"file"}) == stacking.policy.model_dump(exclude={"file"})


def test_exported_onnx_matches_torch_on_random_observations(tmp_path):
    cfg = train.CONFIGS["smoke"]
    env = learn.ArrangeVecEnv(grid.arrange_starts()[::50], n_envs=4)
    model = learn.make_model(cfg, env)
    path = tmp_path / "parity.onnx"
    train.export_onnx(model.q_net, path)
    rng = np.random.default_rng(0)
    # Arbitrary 0/1 grids with one EE cell, plus observations the policy meets on random walks.
    obs = (rng.random((512, 3, 27)) < 0.2).astype(np.float32)
    obs[:, 1] = 0.0
    obs[np.arange(512), 1, rng.integers(0, 27, 512)] = 1.0
    batches = [obs.reshape(512, 3, 3, 3, 3), train.parity_observations(grid.arrange_starts(), n=512)]
    onnx_q = onnx_q_function(str(path))
    for batch in batches:
        with torch.no_grad():
            expected = model.q_net(torch.as_tensor(batch)).numpy()
        got = onnx_q(batch)
        assert got.shape == (len(batch), 29) and got.dtype == np.float32
        assert np.abs(got - expected).max() <= 1e-4
        assert (got.argmax(axis=1) == expected.argmax(axis=1)).all()


NO_PLANNER = """
import sys
from agentpkg.agents.high_arrange import learn, train
from agentpkg.agents.high_arrange.evaluate import shapes_of
from agentpkg.runtime.tasks.stacking import grid
starts = grid.arrange_starts()[::200]
learn.learn(train.CONFIGS["smoke"], starts, shapes_of(starts), log=lambda line: None)
bad = sorted(m for m in sys.modules if m.startswith(("runtime.tasks.stacking.planner", "agents.high_stacking.train",
                                                     "agents.high_stacking.evaluate")))
print("MODULES", bad)
"""


def test_training_imports_no_planner():
    """The no-planner rule on the import graph: training (learn + train's imports) runs to the end
    without runtime.tasks.stacking.planner (its transition tables) or high_stacking's value-iteration trainer
    ever being imported in the process."""
    proc = subprocess.run([sys.executable, "-c", NO_PLANNER], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "MODULES []" in proc.stdout, proc.stdout[-2000:]


def test_smoke_refuses_to_write_into_the_shipped_folder(capsys):
    with pytest.raises(SystemExit):
        train.main(["--smoke"])
    assert "--smoke writes a throw-away agent: give --out DIR" in capsys.readouterr().err


def test_shipped_policy_verifies_and_solves_what_its_manifest_says():
    from agentpkg.client.cli.app import app

    result = CliRunner().invoke(app, ["verify", str(AGENT)])
    assert result.exit_code == 0, result.output
    manifest = load_manifest(AGENT)
    assert manifest.training.method == "reward"
    claimed = next(e for e in manifest.evaluation if e.metric == "success_rate")
    # Every standard start (a few seconds in the batch world), so the figure must match exactly.
    starts = grid.arrange_starts()
    solved, _ = greedy_rollout(onnx_q_function(str(AGENT / "policy.onnx")), *start_arrays(starts))
    assert claimed.episodes == len(starts) and solved.mean() == pytest.approx(claimed.value, abs=1e-12)
