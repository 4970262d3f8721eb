"""`agentpkg export`: real tiny SB3 trainings -> ONNX agent folders that pass verify and match `predict`.

Each algorithm is trained once per module (a few hundred steps: the weights only need to be
non-trivial), exported through the real CLI or the Python API, verified, then run through the
runtime's own `PolicyRunner` (not the exporter's parity code) against `model.predict(deterministic=True)`
on 1,000 observations sampled from the observation space.
"""
from __future__ import annotations

import json
import sys
import tomllib
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

from agentpkg.client.cli.app import _register, app  # noqa: E402
from agentpkg.client.export import ExportError, export_sb3, export_torch  # noqa: E402
from agentpkg.client.export.parity import compare, sample_space  # noqa: E402
from agentpkg.manifests.manifest import load_manifest  # noqa: E402
from agentpkg.manifests.policy_runner import PolicyRunner  # noqa: E402

torch.set_num_threads(1)
_register()
runner = CliRunner()
N = 1000


class DictEnv(gym.Env):
    """A tiny Dict-observation env covering every observation kind: Box, Discrete, MultiBinary, MultiDiscrete."""

    metadata = {"render_fps": 20}

    def __init__(self):
        self.observation_space = gym.spaces.Dict({
            "pos": gym.spaces.Box(-1.0, 1.0, (2,), np.float32), "cell": gym.spaces.Discrete(4),
            "bits": gym.spaces.MultiBinary(3), "md": gym.spaces.MultiDiscrete([3, 2]),
        })
        self.action_space = gym.spaces.Box(-0.5, 2.0, (2,), np.float32)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        obs = self.observation_space.sample()
        return obs, float(-np.sum(np.square(action - obs["pos"]))), False, self.t >= 20, {}


def _train(tmp_path_factory, name, algo, env_id, steps, policy="MlpPolicy", vecnormalize=None, **kwargs):
    folder = tmp_path_factory.mktemp(name)
    env = DummyVecEnv([lambda: gym.make(env_id) if isinstance(env_id, str) else env_id()])
    if vecnormalize is not None:
        env = VecNormalize(env, **vecnormalize)
    model = getattr(sb3, algo)(policy, env, seed=0, device="cpu", **kwargs)
    model.learn(steps)
    model.save(folder / "model.zip")
    if vecnormalize is not None:
        env.save(str(folder / "vecnormalize.pkl"))
        return model, folder, env
    return model, folder, None


@pytest.fixture(scope="module")
def ppo_pendulum(tmp_path_factory):
    return _train(tmp_path_factory, "ppo", "PPO", "Pendulum-v1", 512, n_steps=256, batch_size=64, n_epochs=2,
                  vecnormalize={"norm_obs": True, "norm_reward": True, "clip_obs": 5.0})


@pytest.fixture(scope="module")
def dqn_cartpole(tmp_path_factory):
    return _train(tmp_path_factory, "dqn", "DQN", "CartPole-v1", 600, learning_starts=100, train_freq=4)


@pytest.fixture(scope="module")
def sac_pendulum(tmp_path_factory):
    return _train(tmp_path_factory, "sac", "SAC", "Pendulum-v1", 300, learning_starts=100, batch_size=64)


@pytest.fixture(scope="module")
def td3_mountaincar(tmp_path_factory):
    return _train(tmp_path_factory, "td3", "TD3", "MountainCarContinuous-v0", 300, learning_starts=100,
                  batch_size=64)


@pytest.fixture(scope="module")
def a2c_frozenlake(tmp_path_factory):
    return _train(tmp_path_factory, "a2c", "A2C", "FrozenLake-v1", 300)


@pytest.fixture(scope="module")
def ppo_dict(tmp_path_factory):
    return _train(tmp_path_factory, "dict", "PPO", DictEnv, 256, policy="MultiInputPolicy", n_steps=128,
                  batch_size=64, n_epochs=1,
                  vecnormalize={"norm_obs": True, "norm_reward": False, "norm_obs_keys": ["pos"]})


def _export_cli(model_folder: Path, out: Path, *args: str):
    extra = ["--vecnormalize", str(model_folder / "vecnormalize.pkl")] if (model_folder / "vecnormalize.pkl").exists() else []
    return runner.invoke(app, ["export", str(model_folder / "model.zip"), str(out), *extra, *args, "--json"])


