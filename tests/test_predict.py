"""`Agent.predict`: a packaged agent in place of a Stable-Baselines3 model, under SB3's own `evaluate_policy`.

Feed-forward agents are real SB3 models (DQN trained briefly on CartPole, PPO on Pendulum, a
MultiInputPolicy on a Dict env with a Discrete key) exported with `export_sb3`, compared with the
model's own `predict` (shapes, dtypes, values) and run by `evaluate_policy` on a DummyVecEnv of
several envs next to the model itself. The recurrent agent is a torch GRU exported to ONNX by hand
with a `[[policy.state]]`; its per-env state and `episode_start` resets are checked against stepping
the torch module directly, env by env.
"""
from __future__ import annotations

import io
import warnings

import gymnasium as gym
import numpy as np
import pytest
import tomli_w

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402

import agentpkg  # noqa: E402
from agentpkg.client.export import export_sb3  # noqa: E402
from agentpkg.manifests.errors import InterfaceMismatch  # noqa: E402
from tests.hostile import refused  # noqa: E402

torch.set_num_threads(1)
ENVS = 3


def _export(tmp_path_factory, name: str, model, env_id: str):
    folder = tmp_path_factory.mktemp(name)
    model.save(folder / "model.zip")
    export_sb3(folder / "model.zip", folder / "agent", env_id=env_id, rate_hz=50.0)
    return model, agentpkg.load(folder / "agent")


@pytest.fixture(scope="module")
def dqn_cartpole(tmp_path_factory):
    model = sb3.DQN("MlpPolicy", "CartPole-v1", seed=0, device="cpu", learning_starts=100, train_freq=4)
    model.learn(600)
    return _export(tmp_path_factory, "dqn", model, "CartPole-v1")


@pytest.fixture(scope="module")
def ppo_pendulum(tmp_path_factory):
    return _export(tmp_path_factory, "ppo", sb3.PPO("MlpPolicy", "Pendulum-v1", seed=0, device="cpu"), "Pendulum-v1")


class CellEnv(gym.Env):
    """A Dict observation with a Discrete key (SB3 one-hot encodes it), MultiBinary int8s and a Box action."""

    def __init__(self):
        self.observation_space = gym.spaces.Dict({"cell": gym.spaces.Discrete(5), "bits": gym.spaces.MultiBinary(3),
                                                  "pos": gym.spaces.Box(-1.0, 1.0, (2,), np.float32)})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, True, {}


gym.register("agentpkg_tests/Cell-v0", entry_point=CellEnv)


@pytest.fixture(scope="module")
def ppo_cells(tmp_path_factory):
    model = sb3.PPO("MultiInputPolicy", CellEnv(), seed=0, device="cpu", n_steps=64, batch_size=64)
    return _export(tmp_path_factory, "cells", model, "agentpkg_tests/Cell-v0")


def _same_prediction(model, agent, obs, exact: bool) -> None:
    expected, _ = model.predict(obs, deterministic=True)
    action, state = agent.predict(obs)
    assert state is None
    assert type(action) is np.ndarray and action.shape == expected.shape and action.dtype == expected.dtype
    if exact:
        np.testing.assert_array_equal(action, expected)
    else:
        np.testing.assert_allclose(action, expected, atol=1e-5)


# --- feed-forward agents ---------------------------------------------------------------------------

def test_a_discrete_action_is_shaped_as_sb3_predict_shapes_it(dqn_cartpole):
    model, agent = dqn_cartpole
    obs = make_vec_env("CartPole-v1", n_envs=ENVS, seed=0).reset()
    _same_prediction(model, agent, obs, exact=True)  # [n_envs] int64
    _same_prediction(model, agent, obs[0], exact=True)  # one observation: a 0-d int64 array
    assert agent.predict(obs[0])[0].shape == () and agent.predict(obs)[0].shape == (ENVS,)


def test_a_box_action_is_shaped_as_sb3_predict_shapes_it(ppo_pendulum):
    model, agent = ppo_pendulum
    obs = make_vec_env("Pendulum-v1", n_envs=ENVS, seed=0).reset()
    _same_prediction(model, agent, obs, exact=False)  # [n_envs, 1] float32
    _same_prediction(model, agent, obs[1], exact=False)  # [1]
    _same_prediction(model, agent, obs.astype(np.float64), exact=False)  # the checked path converts


