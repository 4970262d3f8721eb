"""Bring your own agent, for real: train tiny SB3 models, then export -> verify -> publish -> install -> load -> parity -> eval.

Four trainings of a few seconds each (module-scoped, once per run): PPO on Pendulum-v1 with
VecNormalize, DQN on CartPole-v1, SAC on MountainCarContinuous-v0 (a Box env), and PPO with a
MultiInputPolicy on a Dict observation. Every step goes through the real CLI (`agentpkg export`,
`verify`, `publish`, `install`, `eval`) against the embedded registry, and the installed package is
loaded with `agentpkg.load` and compared with the SB3 model on 1,000 observations sampled from the
observation space (max |Δ| printed: `pytest -s` shows it). The installed package must be data only
and pass every archive check on its packed bytes. Models the exporter cannot handle are refused
with a message saying what is not supported.

README.md's "bring your own policy" block runs as printed, through bash, on the PPO model's files
(tests/test_docs_console.py holds the runner and the register of which test runs which block), and so
do the export commands of docs/manifest.md.
"""
from __future__ import annotations

import json
import shlex
import shutil
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

import agentpkg
from agentpkg.client.cli import app as cli_app
from agentpkg.client.package import read_folder
from agentpkg.manifests.manifest import load_manifest
from agentpkg.manifests.package_io.archive import check_file_kind, read_archive
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.manifests.verify import verify_files
from tests.byo import RUNNER, cli, trained_once
from tests.test_docs_console import Shell, Step, block, steps

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

SAMPLES = 1000


class Reach2D(gymnasium.Env):
    """A point moves toward a goal in the plane: a Dict observation (position, goal), a Box action (the step)."""

    metadata = {"render_fps": 10, "render_modes": []}  # the control rate the export reads
    observation_space = spaces.Dict({"position": spaces.Box(-1.0, 1.0, (2,), np.float32),
                                     "goal": spaces.Box(-1.0, 1.0, (2,), np.float32)})
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.goal = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self._obs(), {}

    def _obs(self):
        return {"position": self.position.copy(), "goal": self.goal.copy()}

    def step(self, action):
        self.position = np.clip(self.position + 0.1 * np.asarray(action, np.float32), -1, 1).astype(np.float32)
        distance = float(np.linalg.norm(self.position - self.goal))
        reached = distance < 0.1
        return self._obs(), -distance, reached, False, {"is_success": reached}


gymnasium.register("agentpkg_tests/Reach2D-v0", entry_point=Reach2D, max_episode_steps=50)

CASES = {
    "ppo_pendulum_vecnormalize": dict(algorithm="PPO", env="Pendulum-v1", policy="MlpPolicy", steps=1024,
                                      vecnormalize=True, kwargs=dict(n_steps=256, batch_size=64, n_epochs=2)),
    "dqn_cartpole": dict(algorithm="DQN", env="CartPole-v1", policy="MlpPolicy", steps=2000,
                         kwargs=dict(learning_starts=200, buffer_size=5000, target_update_interval=250)),
    "sac_mountaincar": dict(algorithm="SAC", env="MountainCarContinuous-v0", policy="MlpPolicy", steps=300,
                            kwargs=dict(learning_starts=100, buffer_size=5000, batch_size=64)),
    "ppo_dict_multiinput": dict(algorithm="PPO", env="agentpkg_tests/Reach2D-v0", policy="MultiInputPolicy",
                                steps=512, kwargs=dict(n_steps=256, batch_size=64, n_epochs=2)),
}


