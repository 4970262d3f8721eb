"""A tiny real training run of high_stacking: it writes a valid manifest, and its ONNX matches torch."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from agentpkg.agents.grid_package import onnx_q_function
from agentpkg.agents.high_stacking import train
from agentpkg.manifests.manifest import load_manifest
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.planner import shared_planner, state_of


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("high_smoke")
    cfg = train.Config(name="smoke", total_timesteps=300, learning_starts=100, eval_every=300,
                       warm_start_epochs=1, warm_start_everywhere=False)
    metrics = train.train(cfg, out)
    return out, metrics


def test_smoke_run_writes_a_valid_manifest_and_its_files(smoke):
    out, metrics = smoke
    manifest = load_manifest(out)
    assert manifest.name == "high_stacking" and manifest.level == "high"
    assert manifest.training.steps == metrics["steps"] == 300
    assert manifest.training.config == "smoke" and manifest.training.library == "stable-baselines3"
    assert manifest.policy.transform == "argmax" and manifest.action_port.n == 29
    assert {e.metric for e in manifest.evaluation} >= {"success_rate"}
    assert manifest.evaluation[0].episodes == 756
    for name in manifest.packed_files():
        assert (out / name).is_file(), name


def test_smoke_run_trains_with_dqfd_and_ships_the_final_weights(smoke):
    _, metrics = smoke
    assert metrics["demo_transitions"] == sum(
        train.shared_planner().distance(grid.state_from_options(s)) for s in grid.standard_starts())
    assert metrics["dqn_updates"] > 0 and metrics["shipped_step"] == metrics["steps"]
    assert metrics["curve"][-1]["steps"] == metrics["steps"]
    assert metrics["plain_dqn_control"]["curve"][-1]["steps"] == metrics["steps"]


def test_dqfd_margin_loss_is_zero_only_when_optimal_actions_lead_by_the_margin():
    optimal = torch.tensor([[True, False, True], [False, True, False]])
    ok = torch.tensor([[1.0, 0.9, 0.5], [0.0, 1.0, 0.95]])
    assert train.margin_loss(ok, optimal, 0.05).item() == pytest.approx(0.0)
    bad = torch.tensor([[1.0, 1.2, 0.5], [0.0, 1.0, 0.95]])
    assert train.margin_loss(bad, optimal, 0.05).item() == pytest.approx((1.2 + 0.05 - 1.0) / 2)


def test_exported_onnx_matches_the_torch_network(tmp_path):
    model = train.DQN("MlpPolicy", grid.GridStackEnv(), policy_kwargs={
        "net_arch": [32], "features_extractor_class": train.EECentredExtractor}, seed=1, device="cpu")
    path = tmp_path / "parity.onnx"
    train.export_onnx(model.q_net, path)
    planner = shared_planner()
    rng = np.random.default_rng(0)
    picks = rng.choice(len(planner.keys), size=1200, replace=False)
    obs = np.stack([grid.observation_of(state_of(planner.keys[i], (int(i) % 3, int(i) // 3 % 3))) for i in picks])
    starts = np.stack([grid.observation_of(grid.state_from_options(s)) for s in grid.standard_starts()])
    onnx_q = onnx_q_function(str(path))
    with torch.no_grad():
        for batch in (obs, starts):
            expected = model.q_net(torch.as_tensor(batch)).numpy()
            got = onnx_q(batch)
            assert got.shape == (len(batch), 29) and got.dtype == np.float32
            assert np.abs(got - expected).max() <= 1e-5
    assert (np.argmax(onnx_q(starts), axis=1) == np.argmax(expected, axis=1)).all()


def test_cli_rejects_an_unknown_config(capsys):
    with pytest.raises(SystemExit):
        train.main(["--config", "nope"])
    assert "invalid choice: 'nope'" in capsys.readouterr().err


def test_seed_summary_refuses_a_run_too_short_to_measure_throughput(smoke):
    from agentpkg.agents.high_stacking import card

    out, _ = smoke
    with pytest.raises(ValueError, match="too few steps past learning_starts"):
        card.seed_summary(out)


def test_reward_config_trains_the_tower_task_from_reward_alone(tmp_path):
    """`--config reward`: high_arrange's reward-only recipe on the 756 tower starts; its facts go to
    reward_run.json (in --out here), never over the shipped policy."""
    import json

    shipped = (train.HERE / "policy.onnx").read_bytes()
    assert train.main(["--config", "reward", "--steps", "1500", "--out", str(tmp_path)]) == 0
    run = json.loads((tmp_path / "reward_run.json").read_text(encoding="utf-8"))
    assert run["config"]["name"] == "reward-tower" and run["steps"] >= 1500 and run["gradient_steps"] == 0
    assert run["evaluation"]["episodes"] == 756 and "first_99" in run and run["seed_reported_s"] == 7200
    assert run["curve"][-1]["steps"] == run["steps"] and (tmp_path / "policy.onnx").is_file()
    assert (train.HERE / "policy.onnx").read_bytes() == shipped