def _parity_through_the_runtime(model, vecnorm, folder: Path) -> float:
    """max |Δ| between the installed-agent path (PolicyRunner) and model.predict on N sampled observations."""
    manifest = load_manifest(folder)
    policy = PolicyRunner(manifest, (folder / "policy.onnx").read_bytes())
    obs = sample_space(model.observation_space, N, np.random.default_rng(123))
    if isinstance(obs, dict):
        values = {k: np.asarray(v).reshape(N, *manifest.port(k).shape) for k, v in obs.items()}
    else:
        values = {manifest.input_ports[0].name: np.asarray(obs).reshape(N, *manifest.input_ports[0].shape)}
    ours = policy.act_batch(values)
    ref, _ = model.predict(vecnorm.normalize_obs(obs) if vecnorm is not None else obs, deterministic=True)
    if manifest.policy.transform == "argmax":
        assert np.array_equal(ours.reshape(N), np.asarray(ref).reshape(N))
        return 0.0
    bounds = manifest.action_port.bounds()
    if bounds is not None:  # the graph's actions never leave the declared range
        flat = ours.reshape(N, -1)
        assert np.all(flat >= bounds[0]) and np.all(flat <= bounds[1])
    return float(np.max(np.abs(ours.reshape(N, -1) - np.asarray(ref).reshape(N, -1))))


def _verify(folder: Path) -> None:
    result = runner.invoke(app, ["verify", str(folder)])
    assert result.exit_code == 0, result.output
    assert "ok" in result.output


def test_ppo_pendulum_with_vecnormalize_exports_and_matches_predict(ppo_pendulum, tmp_path):
    model, folder, vecnorm = ppo_pendulum
    result = _export_cli(folder, tmp_path / "pendulum_ppo", "--env", "Pendulum-v1")
    assert result.exit_code == 0, result.output
    assert "pickle" not in result.stderr  # read without unpickling: nothing to warn about
    data = json.loads(result.stdout)
    assert data["algorithm"] == "PPO" and data["parity_samples"] == N and data["max_abs_diff"] < 1e-4
    out = tmp_path / "pendulum_ppo"
    _verify(out)
    assert _parity_through_the_runtime(model, vecnorm, out) < 1e-4
    manifest = load_manifest(out)
    assert manifest.environment.id == "Pendulum-v1" and manifest.environment.version == "1"
    assert manifest.embodiment is None and manifest.policy.transform == "identity"
    assert manifest.action_port.range == (-2.0, 2.0) and manifest.rate.hz == 30.0
    t = manifest.training
    assert (t.algorithm, t.library, t.steps) == ("PPO", "stable-baselines3", model.num_timesteps)
    assert t.hyperparameters["export.parity_samples"] == N
    assert t.hyperparameters["export.parity_max_abs_diff"] == data["max_abs_diff"]
    assert t.wall_time_s is None and "Wall time unknown" in t.notes and t.hardware.startswith("unknown")
    assert "vecnormalize.pkl" in t.notes and "max |action difference|" in t.notes
    card = (out / "README.md").read_text()
    assert "Parity: on 1000 observations" in card and "VecNormalize" in card


def test_dqn_cartpole_exports_q_values_with_argmax(dqn_cartpole, tmp_path):
    model, folder, _ = dqn_cartpole
    result = export_sb3(folder / "model.zip", tmp_path / "cartpole_dqn", env_id="CartPole-v1")
    _verify(tmp_path / "cartpole_dqn")
    manifest = load_manifest(tmp_path / "cartpole_dqn")
    assert manifest.policy.transform == "argmax" and manifest.policy.output == "logits"
    assert manifest.action_port.type == "discrete_action" and manifest.action_port.n == 2
    assert manifest.input_ports[0].range is None  # CartPole's velocities are unbounded
    assert result.max_abs_diff == 0.0 and result.near_ties == 0
    assert _parity_through_the_runtime(model, None, tmp_path / "cartpole_dqn") == 0.0
    assert set(result.onnx_ops) <= {"Gemm", "Relu", "Cast", "Flatten"}


def test_sac_rescales_the_squashed_action_to_the_bounds(sac_pendulum, tmp_path):
    model, folder, _ = sac_pendulum
    result = export_sb3(folder / "model.zip", tmp_path / "sac", env_id="Pendulum-v1", parity_samples=N)
    _verify(tmp_path / "sac")
    assert result.algorithm == "SAC" and result.max_abs_diff < 1e-4
    assert _parity_through_the_runtime(model, None, tmp_path / "sac") < 1e-4
    assert "Tanh" in result.onnx_ops


