"""Bring any policy: images, frame stacks, recurrent state, every SB3 / sb3-contrib algorithm, any action space.

Each case trains a real model for a few hundred steps (once per module, torch on one thread), then
takes the whole journey through the real CLI against the embedded registry: export -> verify ->
publish -> install -> `agentpkg.load` -> parity with the SB3 model on at least 1,000 real
observations (rollouts of the environment; for a policy with state, whole sequences with episode
starts, the agent `reset()` at each) -> `agentpkg eval` in the environment the manifest names.
The environments of a user's own are in tests/byo_envs.py, named as `tests.byo_envs:Id`.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import agentpkg
import tests.byo_envs  # noqa: F401  (registers the environments)
from agentpkg.client.cli import app as cli_app
from agentpkg.client.export import ExportError, export_sb3
from agentpkg.manifests.manifest import parse_manifest
from tests.byo import RUNNER, cli, trained_once

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")
contrib = pytest.importorskip("sb3_contrib")
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack  # noqa: E402

ENVS, STEPS = 4, 260  # parity rollouts: 4 environments x 260 steps = 1,040 observations
MODULE = "tests.byo_envs"

# name: (algorithm class, policy, env id, frame stack, training steps, kwargs)
JOURNEYS = {
    "cnn_pixels": (sb3.PPO, "CnnPolicy", "Pixels-v0", None, 64, dict(n_steps=32, batch_size=32, n_epochs=1)),
    "cnn_pixels_stacked": (sb3.DQN, "CnnPolicy", "PixelsMono-v0", 3, 64,
                           dict(learning_starts=16, buffer_size=200, train_freq=4)),
    "multiinput_pixels_dict": (sb3.PPO, "MultiInputPolicy", "PixelsDict-v0", None, 64,
                               dict(n_steps=32, batch_size=32, n_epochs=1)),
    "mlp_cartpole_stacked": (sb3.PPO, "MlpPolicy", "CartPole-v1", 4, 256, dict(n_steps=128, batch_size=64, n_epochs=2)),
    "lstm_cartpole": (contrib.RecurrentPPO, "MlpLstmPolicy", "CartPole-v1", None, 256,
                      dict(n_steps=128, batch_size=64, n_epochs=2, policy_kwargs={"lstm_hidden_size": 32})),
    "lstm_pendulum": (contrib.RecurrentPPO, "MlpLstmPolicy", "Pendulum-v1", None, 256,
                      dict(n_steps=128, batch_size=64, n_epochs=1,
                           policy_kwargs={"lstm_hidden_size": 16, "n_lstm_layers": 2})),
    "multidiscrete_switches": (sb3.PPO, "MlpPolicy", "Switches-v0", None, 128, dict(n_steps=64, batch_size=64)),
    "multibinary_lamps": (sb3.A2C, "MlpPolicy", "Lamps-v0", None, 128, dict(n_steps=16)),
}


def env_name(env_id: str) -> str:
    return env_id if env_id in ("CartPole-v1", "Pendulum-v1") else f"{MODULE}:{env_id}"


class Trained:
    def __init__(self, case: str, folder: Path):
        cls, policy, self.env_id, self.frames, steps, kwargs = JOURNEYS[case]
        venv = self.vec_env(1)
        self.model = cls(policy, venv, seed=0, verbose=0, device="cpu", **kwargs)
        self.model.learn(steps)
        self.zip = folder / f"{case}.zip"
        self.model.save(self.zip)
        self.recurrent = cls is contrib.RecurrentPPO

    def vec_env(self, n: int, seed: int = 0):
        venv = DummyVecEnv([lambda: gymnasium.make(self.env_id)] * n)
        venv.seed(seed)
        return VecFrameStack(venv, self.frames) if self.frames else venv


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return trained_once(tmp_path_factory, Trained)


def _raw(inner, i: int):
    """Env i's last observation as the environment gave it (before any SB3 wrapper)."""
    if None in inner.buf_obs:
        return inner.buf_obs[None][i].copy()
    return {key: value[i].copy() for key, value in inner.buf_obs.items()}


