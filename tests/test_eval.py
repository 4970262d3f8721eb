"""`agentpkg eval` and `agentpkg.evaluate`: the packaged ONNX policy in a Gymnasium env, checked, reproducible, recorded.

Agents here are hand-built from the env's spaces (`client.spaces.ports_for_spaces`) around small
ONNX models made without torch; two tiny envs registered below report success and, once, a NaN.
"""
from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from onnx import TensorProto, helper, numpy_helper
from typer.testing import CliRunner

import agentpkg
from agentpkg.client.cli import app as cli_app
from agentpkg.client.package import pack_folder
from agentpkg.client.spaces import ports_for_spaces
from agentpkg.manifests.errors import ConfigError, InterfaceMismatch, NotFound, RuntimeFailure
from tests.factory import mlp_onnx, write_agent
from tests.hostile import refused

cli_app._register()
RUNNER = CliRunner()


class LineEnv(gymnasium.Env):
    """Walk on a line from x = 0: action 1 steps right, 0 left; success is reaching x = 3 within 5 steps.

    The start is drawn from the reset seed, so success depends on the seed; `nan_at` returns a NaN
    observation at that step (an env bug the evaluation must report, not hide)."""

    observation_space = spaces.Box(-10.0, 10.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, nan_at: int | None = None):
        self.nan_at = nan_at

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.integers(-3, 3)), 0
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x += 1.0 if action == 1 else -1.0
        self.t += 1
        done = self.x >= 3 or self.t >= 5
        obs = np.array([np.nan if self.t == self.nan_at else self.x], np.float32)
        return obs, 1.0, done, False, {"is_success": self.x >= 3} if done else {}


class DictEnv(gymnasium.Env):
    """A Dict observation (two keys) and a Box action: the reward is the action itself."""

    observation_space = spaces.Dict({"pos": spaces.Box(-1.0, 1.0, (2,), np.float32),
                                     "vel": spaces.Box(-1.0, 1.0, (1,), np.float32)})
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        assert isinstance(action, np.ndarray) and action.dtype == np.float32 and action.shape == (1,)
        return self.observation_space.sample(), float(action[0]), False, False, {}


gymnasium.register("agentpkg_tests/Line-v0", entry_point=LineEnv, max_episode_steps=20)
gymnasium.register("agentpkg_tests/LineNaN-v0", entry_point=LineEnv, kwargs={"nan_at": 3}, max_episode_steps=20)
gymnasium.register("agentpkg_tests/Dict-v0", entry_point=DictEnv, max_episode_steps=7)


def right_onnx() -> bytes:
    """obs [B, 1] -> scores [B, 2] that always prefer action 1 (step right)."""
    w = numpy_helper.from_array(np.zeros((1, 2), np.float32), "w")
    b = numpy_helper.from_array(np.array([0.0, 1.0], np.float32), "b")
    graph = helper.make_graph([helper.make_node("MatMul", ["obs", "w"], ["m"]), helper.make_node("Add", ["m", "b"],
                               ["action"])], "right",
                              [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 1])],
                              [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2])], [w, b])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def dict_onnx() -> bytes:
    """pos [B, 2], vel [B, 1] -> tanh(sum of all three) [B, 1]."""
    ones = numpy_helper.from_array(np.ones((3, 1), np.float32), "ones")
    nodes = [helper.make_node("Concat", ["pos", "vel"], ["x"], axis=1), helper.make_node("MatMul", ["x", "ones"], ["s"]),
             helper.make_node("Tanh", ["s"], ["action"])]
    graph = helper.make_graph(nodes, "dict", [helper.make_tensor_value_info("pos", TensorProto.FLOAT, ["batch", 2]),
                                              helper.make_tensor_value_info("vel", TensorProto.FLOAT, ["batch", 1])],
                              [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 1])], [ones])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def gym_agent(folder: Path, env_id: str, onnx_bytes: bytes | None = None, name: str = "gym_test") -> Path:
    """An agent folder whose ports are the env's spaces (as `agentpkg init` declares them)."""
    env = gymnasium.make(env_id)
    ports, inputs, transform = ports_for_spaces(env.observation_space, env.action_space)
    action = next(p for p in ports if p["role"] == "action")
    if onnx_bytes is None:
        size = sum(int(np.prod(p["shape"])) for p in ports if p["role"] != "action")
        onnx_bytes = mlp_onnx(size, action["n"] if transform == "argmax" else action["shape"][0])
    manifest = {"name": name, "version": "1.0.0", "level": "low", "description": f"acts in {env_id}",
                "license": "MIT", "authors": ["tests"], "files": ["README.md"], "rate": {"hz": 50.0},
                "environment": {"id": env_id}, "ports": ports,
                "policy": {"file": "policy.onnx", "output": "action", "action": action["name"],
                           "transform": transform, "inputs": inputs}}
    return write_agent(folder, manifest, onnx_bytes)