def test_td3_on_mountaincar_exports(td3_mountaincar, tmp_path):
    model, folder, _ = td3_mountaincar
    result = export_sb3(folder / "model.zip", tmp_path / "td3", env_id="MountainCarContinuous-v0")
    _verify(tmp_path / "td3")
    assert result.algorithm == "TD3" and load_manifest(tmp_path / "td3").environment.version == "0"
    assert _parity_through_the_runtime(model, None, tmp_path / "td3") < 1e-4


def test_a2c_on_frozenlake_one_hot_encodes_the_discrete_observation(a2c_frozenlake, tmp_path):
    model, folder, _ = a2c_frozenlake
    result = export_sb3(folder / "model.zip", tmp_path / "lake", env_id="FrozenLake-v1")
    _verify(tmp_path / "lake")
    manifest = load_manifest(tmp_path / "lake")
    port = manifest.input_ports[0]
    assert (port.type, port.n, port.dtype, port.shape) == ("index", 16, "int64", [1])
    assert result.algorithm == "A2C" and "OneHot" not in result.onnx_ops
    assert _parity_through_the_runtime(model, None, tmp_path / "lake") == 0.0


def test_multi_input_policy_gets_one_onnx_input_per_key(ppo_dict, tmp_path):
    model, folder, vecnorm = ppo_dict
    result = export_sb3(folder / "model.zip", tmp_path / "dict_agent", vecnormalize=folder / "vecnormalize.pkl",
                        env_id="DictEnv-v0", rate_hz=20.0)
    _verify(tmp_path / "dict_agent")
    manifest = load_manifest(tmp_path / "dict_agent")
    assert [i.name for i in manifest.policy.inputs] == ["bits", "cell", "md", "pos"]
    assert manifest.port("cell").type == "index" and manifest.port("md").range == ([0.0, 0.0], [2.0, 1.0])
    assert manifest.action_port.range == (-0.5, 2.0)
    assert result.max_abs_diff < 1e-4
    assert _parity_through_the_runtime(model, vecnorm, tmp_path / "dict_agent") < 1e-4


