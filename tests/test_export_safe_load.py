"""The safe SB3 load (no unpickling) against Stable-Baselines3's own: the same policy, to the byte.

Each algorithm is trained for a few hundred steps with a non-default network (so that net_arch and
the activation must really be read from the zip), exported without `--trust-pickles` and with it.
The two `policy.onnx` files must be identical, and the installed-agent path (`PolicyRunner`) must
match the trained model's `predict(deterministic=True)` within 1e-6 on 1,000 sampled observations.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from agentpkg.client.export import export_sb3  # noqa: E402
from agentpkg.client.export.parity import sample_space  # noqa: E402
from agentpkg.manifests.manifest import load_manifest  # noqa: E402
from agentpkg.manifests.policy_runner import PolicyRunner  # noqa: E402

torch.set_num_threads(1)
N = 1000

CASES = {
    "PPO": ("Pendulum-v1", dict(n_steps=128, batch_size=64, n_epochs=1,
                                policy_kwargs=dict(net_arch=dict(pi=[32, 16], vf=[8]), activation_fn=torch.nn.ReLU))),
    "A2C": ("CartPole-v1", dict(n_steps=8, policy_kwargs=dict(net_arch=[24], activation_fn=torch.nn.ELU))),
    "SAC": ("Pendulum-v1", dict(learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=dict(pi=[24, 24],
                                                                                                  qf=[16])))),
    "TD3": ("MountainCarContinuous-v0", dict(learning_starts=50, batch_size=32,
                                             policy_kwargs=dict(net_arch=[20, 10], activation_fn=torch.nn.Tanh))),
    "DDPG": ("Pendulum-v1", dict(learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=[16]))),
    "DQN": ("CartPole-v1", dict(learning_starts=50, train_freq=4, policy_kwargs=dict(net_arch=[32, 32]))),
}


@pytest.mark.parametrize("algorithm", list(CASES))
def test_the_safe_load_exports_the_policy_sb3_loads(algorithm, tmp_path):
    env_id, kwargs = CASES[algorithm]
    model = getattr(sb3, algorithm)("MlpPolicy", DummyVecEnv([lambda: gym.make(env_id)]), seed=0, device="cpu",
                                    **kwargs)
    model.learn(256)
    model.save(tmp_path / "model.zip")
    safe = export_sb3(tmp_path / "model.zip", tmp_path / "safe", env_id=env_id)
    trusted = export_sb3(tmp_path / "model.zip", tmp_path / "trusted", env_id=env_id, trust_pickles=True)
    assert safe.algorithm == trusted.algorithm == algorithm
    assert (tmp_path / "safe" / "policy.onnx").read_bytes() == (tmp_path / "trusted" / "policy.onnx").read_bytes()
    manifest = load_manifest(tmp_path / "safe")
    assert "nothing in the zip was unpickled" in manifest.training.notes
    assert manifest.training.hyperparameters["net_arch"] == kwargs["policy_kwargs"]["net_arch"]
    policy = PolicyRunner(manifest, (tmp_path / "safe" / "policy.onnx").read_bytes())
    obs = sample_space(model.observation_space, N, np.random.default_rng(1))
    ours = policy.act_batch({manifest.input_ports[0].name: np.asarray(obs).reshape(N, -1)})
    expected, _ = model.predict(obs, deterministic=True)
    if manifest.policy.transform == "argmax":
        assert np.array_equal(ours.reshape(N), np.asarray(expected).reshape(N))
    else:
        assert np.max(np.abs(ours.reshape(N, -1) - np.asarray(expected).reshape(N, -1))) < 1e-6