def cli(*args) -> object:
    return RUNNER.invoke(cli_app.app, [str(a) for a in args])


def cli_error(*args) -> str:
    """The message of the project error a CLI call ends with (printed as one paragraph by `run_app`)."""
    result = cli(*args)
    assert result.exit_code == 1 and isinstance(result.exception, agentpkg.AgentpkgError), result.output
    return str(result.exception)


def manual_returns(agent: agentpkg.Agent, env_id: str, episodes: int, seed: int) -> list[float]:
    env = gymnasium.make(env_id)
    policy = agentpkg.as_gymnasium_policy(agent, env)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


def test_eval_cartpole_json_is_reproducible_and_matches_a_plain_loop(tmp_path):
    folder = gym_agent(tmp_path / "cart", "CartPole-v1")
    first = cli("eval", folder, "--env", "CartPole-v1", "--episodes", 4, "--seed", 5, "--json")
    assert first.exit_code == 0, first.output
    data = json.loads(first.stdout)
    again = json.loads(cli("eval", folder, "--env", "CartPole-v1", "-n", 4, "--seed", 5, "--json").stdout)
    assert data["returns"] == again["returns"] and data["lengths"] == again["lengths"]
    assert data["returns"] == manual_returns(agentpkg.load(folder), "CartPole-v1", 4, 5)
    assert (data["episodes"], data["seed"], data["env_id"], data["env_version"], data["max_steps"]) == \
        (4, 5, "CartPole-v1", 1, 500)
    assert data["mean_return"] == pytest.approx(np.mean(data["returns"]))
    assert data["std_return"] == pytest.approx(np.std(data["returns"]))
    assert data["success_rate"] is None and data["written"] is None
    assert data["sha256"] == pack_folder(folder, tmp_path / "cart.agent").sha256


def test_eval_pendulum_through_the_api_gives_box_actions(tmp_path):
    agent = agentpkg.load(gym_agent(tmp_path / "pend", "Pendulum-v1"))
    result = agentpkg.evaluate(agent, "Pendulum-v1", episodes=2, seed=1)
    assert result.lengths == [200, 200] and result.where == f"Pendulum-v1 (gymnasium {gymnasium.__version__})"
    assert result.returns == manual_returns(agent, "Pendulum-v1", 2, 1)
    policy = agentpkg.as_gymnasium_policy(agent, gymnasium.make("Pendulum-v1"))
    action = policy(np.array([1.0, 0.0, 0.5], np.float32))
    assert isinstance(action, np.ndarray) and action.dtype == np.float32 and action.shape == (1,)


def test_eval_text_output_and_the_default_env_from_the_manifest(tmp_path):
    folder = gym_agent(tmp_path / "line", "agentpkg_tests/Line-v0", right_onnx())
    result = cli("eval", folder, "--episodes", 6, "--seed", 0)
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0] == f"gym_test 1.0.0 in agentpkg_tests/Line-v0 (gymnasium {gymnasium.__version__}), 6 episodes " \
                       "(seeds 0..5):"
    assert lines[1].startswith("mean return ") and ", success rate " in lines[1]
    assert lines[2].startswith("package sha256 ")


def test_eval_reports_the_success_rate_the_env_gives(tmp_path):
    agent = agentpkg.load(gym_agent(tmp_path / "line", "agentpkg_tests/Line-v0", right_onnx()))
    result = agentpkg.evaluate(agent, "agentpkg_tests/Line-v0", episodes=12, seed=0)
    # always stepping right from a start in [-3, 2]: success within 5 steps unless it starts at -3
    env = gymnasium.make("agentpkg_tests/Line-v0")
    starts = [int(env.reset(seed=s)[0][0]) for s in range(12)]
    assert result.successes == [s > -3 for s in starts]
    assert result.success_rate == pytest.approx(np.mean([s > -3 for s in starts]))
    assert 0 < result.success_rate < 1