class _ShapedEnv(gym.Env):
    """float64 [2, 2] observations and a [2, 3] action with per-element bounds."""

    observation_space = gym.spaces.Box(-1, 1, (2, 2), np.float64)
    action_space = gym.spaces.Box(np.array([[-1, 0, 0], [-3, 1, 2]], np.float32),
                                  np.array([[1, 1, 5], [3, 2, 2.5]], np.float32))

    def reset(self, *, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, True, {}


@pytest.mark.parametrize("algo", ["SAC", "PPO"])
def test_multi_dimensional_actions_and_float64_observations(tmp_path, algo):
    kwargs = {"learning_starts": 10, "batch_size": 16} if algo == "SAC" else {"n_steps": 32, "batch_size": 32}
    model = getattr(sb3, algo)("MlpPolicy", DummyVecEnv([_ShapedEnv]), seed=0, device="cpu", **kwargs)
    model.learn(40)
    model.save(tmp_path / "m.zip")
    result = export_sb3(tmp_path / "m.zip", tmp_path / "shaped", env_id="Shaped-v0", rate_hz=10.0)
    _verify(tmp_path / "shaped")
    manifest = load_manifest(tmp_path / "shaped")
    assert manifest.input_ports[0].dtype == "float64" and manifest.action_port.shape == [2, 3]
    assert result.max_abs_diff < 1e-4
    assert _parity_through_the_runtime(model, None, tmp_path / "shaped") < 1e-4


def test_export_keeps_the_choices_of_an_init_folder(sac_pendulum, tmp_path):
    _, folder, _ = sac_pendulum
    out = tmp_path / "my_pendulum"
    assert runner.invoke(app, ["init", str(out), "--env", "Pendulum-v1"]).exit_code == 0
    text = (out / "agent.toml").read_text()
    text = text.replace('description = "An agent for the environment Pendulum-v1."', 'description = "Swings up."')
    # the author's unit for the action (a torque), on the second port's unit line
    head, sep, tail = text.rpartition('unit = "1"')
    (out / "agent.toml").write_text(head + 'unit = "Nm"' + tail)
    result = runner.invoke(app, ["export", str(folder / "model.zip"), str(out)])
    assert result.exit_code == 0, result.output
    manifest = load_manifest(out)
    assert manifest.description == "Swings up." and manifest.action_port.unit == "Nm"
    assert manifest.training.algorithm == "SAC" and manifest.environment.id == "Pendulum-v1"
    card = (out / "README.md").read_text()
    assert "## What it does\n\nTODO" in card and "Parity: on 1000 observations" in card
    _verify(out)


def test_export_refuses_to_overwrite_a_policy_without_force(dqn_cartpole, tmp_path):
    _, folder, _ = dqn_cartpole
    export_sb3(folder / "model.zip", tmp_path / "a", env_id="CartPole-v1")
    before = (tmp_path / "a" / "agent.toml").read_bytes()
    result = runner.invoke(app, ["export", str(folder / "model.zip"), str(tmp_path / "a"), "--env", "CartPole-v1"])
    assert result.exit_code == 1
    assert "policy.onnx already exists; export does not overwrite a policy" in str(result.exception)
    assert (tmp_path / "a" / "agent.toml").read_bytes() == before
    (tmp_path / "a" / "agent.toml").write_text(before.decode().replace('license = "UNLICENSED"', 'license = "MIT"'))
    again = runner.invoke(app, ["export", str(folder / "model.zip"), str(tmp_path / "a"), "--env", "CartPole-v1",
                                "--force"])
    assert again.exit_code == 0, again.output
    assert load_manifest(tmp_path / "a").license == "MIT"  # the author's choice survives a re-export


def test_exported_folder_packs_as_a_data_only_archive(dqn_cartpole, tmp_path):
    _, folder, _ = dqn_cartpole
    export_sb3(folder / "model.zip", tmp_path / "packme", env_id="CartPole-v1")
    result = runner.invoke(app, ["pack", str(tmp_path / "packme"), "-o", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "packme").iterdir()) == ["README.md", "agent.toml", "policy.onnx"]


def test_export_warns_when_the_named_env_has_other_spaces(dqn_cartpole, tmp_path):
    _, folder, _ = dqn_cartpole
    result = runner.invoke(app, ["export", str(folder / "model.zip"), str(tmp_path / "w"), "--env", "Acrobot-v1"])
    assert result.exit_code == 0, result.output
    assert ("warning: Acrobot-v1's observation space Box(" in result.stderr
            and "differs from the model's" in result.stderr and "wrapped environment" in result.stderr)
    assert load_manifest(tmp_path / "w").input_ports[0].shape == [4]  # the model's CartPole observation


def test_export_needs_the_environment_id(dqn_cartpole, tmp_path):
    _, folder, _ = dqn_cartpole
    with pytest.raises(ExportError, match="give --env ENV_ID"):
        export_sb3(folder / "model.zip", tmp_path / "noenv")
    assert not (tmp_path / "noenv").exists()


def test_vecnormalize_with_reward_normalisation_only_changes_nothing(dqn_cartpole, tmp_path):
    model, folder, _ = dqn_cartpole
    stats = VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]), norm_obs=False, norm_reward=True)
    stats.save(str(tmp_path / "rewards_only.pkl"))
    export_sb3(folder / "model.zip", tmp_path / "r", vecnormalize=tmp_path / "rewards_only.pkl", env_id="CartPole-v1")
    assert _parity_through_the_runtime(model, None, tmp_path / "r") == 0.0


def test_vecnormalize_for_other_observations_is_refused(dqn_cartpole, ppo_pendulum, tmp_path):
    _, folder, _ = dqn_cartpole
    _, pendulum, _ = ppo_pendulum
    with pytest.raises(ExportError) as caught:
        export_sb3(folder / "model.zip", tmp_path / "x", vecnormalize=pendulum / "vecnormalize.pkl", env_id="CartPole-v1")
    assert "normalises observations of Box([-1. -1. -8.], [1. 1. 8.], (3,), float32)" in str(caught.value)
    assert "but the model observes Box(" in str(caught.value)
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle")
    with pytest.raises(ExportError, match="junk.pkl: not a saved VecNormalize"):
        export_sb3(folder / "model.zip", tmp_path / "x", vecnormalize=tmp_path / "junk.pkl", env_id="CartPole-v1")
    assert not (tmp_path / "x").exists()