def rollout_parity(model: Trained, agent) -> tuple[int, int, float]:
    """(observations compared, differing actions, max |Δ|): SB3 on its own VecEnv (VecFrameStack, VecTransposeImage,
    its recurrent state) against the packaged agent fed the raw single observations of the same envs, reset()
    per env at each episode start. One agent per env, as a runtime node would run it."""
    venv = model.vec_env(ENVS, seed=3)
    inner = venv.venv if model.frames else venv
    agents = [agentpkg.load(agent.source) for _ in range(ENVS)]
    obs = venv.reset()
    raw = [_raw(inner, i) for i in range(ENVS)]
    state, starts = None, np.ones(ENVS, dtype=bool)
    differ, worst, count = 0, 0.0, 0
    for _ in range(STEPS):
        if model.recurrent:
            expected, state = model.model.predict(obs, state=state, episode_start=starts, deterministic=True)
        else:
            expected, _ = model.model.predict(obs, deterministic=True)
        for i in range(ENVS):
            if starts[i]:
                agents[i].reset()
            got = agents[i].act(raw[i])
            want = np.asarray(expected[i])
            if got.dtype.kind in "iu":
                differ += int(np.any(got.reshape(-1) != want.reshape(-1)))
            else:
                worst = max(worst, float(np.max(np.abs(got.reshape(-1) - want.reshape(-1)))))
            count += 1
        obs, _, dones, _ = venv.step(expected)
        raw = [_raw(inner, i) for i in range(ENVS)]
        starts = np.asarray(dones, dtype=bool)
    return count, differ, worst


@pytest.mark.parametrize("case", list(JOURNEYS))
def test_journey_export_verify_publish_install_load_parity_eval(case, trained, tmp_path):
    model = trained(case)
    folder = tmp_path / case
    exported = json.loads(cli("export", model.zip, folder, "--env", env_name(model.env_id), "--name", case,
                              "--rate", 20, "--json"))
    manifest = parse_manifest((folder / "agent.toml").read_text(), "agent.toml")
    assert exported["parity_samples"] == 1000 and (exported["differing_actions"] if exported["discrete"]
                                                   else exported["max_abs_diff"]) < 1e-4
    assert json.loads(cli("verify", folder, "--json"))["ok"]
    env = gymnasium.make(model.env_id)
    ports = {p.name: p for p in manifest.ports}
    single = env.observation_space
    if isinstance(single, gymnasium.spaces.Dict):  # one port per key, an image port for the image
        assert {p.name: list(p.shape) for p in manifest.input_ports} == {k: list(v.shape) for k, v in single.items()}
        assert ports["camera"].type == "image" and ports["position"].type == "vector"
        single = single["camera"]
    else:
        assert list(manifest.input_ports[0].shape) == list(single.shape)  # the port takes one raw observation
    if model.frames:
        history = ports["observation_history"]
        assert (history.type, history.frames, history.stacks) == ("observation_history", model.frames, "observation")
        if manifest.input_ports[0].range is not None:  # the bounds of one observation, in its own layout
            assert np.allclose(manifest.input_ports[0].bounds()[0], np.ravel(single.low))
    if "pixels" in case:
        port = manifest.input_ports[0]  # the image (a Dict's keys sorted: camera first)
        assert (port.type, port.dtype, port.layout) == ("image", "uint8", "HWC")
        assert port.encoding == ("rgb8" if single.shape[-1] == 3 else "mono8")
    if model.recurrent:
        assert [b.port for b in manifest.policy.state] == ["lstm_hidden", "lstm_cell"]
    assert manifest.training.algorithm == type(model.model).__name__
    assert manifest.training.library == ("sb3-contrib" if model.recurrent else "stable-baselines3")

    cli("publish", folder)
    installed = json.loads(cli("install", f"{case}@^0.1", "--json"))[0]
    agent = agentpkg.load(f"{case}@^0.1")
    assert agent.sha256 == installed["sha256"]
    count, differ, worst = rollout_parity(model, agent)
    print(f"\nparity {case}: {count} real observations, {differ} differing actions, max |Δ| = {worst:.3g}")
    assert count >= 1000 and differ == 0 and worst < 1e-4

    result = json.loads(cli("eval", f"{case}@^0.1", "--episodes", 2, "--seed", 5, "--json"))
    assert result["episodes"] == 2 and all(np.isfinite(result["returns"]))

    # as_gymnasium_policy takes the environment's raw observations too, and acts as the model does
    if not model.recurrent and not model.frames:
        policy, env = agentpkg.as_gymnasium_policy(agent, env), gymnasium.make(model.env_id)
        obs, _ = env.reset(seed=2)
        for _ in range(20):
            action = policy(obs)
            assert np.array_equal(np.asarray(action), np.asarray(model.model.predict(obs, deterministic=True)[0]))
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                obs, _ = env.reset()