def test_eval_maps_a_dict_observation_to_ports_by_key(tmp_path):
    agent = agentpkg.load(gym_agent(tmp_path / "dict", "agentpkg_tests/Dict-v0", dict_onnx()))
    assert list(agent.ports) == ["pos", "vel"]
    result = agentpkg.evaluate(agent, "agentpkg_tests/Dict-v0", episodes=2, seed=3)
    assert result.lengths == [7, 7]
    env = gymnasium.make("agentpkg_tests/Dict-v0")
    obs, _ = env.reset(seed=0)
    expected = np.tanh(obs["pos"].sum() + obs["vel"].sum())
    assert agentpkg.as_gymnasium_policy(agent, env)(obs) == pytest.approx([expected], abs=1e-6)


def test_eval_lists_every_space_mismatch_before_running(tmp_path):
    folder = gym_agent(tmp_path / "cart", "CartPole-v1")
    message = cli_error("eval", folder, "--env", "Pendulum-v1")
    # both ends are wrong (the observation's shape, the action's kind): both are listed
    assert "gym_test 1.0.0 does not fit Pendulum-v1 (" in message
    assert "port 'observation' (vector [4] float32 1) vs the environment's Box" in message
    assert "shape differs: [4] vs [3]" in message
    assert "action port 'action' (discrete_action [1] int64 1) vs the environment's Box" in message
    assert "type differs: discrete_action" in message
    refused(lambda: agentpkg.as_gymnasium_policy(agentpkg.load(folder), gymnasium.make("Pendulum-v1")),
            InterfaceMismatch, r"does not fit Pendulum-v1 \(\d problems\)")


def test_eval_write_appends_an_entry_and_keeps_the_rest_of_the_file(tmp_path):
    folder = gym_agent(tmp_path / "cart", "CartPole-v1")
    manifest = folder / "agent.toml"
    manifest.write_text(manifest.read_text() + "# the author's comment stays\n")
    before = manifest.read_text()
    digest = agentpkg.load(folder).sha256
    result = cli("eval", folder, "--env", "CartPole-v1", "-n", 3, "--seed", 2, "--write")
    assert result.exit_code == 0, result.output
    assert f"recorded as [[evaluation]] mean_return in {manifest}" in result.stdout
    after = manifest.read_text()
    assert after.startswith(before)
    entry = tomllib.loads(after)["evaluation"][-1]
    assert (entry["metric"], entry["episodes"], entry["where"]) == \
        ("mean_return", 3, f"CartPole-v1 (gymnasium {gymnasium.__version__})")
    details = entry["details"]
    assert details["seed"] == 2 and details["package_sha256"] == digest and details["env_id"] == "CartPole-v1"
    assert details["policy_sha256"] == hashlib.sha256((folder / "policy.onnx").read_bytes()).hexdigest()
    assert {"date", "std_return", "mean_length", "env_version"} <= set(details)
    assert "success_rate" not in details  # CartPole reports none
    assert cli("verify", folder).exit_code == 0
    assert cli("eval", folder, "--env", "CartPole-v1", "-n", 1, "--write").exit_code == 0
    assert len(tomllib.loads(manifest.read_text())["evaluation"]) == 2


def test_eval_write_rewrites_a_manifest_it_cannot_append_to(tmp_path):
    folder = gym_agent(tmp_path / "cart", "CartPole-v1")
    # an inline array: a later [[evaluation]] table cannot extend it
    text = 'evaluation = [{metric = "old", value = 1.0, episodes = 1, where = "here"}]\n'
    (folder / "agent.toml").write_text(text + (folder / "agent.toml").read_text())
    assert cli("eval", folder, "--env", "CartPole-v1", "-n", 1, "--write").exit_code == 0
    metrics = [e["metric"] for e in tomllib.loads((folder / "agent.toml").read_text())["evaluation"]]
    assert metrics == ["old", "mean_return"]


def test_eval_write_only_records_into_a_folder(tmp_path, registry_env):
    folder = gym_agent(tmp_path / "cart", "CartPole-v1")
    packed = pack_folder(folder, tmp_path / "cart.agent")
    for target in (packed.path, "gym_test@^1"):
        message = cli_error("eval", target, "--env", "CartPole-v1", "--write")
        assert "--write records the result in an agent folder's agent.toml" in message
        assert "Published versions are immutable" in message


