"""`as_gymnasium_policy`: env observations brought to the ports' dtypes up front, so they take the runner's fast
path, with the same actions as `act` and the same refusals, naming what the env gave.

The agents are hand-built from the env's spaces (`client.spaces.ports_for_spaces`) around small ONNX
models made without torch, for a Dict env of every observation kind and a Discrete-observation env.
"""
from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from onnx import TensorProto, helper, numpy_helper

import agentpkg
from agentpkg.client.spaces import ports_for_spaces
from agentpkg.manifests.errors import InterfaceMismatch
from tests.factory import mlp_onnx, write_agent
from tests.hostile import refused


class AllKindsEnv(gymnasium.Env):
    """One key per observation kind: a float32 Box, a Discrete index, MultiBinary and MultiDiscrete integers."""

    def __init__(self):
        self.observation_space = spaces.Dict({
            "pos": spaces.Box(-1.0, 1.0, (2,), np.float32), "cell": spaces.Discrete(4),
            "bits": spaces.MultiBinary(3), "md": spaces.MultiDiscrete([3, 2])})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, True, {}


def dict_onnx(ports: list[dict], out: int) -> bytes:
    """One input per port, as an SB3 export has them (an index port int64 [B, 1]), cast, concatenated ->
    tanh(x W) [B, out]."""
    size = sum(int(np.prod(p["shape"])) for p in ports)
    nodes, names, inputs = [], [], []
    for port in ports:
        integer = port["dtype"] == "int64"
        inputs.append(helper.make_tensor_value_info(port["name"], TensorProto.INT64 if integer else TensorProto.FLOAT,
                                                    ["batch", *port["shape"]]))
        if integer:
            nodes.append(helper.make_node("Cast", [port["name"]], [f"{port['name']}_f"], to=TensorProto.FLOAT))
        names.append(f"{port['name']}_f" if integer else port["name"])
    w = numpy_helper.from_array(np.random.default_rng(0).normal(size=(size, out)).astype(np.float32), "w")
    nodes += [helper.make_node("Concat", names, ["x"], axis=1), helper.make_node("MatMul", ["x", "w"], ["m"]),
              helper.make_node("Tanh", ["m"], ["action"])]
    graph = helper.make_graph(nodes, "dict", inputs, [helper.make_tensor_value_info("action", TensorProto.FLOAT,
                                                                                     ["batch", out])], [w])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def _agent(tmp_path, env: gymnasium.Env) -> agentpkg.Agent:
    ports, inputs, transform = ports_for_spaces(env.observation_space, env.action_space)
    action = ports[-1]
    size = sum(int(np.prod(p["shape"])) for p in ports[:-1])
    out = action["n"] if transform == "argmax" else action["shape"][0]
    manifest = {"name": "gym_test", "version": "1.0.0", "level": "low", "description": "a test policy",
                "license": "MIT", "authors": ["tests"], "files": ["README.md"], "rate": {"hz": 50.0},
                "environment": {"id": "Test-v0"}, "ports": ports,
                "policy": {"file": "policy.onnx", "output": "action", "action": action["name"], "transform": transform,
                           "inputs": inputs}}
    if len(inputs) > 1:
        onnx_bytes = dict_onnx([p for p in ports[:-1]], out)
    else:
        integer = ports[0]["dtype"] == "int64"  # a Discrete observation: an int64 input
        onnx_bytes = mlp_onnx(size, out, in_type=TensorProto.INT64 if integer else TensorProto.FLOAT)
    return agentpkg.load(write_agent(tmp_path / "agent", manifest, onnx_bytes))


def test_every_observation_kind_gives_the_actions_act_gives(tmp_path):
    env = AllKindsEnv()
    agent = _agent(tmp_path, env)
    policy = agentpkg.as_gymnasium_policy(agent, env)
    env.observation_space.seed(0)
    for _ in range(20):
        obs = env.observation_space.sample()
        action = policy(obs)
        np.testing.assert_array_equal(action, agent.act(dict(obs)))  # act converts port by port (checked path)
        assert action.dtype == np.float32 and action.shape == (2,)


def test_a_discrete_observation_gives_the_actions_act_gives(tmp_path):
    env = gymnasium.make("FrozenLake-v1")
    agent = _agent(tmp_path, env)
    policy = agentpkg.as_gymnasium_policy(agent, env)
    for cell in (0, np.int64(7), 15):
        action = policy(cell)
        assert type(action) is int and action == int(agent.act(int(cell))[0])


def test_a_refused_observation_is_named_as_the_env_gave_it(tmp_path):
    env = AllKindsEnv()
    policy = agentpkg.as_gymnasium_policy(_agent(tmp_path, env), env)
    good = {"pos": np.zeros(2, np.float32), "cell": 1, "bits": np.zeros(3, np.int8), "md": np.zeros(2, np.int64)}
    # a fraction for a Discrete index is refused, never truncated to a whole number
    refused(lambda: policy({**good, "cell": 2.5}), InterfaceMismatch,
            r"'cell' \(index \[1\] int64 1.*\): got float 2\.5; expected integers \(int64\)")
    # float64 beyond float32's range: refused as the env gave it (a float64), not as the inf it casts to
    refused(lambda: policy({**good, "pos": np.array([1e300, 0.0])}), InterfaceMismatch,
            r"'pos' .*: value at index \[0\] is inf; inputs must be finite")
    refused(lambda: policy({**good, "pos": np.array([np.nan, 0.0], np.float32)}), InterfaceMismatch,
            r"'pos' .*: value at index \[0\] is nan")


def test_a_float64_box_observation_for_a_float32_port_is_cast(tmp_path):
    env = gymnasium.make("Pendulum-v1")
    agent = _agent(tmp_path, env)
    policy = agentpkg.as_gymnasium_policy(agent, env)
    obs = np.array([0.5, -0.5, 1.0])  # float64, as some envs give float32 spaces' values
    np.testing.assert_array_equal(policy(obs), agent.act(obs))
    assert policy(obs.astype(np.float32)).dtype == np.float32


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_policy_actions_are_what_env_step_takes(tmp_path, env_id):
    env = gymnasium.make(env_id)
    policy = agentpkg.as_gymnasium_policy(_agent(tmp_path, env), env)
    obs, _ = env.reset(seed=0)
    action = policy(obs)
    assert env.action_space.contains(action)
    env.step(action)