# name: (algorithm class, env id, training steps, kwargs)
FEED_FORWARD = {
    "TRPO": (contrib.TRPO, "CartPole-v1", 128, dict(n_steps=64, batch_size=64)),
    "MaskablePPO": (contrib.MaskablePPO, "CartPole-v1", 0, dict(n_steps=64, batch_size=64)),
    "QRDQN": (contrib.QRDQN, "CartPole-v1", 64, dict(learning_starts=16, policy_kwargs={"n_quantiles": 7})),
    "TQC": (contrib.TQC, "Pendulum-v1", 64, dict(learning_starts=16, policy_kwargs={"n_critics": 2})),
    "CrossQ": (contrib.CrossQ, "Pendulum-v1", 64, dict(learning_starts=16)),
    "ARS": (contrib.ARS, "Pendulum-v1", 400, dict(n_delta=2)),
    "ARSLinear": (contrib.ARS, "Pendulum-v1", 400, dict(n_delta=2, policy="LinearPolicy")),
    "DDPG": (sb3.DDPG, "Pendulum-v1", 64, dict(learning_starts=16)),
}


@pytest.mark.parametrize("label", list(FEED_FORWARD))
def test_every_feed_forward_algorithm_exports_labelled_with_parity(label, tmp_path):
    torch.set_num_threads(1)
    cls, env_id, steps, kwargs = FEED_FORWARD[label]
    kwargs = dict(kwargs)
    policy = kwargs.pop("policy", "MlpPolicy")
    model = cls(policy, env_id, seed=0, verbose=0, device="cpu", **kwargs)
    if steps:  # MaskablePPO needs masks to learn; untrained, its predict without masks is still a policy
        model.learn(steps)
    model.save(tmp_path / "model.zip")
    result = export_sb3(tmp_path / "model.zip", tmp_path / "out", env_id=env_id, rate_hz=20)
    name = cls.__name__
    assert result.algorithm == name and (result.mismatches == 0 if result.discrete else result.max_abs_diff < 1e-4)
    manifest = parse_manifest((tmp_path / "out" / "agent.toml").read_text(), "agent.toml")
    library = "sb3-contrib" if cls.__module__.startswith("sb3_contrib") else "stable-baselines3"
    assert (manifest.training.algorithm, manifest.training.library) == (name, library)
    agent = agentpkg.load(tmp_path / "out")
    env = gymnasium.make(env_id)
    env.observation_space.seed(1)
    observations = np.stack([env.observation_space.sample() for _ in range(1000)])
    expected, _ = model.predict(observations, deterministic=True)
    got = agent.act(observations)
    if result.discrete:
        assert int(np.sum(got.reshape(-1) != expected.reshape(-1))) == 0
    else:
        assert float(np.max(np.abs(got - expected))) < 1e-4


def test_a_her_trained_model_exports_without_its_replay_buffer(tmp_path):
    from stable_baselines3 import HerReplayBuffer

    torch.set_num_threads(1)
    model = sb3.SAC("MultiInputPolicy", "PointGoal-v0", replay_buffer_class=HerReplayBuffer, learning_starts=64,
                    seed=0, device="cpu", replay_buffer_kwargs={"n_sampled_goal": 2})
    model.learn(96)
    model.save(tmp_path / "her.zip")
    result = export_sb3(tmp_path / "her.zip", tmp_path / "out", env_id=env_name("PointGoal-v0"), rate_hz=20)
    assert result.algorithm == "SAC" and result.max_abs_diff < 1e-4
    agent = agentpkg.load(tmp_path / "out")
    assert sorted(agent.ports) == ["achieved_goal", "desired_goal", "observation"]