def test_a_dict_observation_with_a_discrete_key_batches_as_in_sb3(ppo_cells):
    model, agent = ppo_cells
    space = CellEnv().observation_space
    space.seed(0)
    batch = {"cell": np.array([0, 3, 4, 1]), "bits": np.stack([space["bits"].sample() for _ in range(4)]),
             "pos": np.stack([space["pos"].sample() for _ in range(4)])}
    _same_prediction(model, agent, batch, exact=False)  # cell [4]: four envs, as SB3 reads it
    one = {"cell": 2, "bits": batch["bits"][0], "pos": batch["pos"][0]}
    _same_prediction(model, agent, one, exact=False)  # an int: one observation
    _same_prediction(model, agent, {**one, "cell": np.array(2)}, exact=False)
    _same_prediction(model, agent, {**one, "cell": np.int64(2)}, exact=False)
    refused(lambda: agent.predict({**one, "cell": 2.5}), InterfaceMismatch, r"got float 2\.5; expected integers")


@pytest.mark.parametrize("fixture, env_id", [("dqn_cartpole", "CartPole-v1"), ("ppo_pendulum", "Pendulum-v1")])
def test_sb3_evaluate_policy_runs_a_packaged_agent_like_the_model(request, fixture, env_id):
    model, agent = request.getfixturevalue(fixture)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # evaluate_policy's note that the envs are not Monitor-wrapped
        ours = evaluate_policy(agent, make_vec_env(env_id, n_envs=ENVS, seed=7), n_eval_episodes=5,
                               return_episode_rewards=True)
        theirs = evaluate_policy(model, make_vec_env(env_id, n_envs=ENVS, seed=7), n_eval_episodes=5,
                                 return_episode_rewards=True)
    assert ours[1] == theirs[1]  # the same episode lengths, env by env
    np.testing.assert_allclose(ours[0], theirs[0], rtol=1e-5)


def test_deterministic_false_warns_once_and_acts_deterministically(dqn_cartpole):
    _, agent = dqn_cartpole
    obs = np.zeros(4, np.float32)
    with pytest.warns(UserWarning, match=r"predict\(deterministic=False\) gives the deterministic action"):
        action, _ = agent.predict(obs, deterministic=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert agent.predict(obs, deterministic=False)[0] == action == agent.predict(obs)[0]


def test_a_wrong_observation_is_refused_naming_predict(dqn_cartpole):
    _, agent = dqn_cartpole
    refused(lambda: agent.predict(np.zeros(3, np.float32)), InterfaceMismatch,
            r"predict\(\) got 1 wrong input:\n  - 'observation' .*got shape \[3\]; expected \[4\]")
    refused(lambda: agent.predict(np.full(4, np.nan, np.float32)), InterfaceMismatch, r"is nan")


# --- a recurrent agent, built by hand ----------------------------------------------------------------

HIDDEN, INITIAL = 8, 0.5


class GruPolicy(torch.nn.Module):
    """obs [B, 4], h_in [B, 8] -> logits [B, 2], h_out [B, 8]: the action depends on every observation so far."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.cell, self.head = torch.nn.GRUCell(4, HIDDEN), torch.nn.Linear(HIDDEN, 2)

    def forward(self, obs, h):
        h = self.cell(obs, h)
        return self.head(h), h


def gru_manifest() -> dict:
    return {"name": "gru_cartpole", "version": "0.1.0", "level": "low", "description": "A recurrent test policy.",
            "license": "MIT", "authors": ["tests"], "rate": {"hz": 50.0}, "environment": {"id": "CartPole-v1"},
            "policy": {"file": "policy.onnx", "output": "logits", "action": "action", "transform": "argmax",
                       "inputs": [{"name": "obs", "ports": ["observation"]}],
                       "state": [{"port": "memory", "input": "h_in", "output": "h_out"}]},
            "ports": [{"name": "observation", "type": "vector", "shape": [4]},
                      {"name": "memory", "role": "state", "type": "recurrent_state", "shape": [HIDDEN],
                       "initial": INITIAL},
                      {"name": "action", "role": "action", "type": "discrete_action", "shape": [1], "dtype": "int64",
                       "n": 2}]}


@pytest.fixture(scope="module")
def gru(tmp_path_factory):
    module = GruPolicy().eval()
    return module, agentpkg.load(gru_folder(tmp_path_factory.mktemp("gru"), gru_manifest(), module))


def gru_folder(parent, manifest: dict, module) -> object:
    folder = parent / manifest["name"]
    folder.mkdir()
    (folder / "agent.toml").write_text(tomli_w.dumps(manifest))
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's notes
        torch.onnx.export(module, (torch.zeros(1, 4), torch.zeros(1, HIDDEN)), buffer, input_names=["obs", "h_in"],
                          output_names=["logits", "h_out"], opset_version=17, dynamo=False,
                          dynamic_axes={n: {0: "batch"} for n in ("obs", "h_in", "logits", "h_out")})
    (folder / "policy.onnx").write_bytes(buffer.getvalue())
    return folder


class TorchReference:
    """SB3's predict contract implemented on the torch module itself: the reference evaluate_policy runs."""

    def __init__(self, module):
        self.module = module

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        h = np.full((len(obs), HIDDEN), INITIAL, np.float32) if state is None else state[0].copy()
        if episode_start is not None:
            h[np.asarray(episode_start, bool)] = INITIAL
        with torch.no_grad():
            logits, h = self.module(torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(h))
        return logits.argmax(dim=1).numpy(), (h.numpy(),)


def test_recurrent_predict_carries_one_state_per_env_and_resets_rows_at_episode_start(gru):
    module, agent = gru
    env = make_vec_env("CartPole-v1", n_envs=ENVS, seed=3)
    obs, state, starts = env.reset(), None, np.ones(ENVS, bool)
    h = np.full((ENVS, HIDDEN), INITIAL, np.float32)
    resets = 0
    for _ in range(150):
        action, state = agent.predict(obs, state=state, episode_start=starts)
        h[starts] = INITIAL  # the torch module, stepped env by env
        for i in range(ENVS):
            with torch.no_grad():
                logits, row = module(torch.as_tensor(obs[i:i + 1]), torch.as_tensor(h[i:i + 1]))
            h[i] = row.numpy()[0]
            assert action[i] == int(logits.argmax())
        assert isinstance(state, tuple) and len(state) == 1 and state[0].shape == (ENVS, HIDDEN)
        np.testing.assert_allclose(state[0], h, atol=1e-5)
        assert action.shape == (ENVS,) and action.dtype == np.int64
        obs, _, dones, _ = env.step(action)
        starts = dones
        resets += int(dones.sum())
    assert resets >= ENVS  # episodes ended at different steps in different envs: rows were reset alone


def test_sb3_evaluate_policy_runs_a_recurrent_agent_like_the_torch_module(gru):
    module, agent = gru
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours = evaluate_policy(agent, make_vec_env("CartPole-v1", n_envs=ENVS, seed=11), n_eval_episodes=6,
                               return_episode_rewards=True)
        reference = evaluate_policy(TorchReference(module), make_vec_env("CartPole-v1", n_envs=ENVS, seed=11),
                                    n_eval_episodes=6, return_episode_rewards=True)
    assert ours == reference and len(set(ours[1])) > 1


def test_recurrent_predict_is_stateless_and_leaves_act_state_alone(gru):
    _, agent = gru
    rng = np.random.default_rng(0)
    observations = rng.normal(size=(4, 4)).astype(np.float32)
    agent.reset()
    alone = [agent.act(o) for o in observations]
    agent.reset()
    mixed = []
    for o in observations:
        mixed.append(agent.act(o))
        agent.predict(rng.normal(size=(2, 4)).astype(np.float32))  # between act calls: changes nothing there
    np.testing.assert_array_equal(alone, mixed)
    # the same state in, the same action and state out: nothing is kept between calls
    _, state = agent.predict(observations[:2])
    first = agent.predict(observations[2:], state=state)
    again = agent.predict(observations[2:], state=state)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1][0], again[1][0])
    # one observation: a 0-d action and a state of one row
    action, one = agent.predict(observations[0])
    assert action.shape == () and one[0].shape == (1, HIDDEN)