class Trained:
    """One tiny training: the saved zip (and VecNormalize file) and the live model to compare with."""

    def __init__(self, case: str, folder: Path):
        spec = CASES[case]
        self.env_id = spec["env"]
        venv = DummyVecEnv([lambda: gymnasium.make(spec["env"])])
        self.vecnorm = VecNormalize(venv) if spec.get("vecnormalize") else None
        algorithm = getattr(sb3, spec["algorithm"])
        self.model = algorithm(spec["policy"], self.vecnorm or venv, seed=0, verbose=0, device="cpu", **spec["kwargs"])
        self.model.learn(spec["steps"])
        self.zip = folder / f"{case}.zip"
        self.model.save(self.zip)
        self.vecnorm_file = None
        if self.vecnorm is not None:
            self.vecnorm_file = folder / f"{case}_vecnormalize.pkl"
            self.vecnorm.save(self.vecnorm_file)
            self.vecnorm.training = False

    def predict(self, observations):
        if self.vecnorm is not None:
            observations = self.vecnorm.normalize_obs(observations)
        return self.model.predict(observations, deterministic=True)[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return trained_once(tmp_path_factory, Trained)


def sample(space, n: int, seed: int):
    """n observations from the space, batched ({key: [n, ...]} for a Dict), reproducibly."""
    space.seed(seed)
    if isinstance(space, spaces.Dict):
        draws = [space.sample() for _ in range(n)]
        return {key: np.stack([d[key] for d in draws]) for key in space.spaces}
    return np.stack([space.sample() for _ in range(n)])


@pytest.mark.parametrize("case", list(CASES))
def test_journey_export_verify_publish_install_load_parity_eval(case, trained, tmp_path):
    model = trained(case)
    name = case.replace("-", "_")
    folder = tmp_path / name

    # export (the only step that unpickles: the author's own zip), then verify the folder
    extra = ["--vecnormalize", model.vecnorm_file] if model.vecnorm_file else []
    exported = json.loads(cli("export", model.zip, folder, "--env", model.env_id, "--name", name, "--json", *extra))
    assert exported["parity_samples"] == SAMPLES and exported["max_abs_diff"] < 1e-4
    verified = json.loads(cli("verify", folder, "--json"))
    assert verified["ok"] and verified["name"] == name

    # publish to the embedded registry, install by requirement
    cli("publish", folder)
    installed = json.loads(cli("install", f"{name}@^0.1", "--json"))[0]
    assert installed["version"] == "0.1.0"

    # the installed package: data only, and its packed bytes pass every archive check
    package = read_folder(Path(installed["path"]))
    assert sorted(package.files) == ["README.md", "agent.toml", "policy.onnx"]
    for file in package.files:
        check_file_kind(file, "installed package")
    archive = read_archive(pack_files(package.files), source="packed")
    assert archive.files == package.files and archive.sha256 == installed["sha256"]
    verify_files(archive.files, "packed")

    # load it by name and compare with the SB3 model on 1,000 sampled observations
    agent = agentpkg.load(f"{name}@^0.1")
    assert agent.sha256 == installed["sha256"] and agent.manifest.environment.id == model.env_id
    env = gymnasium.make(model.env_id)
    observations = sample(env.observation_space, SAMPLES, seed=1)
    got = agent.act(observations)
    expected = model.predict(observations)
    if isinstance(env.action_space, spaces.Discrete):
        differ = int(np.sum(got[:, 0] != expected))
        print(f"\nparity {case}: {differ} of {SAMPLES} discrete actions differ")
        assert differ == 0
    else:
        diff = float(np.max(np.abs(got - expected)))
        print(f"\nparity {case}: max |Δ| = {diff:.3g} over {SAMPLES} observations (action range "
              f"{env.action_space.low.min():g}..{env.action_space.high.max():g})")
        assert got.shape == expected.shape and diff < 1e-4

    # eval by name: the env from the manifest, the packaged ONNX policy, reproducible seeds
    result = json.loads(cli("eval", f"{name}@^0.1", "--episodes", 3, "--seed", 7, "--json"))
    assert result["episodes"] == 3 and result["env_id"] == model.env_id and result["sha256"] == installed["sha256"]
    assert all(np.isfinite(result["returns"]))
    if case == "ppo_dict_multiinput":
        assert result["success_rate"] is not None  # Reach2D reports is_success at the end of each episode
    if case == "dqn_cartpole":  # discrete and deterministic: the SB3 model in the same env gives the same returns
        assert result["returns"] == sb3_returns(model, 3, 7)


def sb3_returns(model: Trained, episodes: int, seed: int) -> list[float]:
    env = gymnasium.make(model.env_id)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(int(model.predict(obs[None])[0]))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


class Counts(gymnasium.Env):
    """An integer Box observation: no port type represents it, so the exporter must refuse it."""

    observation_space = spaces.Box(0, 10, (3,), np.int32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, True, False, {}


def test_export_refuses_what_it_cannot_handle_and_says_what(tmp_path):
    torch.set_num_threads(1)
    model = sb3.PPO("MlpPolicy", Counts(), n_steps=16, batch_size=16, seed=0, device="cpu")  # untrained is enough
    model.save(tmp_path / "counts.zip")
    result = RUNNER.invoke(cli_app.app, ["export", str(tmp_path / "counts.zip"), str(tmp_path / "out"), "--env",
                                         "CartPole-v1", "--rate", "20"])
    assert result.exit_code == 1 and isinstance(result.exception, agentpkg.AgentpkgError)
    message = str(result.exception)
    assert "int32" in message and "is not supported" in message
    assert not (tmp_path / "out" / "agent.toml").exists()

    (tmp_path / "not_a_model.zip").write_bytes(b"PK\x05\x06" + b"\0" * 18)  # an empty zip
    result = RUNNER.invoke(cli_app.app, ["export", str(tmp_path / "not_a_model.zip"), str(tmp_path / "out2"),
                                         "--env", "CartPole-v1"])
    assert result.exit_code == 1 and "not a Stable-Baselines3 model zip" in str(result.exception)


def _pendulum_files(model: Trained, work: Path) -> Path:
    """The zip and VecNormalize file under the names the pages give them."""
    work.mkdir()
    shutil.copy(model.zip, work / "ppo_pendulum.zip")
    shutil.copy(model.vecnorm_file, work / "vecnormalize.pkl")
    return work


def test_the_readme_byo_journey_runs_as_printed(trained, tmp_path):
    """Every command of the block, as printed, in order; then the other init the first line's comment
    names (the spaces by hand) followed by the same export."""
    found = block("README.md", "agentpkg init my_agent --env Pendulum-v1")
    shell = Shell(_pendulum_files(trained("ppo_pendulum_vecnormalize"), tmp_path / "work"), tmp_path / "home")
    shell.run_block(found, numbers=True)  # a tiny training's figures: its returns and actions are not the page's
    init, _, by_hand = found.lines[0].partition("# or:")
    assert init.strip() == "$ agentpkg init my_agent --env Pendulum-v1" and by_hand.strip()
    shell.run(Step(f"agentpkg init by_hand {by_hand.strip()}"))
    shell.run(Step("agentpkg export ppo_pendulum.zip by_hand --vecnormalize vecnormalize.pkl"))
    manifest = load_manifest(tmp_path / "work" / "by_hand")
    assert manifest.environment.id == "Pendulum-v1" and manifest.action_port.range == (-2.0, 2.0)


class TinyTorchPolicy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.linear = torch.nn.Linear(3, 1)

    def forward(self, obs):
        return 2.0 * torch.tanh(self.linear(obs))


def test_the_export_commands_docs_manifest_shows_run(trained, tmp_path, monkeypatch):
    found = block("docs/manifest.md",
                  "agentpkg export ppo_pendulum.zip my_pendulum --env Pendulum-v1 --vecnormalize vecnormalize.pkl")
    work = _pendulum_files(trained("ppo_pendulum_vecnormalize"), tmp_path / "work")
    torch.jit.save(torch.jit.script(TinyTorchPolicy()), work / "policy.pt")
    monkeypatch.chdir(work)
    for step in steps(found.lines):
        assert step.command.startswith("agentpkg export ")
        cli(*shlex.split(step.command)[1:])
        assert json.loads(cli("verify", shlex.split(step.command)[3], "--json"))["ok"]