def test_eval_runs_an_installed_agent_by_name(tmp_path, registry_env):
    folder = gym_agent(tmp_path / "cart", "CartPole-v1")
    with registry_env.open() as registry:
        published = registry.publish(folder)
    data = json.loads(cli("eval", "gym_test@^1", "-n", 2, "--json").stdout)
    assert data["sha256"] == published.sha256 and data["env_id"] == "CartPole-v1"


@pytest.mark.parametrize("args, message", [
    (["--episodes", 0], "--episodes 0: give between 1 and 100,000 episodes"),
    (["--episodes", 100_001], "--episodes 100001: give between 1 and 100,000 episodes"),
    (["--max-steps", 0], "--max-steps 0: give between 1 and 1,000,000 steps per episode"),
    (["--seed", -1], "--seed -1: seeds are non-negative integers (episode i uses seed + i)"),
    (["--env", "CartPol-v1"], "environment CartPol-v1: gymnasium cannot make it: Environment `CartPol` doesn't exist. "
                              "Did you mean: `CartPole`?"),
    (["--env", "no_such_module:Env-v0"], "environment no_such_module:Env-v0: No module named 'no_such_module'"),
    (["--env", "a/b:Env-v0"], "--env 'a/b:Env-v0': 'a/b' is not a Python module name"),
    (["--env-entry-point", "my_envs.Corridor"], "--env-entry-point 'my_envs.Corridor' is not MODULE:Class"),
    (["--env", "CartPole-v1", "--env-entry-point", "m:C"], "both name the environment: give one"),
])
def test_eval_refuses_bad_arguments(tmp_path, args, message):
    folder = gym_agent(tmp_path / "cart", "CartPole-v1")
    assert message in cli_error("eval", folder, *args)


def test_eval_max_steps_bounds_each_episode(tmp_path):
    agent = agentpkg.load(gym_agent(tmp_path / "pend", "Pendulum-v1"))
    result = agentpkg.evaluate(agent, "Pendulum-v1", episodes=2, seed=0, max_steps=5)
    assert result.lengths == [5, 5] and result.max_steps == 5


def test_eval_needs_an_env_for_an_agent_that_declares_none(agent_dir):
    assert "reach_test 1.0.0 declares no environment: give one with --env ENV_ID" in cli_error("eval", agent_dir)
    refused(lambda: agentpkg.evaluate(agentpkg.load(agent_dir), "CartPole-v1", episodes=1), InterfaceMismatch,
            r"reach_test 1\.0\.0 has 2 input ports|does not fit CartPole-v1")


def test_eval_says_where_an_env_broke(tmp_path):
    agent = agentpkg.load(gym_agent(tmp_path / "line", "agentpkg_tests/LineNaN-v0", right_onnx()))
    refused(lambda: agentpkg.evaluate(agent, "agentpkg_tests/LineNaN-v0", episodes=3, seed=0), RuntimeFailure,
            r"agentpkg_tests/LineNaN-v0, episode \d \(seed \d\), step 3: gym_test 1\.0\.0: act\(\) got 1 wrong input:"
            r"\n  - 'observation' .*: value at index \[0\] is nan")


def test_evaluate_refuses_out_of_bounds_counts_without_making_the_env(tmp_path):
    agent = agentpkg.load(gym_agent(tmp_path / "cart", "CartPole-v1"))
    refused(lambda: agentpkg.evaluate(agent, "CartPole-v1", episodes=-1), ConfigError, r"--episodes -1")
    refused(lambda: agentpkg.evaluate(agent, "Nope-v0", episodes=1), NotFound, r"environment Nope-v0")


def test_a_module_goes_in_its_own_field_never_in_the_id(tmp_path):
    folder = gym_agent(tmp_path / "cart", "CartPole-v1")
    text = (folder / "agent.toml").read_text().replace('id = "CartPole-v1"', 'id = "os:CartPole-v1"')
    (folder / "agent.toml").write_text(text)
    message = cli_error("eval", folder, "-n", 1)
    assert "'os:CartPole-v1' is not a Gymnasium environment id" in message
    assert "a module to import goes in `module`" in message