def test_parity_sample_count_is_bounded(dqn_cartpole, tmp_path):
    _, folder, _ = dqn_cartpole
    result = runner.invoke(app, ["export", str(folder / "model.zip"), str(tmp_path / "n"), "--env", "CartPole-v1",
                                 "--parity-samples", "0"])
    assert "parity samples must be 1..100,000, not 0" in str(result.exception)


def test_the_core_cli_never_imports_torch():
    import subprocess

    code = ("from agentpkg.client.cli.app import _register; _register(); import sys; "
            "print('torch' in sys.modules, 'stable_baselines3' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def _fake_zip(path: Path, module: str, **data) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps({"policy_class": {"__module__": module}, **data}))
    return path


def test_a_file_that_is_no_model_zip_is_refused(tmp_path):
    (tmp_path / "model.zip").write_bytes(b"not a zip")
    with pytest.raises(ExportError, match="not a Stable-Baselines3 model zip"):
        export_sb3(tmp_path / "model.zip", tmp_path / "out", env_id="CartPole-v1")
    with zipfile.ZipFile(tmp_path / "list.zip", "w") as archive:
        archive.writestr("data", "[1, 2]")
    with pytest.raises(ExportError, match="the policy comes from an unknown library"):
        export_sb3(tmp_path / "list.zip", tmp_path / "out", env_id="CartPole-v1")


def test_missing_training_extras_say_how_to_install(monkeypatch, dqn_cartpole, tmp_path):
    _, folder, _ = dqn_cartpole
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import now fails as if not installed
    with pytest.raises(ExportError) as caught:
        export_sb3(folder / "model.zip", tmp_path / "out", env_id="CartPole-v1")
    assert "pip install 'agentpkg[train]'" in str(caught.value)


def test_parity_failure_refuses_with_the_difference():
    with pytest.raises(ExportError, match=r"differ from the model's by up to 0\.5"):
        compare(np.zeros((4, 1), np.float32), np.array([[0.0], [0.5], [0.0], [0.0]]), False, "m.zip")
    with pytest.raises(ExportError, match="chose a different action on 1 of 2"):
        compare(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([0, 0]), True, "m.zip")
    near = compare(np.array([[1.0, 1.0 + 1e-7]]), np.array([0]), True, "m.zip")
    assert near.near_ties == 1


class _Policy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))

    def forward(self, obs):
        return 2.0 * torch.tanh(self.net(obs))


def test_plain_torch_module_exports_with_the_env_spaces(tmp_path):
    torch.manual_seed(0)
    result = export_torch(_Policy(), tmp_path / "torch_agent", env_id="Pendulum-v1",
                          training={"algorithm": "custom", "library": "torch", "library_version": torch.__version__,
                                    "steps": 1000, "hardware": "unknown"})
    _verify(tmp_path / "torch_agent")
    manifest = load_manifest(tmp_path / "torch_agent")
    assert manifest.training.hyperparameters["export.parity_samples"] == N and result.max_abs_diff < 1e-5


def test_torchscript_file_exports_through_the_cli(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "policy.pt"
    torch.jit.save(torch.jit.script(_Policy()), str(path))
    out = tmp_path / "scripted"
    result = runner.invoke(app, ["export", str(path), str(out), "--torchscript", "--input", "state:3:-1,1",
                                 "--action", "box:1:-2,2", "--env", "Pendulum-v1"])
    assert result.exit_code == 0, result.output
    assert "loading" in result.stderr and "runs TorchScript code from it" in result.stderr
    _verify(out)
    manifest = load_manifest(out)
    assert manifest.policy.inputs[0].name == "state" and manifest.input_ports[0].range == (-1.0, 1.0)
    # nothing is known about its training but the library and the parity: nothing else is invented
    training = tomllib.loads((out / "agent.toml").read_text())["training"]
    assert (training["library"], training["library_version"]) == ("torch", torch.__version__)
    assert training["algorithm"] == training["hardware"] == "unknown" and "steps" not in training
    assert "records nothing of its training" in training["notes"] and "max |action difference|" in training["notes"]
    assert training["hyperparameters"]["export.parity_samples"] == N


def test_torchscript_needs_its_inputs(tmp_path):
    path = tmp_path / "policy.pt"
    torch.jit.save(torch.jit.script(_Policy()), str(path))
    result = runner.invoke(app, ["export", str(path), str(tmp_path / "o"), "--torchscript", "--input", "bad",
                                 "--env", "Pendulum-v1"])
    assert result.exit_code == 1 and "write NAME:SHAPE[:LOW,HIGH]" in str(result.exception)