def test_a_frame_stack_without_env_is_declared_by_flag_and_ranges_follow_the_data(tmp_path, trained):
    model = trained("mlp_cartpole_stacked")
    out = tmp_path / "stacked"
    exported = export_sb3(model.zip, out, frame_stack=4, rate_hz=50, level="high")  # no environment to look at
    assert exported.discrete and exported.mismatches == 0
    manifest = parse_manifest((out / "agent.toml").read_text(), "agent.toml")
    observation, history = manifest.port("observation"), manifest.port("observation_history")
    single = gymnasium.make("CartPole-v1").observation_space
    # SB3's stacked space repeats each bound in place; the port holds one observation's bounds, in order
    if observation.range is not None:
        assert np.allclose(observation.bounds()[1], np.minimum(single.high, 3.4e38))
    assert history.shape == [16] and history.axis == 0 and history.frames == 4
    with pytest.raises(ExportError, match="3 frames do not divide"):
        export_sb3(model.zip, tmp_path / "w", frame_stack=3, rate_hz=50, level="high")
    with pytest.raises(ExportError, match="not copies of it stacked"):
        export_sb3(model.zip, tmp_path / "w", env_id="CartPole-v1", frame_stack=2, rate_hz=50)


def test_the_cli_reports_differing_actions_for_discrete_parity(tmp_path, trained):
    model = trained("multidiscrete_switches")
    out = RUNNER.invoke(cli_app.app, ["export", str(model.zip), str(tmp_path / "o"), "--env",
                                      env_name("Switches-v0"), "--rate", 20])
    assert out.exit_code == 0, out.output
    assert re.search(r"parity: 1000 observations, 0 differing actions", out.stdout)
    assert "max |Δ|" not in out.stdout


def test_a_policy_from_an_unknown_library_is_refused_naming_the_torchscript_path(tmp_path):
    import zipfile

    with zipfile.ZipFile(tmp_path / "model.zip", "w") as archive:
        archive.writestr("data", json.dumps({"policy_class": {"__module__": "my_rl_lib.policies"}}))
    with pytest.raises(ExportError) as caught:
        export_sb3(tmp_path / "model.zip", tmp_path / "out", env_id="CartPole-v1", rate_hz=20)
    assert "my_rl_lib" in caught.value.message and "RecurrentPPO" in caught.value.message
    assert "--torchscript" in (caught.value.hint or "")


@pytest.mark.parametrize("case", ["lstm_cartpole", "mlp_cartpole_stacked"])
def test_sb3_evaluate_policy_runs_the_exported_agent_as_it_runs_the_model(case, trained, tmp_path):
    """Agent.predict is SB3's: evaluate_policy on a VecEnv of 2 gives the model's returns, episode for episode
    (the recurrent state goes in and out of predict; the frame stack is the VecEnv's for the model, the agent's own)."""
    from stable_baselines3.common.evaluation import evaluate_policy

    model = trained(case)
    export_sb3(model.zip, tmp_path / "agent", env_id="CartPole-v1", rate_hz=50)
    agent = agentpkg.load(tmp_path / "agent")

    def returns(policy, stacked: bool) -> list[float]:
        venv = DummyVecEnv([lambda: gymnasium.make("CartPole-v1")] * 2)
        venv.seed(11)
        venv = VecFrameStack(venv, model.frames) if stacked else venv
        episode_returns, _ = evaluate_policy(policy, venv, n_eval_episodes=4, deterministic=True,
                                             return_episode_rewards=True)
        return episode_returns

    assert returns(agent, stacked=False) == returns(model.model, stacked=bool(model.frames))


def test_an_init_placeholder_rate_is_not_taken_for_the_authors(tmp_path, trained):
    """init writes 10 Hz with a TODO where the environment gives no render_fps; export does not keep it."""
    model = trained("multidiscrete_switches")
    folder = tmp_path / "switches"
    cli("init", folder, "--observation", "box:4:-1,1", "--action", "multidiscrete:3,2,4", "--env", "CartPole-v1")
    text = (folder / "agent.toml").read_text()
    text = text.replace('id = "CartPole-v1"', 'id = "Switches-v0"\nmodule = "tests.byo_envs"').replace(
        'version = "1"', 'version = "0"')
    text = re.sub(r"(?m)^hz = .*$", "hz = 10.0  # TODO: the rate the agent acts at (10 is a placeholder)", text)
    (folder / "agent.toml").write_text(text)  # as init writes it for an environment without render_fps
    out = RUNNER.invoke(cli_app.app, ["export", str(model.zip), str(folder), "--force"])
    assert out.exit_code == 0, out.output
    manifest = parse_manifest((folder / "agent.toml").read_text(), "agent.toml")
    assert manifest.rate.hz == 20.0  # Switches-v0's render_fps, not a placeholder