def test_a_state_declared_never_reset_survives_episode_start(gru, tmp_path):
    module, _ = gru
    manifest = gru_manifest()
    manifest["ports"][1]["reset"] = "never"
    agent = agentpkg.load(gru_folder(tmp_path, manifest, module))
    obs = np.ones((2, 4), np.float32)
    _, state = agent.predict(obs)
    kept = agent.predict(obs, state=state, episode_start=[True, False])
    np.testing.assert_array_equal(kept[1][0], agent.predict(obs, state=state)[1][0])
    _, reset = gru[1].predict(obs, state=state, episode_start=[True, False])  # declared "episode": row 0 restarts
    np.testing.assert_array_equal(reset[0][0], gru[1].predict(obs[:1])[1][0][0])


@pytest.mark.parametrize("state, starts, message", [
    ((np.zeros((2, HIDDEN)),), None, r"predict\(\) got state 'memory' of shape \[2, 8\], and this call needs "
                                     r"\[3, 8\]: one row per env of the observation \(3\)"),
    ((np.zeros((3, HIDDEN)), np.zeros((3, HIDDEN))), None, r"got a state of type tuple with 2 parts; this agent "
                                                           r"carries 1 \(memory \[8\]\)"),
    ("hidden", None, r"got a state of type str; this agent carries 1"),
    ((np.full((3, HIDDEN), np.nan),), None, r"state 'memory' with values that are not finite"),
    (None, [True, False], r"got episode_start of shape \[2\]; this call has 3 envs"),
])
def test_a_wrong_state_or_episode_start_is_refused_saying_what_fits(gru, state, starts, message):
    _, agent = gru
    refused(lambda: agent.predict(np.zeros((3, 4), np.float32), state=state, episode_start=starts),
            InterfaceMismatch, message)
