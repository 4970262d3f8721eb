"""The policy runner on small hand-built ONNX graphs: a uint8 image port and a recurrent state port.

The image reaches the graph as uint8 (its input is declared uint8: a float would be refused by
onnxruntime); the recurrent state is carried across `act` calls, put back by `reset()`, and the
runtime's IO-binding path gives the same actions as the plain one, call by call. Both packages
pass verify (graph layout and the sandboxed sampled run), and the Python API, the runtime node and
the runner agree.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tomli_w
from onnx import TensorProto, helper, numpy_helper

import agentpkg
from agentpkg.client.package import verify_path
from agentpkg.manifests.errors import InterfaceMismatch, VerificationError
from agentpkg.manifests.manifest import load_manifest
from agentpkg.manifests.policy_runner import PolicyRunner
from agentpkg.runtime.nodes.agent_node import AgentNode, ResolvedAgent
from agentpkg.runtime.nodes.base import Episode, NodeContext
from tests.hostile import refused

H, W = 6, 8
W_IN = np.array([[0.5, -1.0, 0.25, 2.0], [1.0, 0.5, -0.5, 0.0]], np.float32)  # obs [2] -> state [4]
W_OUT = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5], [-1.0, 0.25]], np.float32)  # state [4] -> action [2]


def _model(nodes, inputs, outputs, initializers=()) -> bytes:
    graph = helper.make_graph(nodes, "test", inputs, outputs, list(initializers))
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def image_onnx() -> bytes:
    """pixels [B, H, W, 3] uint8, goal [B, 3] -> mean colour / 255 + goal: [B, 3]."""
    return _model(
        [helper.make_node("Cast", ["pixels"], ["f"], to=TensorProto.FLOAT),
         helper.make_node("ReduceMean", ["f"], ["m"], axes=[1, 2], keepdims=0),
         helper.make_node("Mul", ["m", "k"], ["c"]),
         helper.make_node("Add", ["c", "goal"], ["action"])],
        [helper.make_tensor_value_info("pixels", TensorProto.UINT8, ["batch", H, W, 3]),
         helper.make_tensor_value_info("goal", TensorProto.FLOAT, ["batch", 3])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 3])],
        [numpy_helper.from_array(np.array(1 / 255, np.float32), "k")])


def state_onnx(state_dims: int = 4) -> bytes:
    """h_out = h_in + obs W_IN; action = h_out W_OUT: the action depends on every observation so far."""
    return _model(
        [helper.make_node("MatMul", ["obs", "w_in"], ["z"]), helper.make_node("Add", ["h_in", "z"], ["h_out"]),
         helper.make_node("MatMul", ["h_out", "w_out"], ["action"])],
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 2]),
         helper.make_tensor_value_info("h_in", TensorProto.FLOAT, ["batch", 4])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2]),
         helper.make_tensor_value_info("h_out", TensorProto.FLOAT, ["batch", state_dims])],
        [numpy_helper.from_array(W_IN, "w_in"), numpy_helper.from_array(W_OUT, "w_out")])


def _head(name: str) -> dict:
    return {"name": name, "version": "1.0.0", "level": "low", "description": "A test policy.", "license": "MIT",
            "authors": ["tests"], "rate": {"hz": 10.0}, "environment": {"id": "RunnerTest-v0"}}


def image_manifest() -> dict:
    return {**_head("image_test"),
            "policy": {"file": "policy.onnx", "output": "action", "action": "action",
                       "inputs": [{"name": "pixels", "ports": ["camera"]}, {"name": "goal", "ports": ["goal"]}]},
            "ports": [{"name": "camera", "type": "image", "shape": [H, W, 3], "dtype": "uint8", "encoding": "rgb8",
                       "layout": "HWC", "frame": "camera"},
                      {"name": "goal", "role": "goal", "type": "vector", "shape": [3], "range": [-1.0, 1.0]},
                      {"name": "action", "role": "action", "type": "vector", "shape": [3]}]}


def state_manifest(initial: float = 1.0, reset: str | None = None) -> dict:
    memory = {"name": "memory", "role": "state", "type": "recurrent_state", "shape": [4], "initial": initial}
    if reset:
        memory["reset"] = reset
    return {**_head("state_test"),
            "policy": {"file": "policy.onnx", "output": "action", "action": "action",
                       "inputs": [{"name": "obs", "ports": ["obs"]}],
                       "state": [{"port": "memory", "input": "h_in", "output": "h_out"}]},
            "ports": [{"name": "obs", "type": "vector", "shape": [2], "range": [-1.0, 1.0]}, memory,
                      {"name": "action", "role": "action", "type": "vector", "shape": [2]}]}


def write(folder: Path, manifest: dict, model: bytes) -> Path:
    folder.mkdir(parents=True)
    (folder / "agent.toml").write_text(tomli_w.dumps(manifest))
    (folder / "policy.onnx").write_bytes(model)
    return folder


def runner(folder: Path) -> PolicyRunner:
    return PolicyRunner(load_manifest(folder), (folder / "policy.onnx").read_bytes())


def expected_states(observations: list[np.ndarray], initial: float = 1.0) -> list[np.ndarray]:
    """The actions the recurrence gives, computed with numpy (float32 like the graph)."""
    h = np.full((1, 4), initial, np.float32)
    actions = []
    for obs in observations:
        h = h + obs.astype(np.float32)[None] @ W_IN
        actions.append((h @ W_OUT)[0])
    return actions


# --- images ---------------------------------------------------------------------------------------

def test_an_image_reaches_the_graph_as_uint8(tmp_path):
    folder = write(tmp_path / "image", image_manifest(), image_onnx())
    agent = agentpkg.load(folder)  # verified: layout (uint8 input) and the sandboxed sampled run
    pixels = np.random.default_rng(0).integers(0, 256, size=(H, W, 3)).astype(np.uint8)
    goal = np.array([0.1, -0.2, 0.3], np.float32)
    expected = pixels.reshape(-1, 3).astype(np.float32).mean(axis=0) / 255 + goal
    np.testing.assert_allclose(agent.act({"camera": pixels, "goal": goal}), expected, rtol=1e-5)
    # the checked path converts lists of whole numbers to uint8, and a batch works too
    np.testing.assert_allclose(agent.act({"camera": pixels.tolist(), "goal": goal.tolist()}), expected, rtol=1e-5)
    batch = agent.act({"camera": np.stack([pixels, 255 - pixels]), "goal": np.stack([goal, goal])})
    assert batch.shape == (2, 3)
    np.testing.assert_allclose(batch[0], expected, rtol=1e-5)
    feeds = agent._runner.inputs({"camera": pixels[None], "goal": goal[None]})
    assert feeds["pixels"].dtype == np.uint8 and feeds["pixels"].shape == (1, H, W, 3)


def test_an_image_value_that_does_not_fit_its_dtype_is_refused(tmp_path):
    agent = agentpkg.load(write(tmp_path / "image", image_manifest(), image_onnx()))
    pixels = np.zeros((H, W, 3), np.int64)
    pixels[2, 3, 1] = 300
    error = refused(lambda: agent.act({"camera": pixels, "goal": [0.0, 0.0, 0.0]}), InterfaceMismatch)
    assert ("'camera' (image [6x8x3] uint8 1 @ camera encoding=rgb8 layout=HWC, no declared range): value 300 at "
            "index [2, 3, 1] does not fit uint8 (0..255)") in str(error)
    halves = np.full((H, W, 3), 0.5)
    assert "expected integers (uint8)" in str(refused(lambda: agent.act({"camera": halves, "goal": [0.0] * 3}),
                                                      InterfaceMismatch))


def test_an_image_graph_with_a_float_input_is_refused_by_verify(tmp_path):
    model = _model([helper.make_node("ReduceMean", ["pixels"], ["m"], axes=[1, 2], keepdims=0),
                    helper.make_node("Add", ["m", "goal"], ["action"])],
                   [helper.make_tensor_value_info("pixels", TensorProto.FLOAT, ["batch", H, W, 3]),
                    helper.make_tensor_value_info("goal", TensorProto.FLOAT, ["batch", 3])],
                   [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 3])])
    folder = write(tmp_path / "image", image_manifest(), model)
    error = refused(lambda: verify_path(folder), VerificationError)
    assert "input 'pixels' has dtype float32, but ports camera declare uint8" in str(error)


# --- recurrent state ------------------------------------------------------------------------------

def test_the_state_is_carried_across_calls_and_reset_puts_it_back(tmp_path):
    folder = write(tmp_path / "state", state_manifest(), state_onnx())
    agent = agentpkg.load(folder)
    observations = [np.array(o, np.float32) for o in ([0.5, -0.5], [0.1, 0.2], [-1.0, 1.0])]
    expected = expected_states(observations)
    got = [agent.act({"obs": o}) for o in observations]
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    assert not np.allclose(got[0], got[1])  # memory: the same policy, a different action
    agent.reset()
    np.testing.assert_allclose(agent.act(observations[0]), expected[0], rtol=1e-5, atol=1e-6)
    # a batch carries a state per sample; changing the batch without reset is refused
    agent.reset()
    batch = agent.act({"obs": np.stack(observations)})
    np.testing.assert_allclose(batch, [expected_states([o])[0] for o in observations], rtol=1e-5, atol=1e-6)
    error = refused(lambda: agent.act(observations[0]), InterfaceMismatch,
                    r"the recurrent state is carried for a batch of 3, and this call has 1")
    assert "Call reset() before changing the batch size." in str(error)


def test_a_state_declared_never_reset_survives_reset(tmp_path):
    policy = runner(write(tmp_path / "state", state_manifest(initial=0.0, reset="never"), state_onnx()))
    observations = [np.array([0.5, 0.25], np.float32)] * 3
    expected = expected_states(observations, initial=0.0)
    assert np.allclose(policy.act_one({"obs": observations[0]}), expected[0])
    policy.reset()
    assert np.allclose(policy.act_one({"obs": observations[1]}), expected[1])


def test_the_runtime_node_carries_the_state_like_the_runner(tmp_path):
    folder = write(tmp_path / "state", state_manifest(), state_onnx())
    plain = runner(folder)
    node = AgentNode(NodeContext(name="low"), ResolvedAgent("state_test@1.0.0", "state_test", "1.0.0", "0" * 64,
                                                            folder))
    episode = Episode(index=0, trial=None, seed=0)  # an agent node does not read the task's trial
    rng = np.random.default_rng(3)
    for _ in range(2):  # two episodes: the node's reset must match the runner's
        node.reset(episode)
        plain.reset()
        for _ in range(5):
            obs = rng.uniform(-1, 1, size=2).astype(np.float32)
            got = node.step(0.0, {"obs": obs}, frozenset({"obs"}))["action"]
            assert got.tobytes() == plain.act_one({"obs": obs}).astype(np.float32).tobytes()


def test_verify_checks_the_state_input_and_output_of_the_graph(tmp_path):
    assert verify_path(write(tmp_path / "good", state_manifest(), state_onnx()))[1].warnings == []
    folder = write(tmp_path / "bad", state_manifest(), state_onnx(state_dims=3))
    error = refused(lambda: verify_path(folder), VerificationError)
    assert "output 'h_out' has shape [batch, 3], but recurrent state memory declare [B, 4]" in str(error)
    renamed = state_manifest()
    renamed["policy"]["state"][0]["output"] = "h_next"
    error = refused(lambda: verify_path(write(tmp_path / "renamed", renamed, state_onnx())), VerificationError)
    assert ("policy.state feeds recurrent state 'memory' through ONNX output 'h_next', which the graph does not "
            "have") in str(error)


@pytest.mark.parametrize("strict", [False, True])
def test_the_fast_path_gives_the_checked_paths_feeds(tmp_path, strict):
    policy = runner(write(tmp_path / "image", image_manifest(), image_onnx()))
    pixels = np.arange(H * W * 3, dtype=np.uint8).reshape(H, W, 3)
    goal = np.array([0.5, 0.0, -0.5], np.float32)
    fast = policy._fast_inputs({"camera": pixels, "goal": goal}, strict)
    values, batch, problems = policy.check({"camera": pixels, "goal": goal}, strict=strict)
    assert fast is not None and batch is None and problems == []
    checked = policy.inputs(values, 1)
    assert {k: (v.dtype, v.tobytes()) for k, v in fast.items()} == {k: (v.dtype, v.tobytes()) for k, v in checked.items()}


# --- the rest of the project sees the new ports -----------------------------------------------------

def test_info_shows_image_and_state_ports(tmp_path):
    from typer.testing import CliRunner

    from agentpkg.client.cli.app import _register, app

    _register()
    cli = CliRunner()
    for name, manifest, model, line in [
            ("image", image_manifest(), image_onnx(), "obs    camera  image [6x8x3] uint8 1 @ camera encoding=rgb8 layout=HWC"),
            ("state", state_manifest(), state_onnx(), "state  memory  recurrent_state [4] float32 1 initial=1.0")]:
        result = cli.invoke(app, ["info", str(write(tmp_path / name, manifest, model))])
        assert result.exit_code == 0, result.output
        assert line in result.output


def test_a_recurrent_state_is_not_part_of_the_interface_a_new_version_must_keep():
    from agentpkg.manifests.compat import breaking_changes
    from agentpkg.manifests.manifest import AgentManifest

    old = AgentManifest.model_validate(state_manifest())
    wider = state_manifest()
    wider["ports"][1]["shape"] = [8]
    assert breaking_changes(old, AgentManifest.model_validate(wider)) == []
    moved = state_manifest()
    moved["ports"][0]["shape"] = [3]
    assert breaking_changes(old, AgentManifest.model_validate(moved))  # an input still is
