"""`verify`: the ONNX graph is checked against the declared ports; every problem is listed."""
from __future__ import annotations

import json

import numpy as np
import pytest
from onnx import TensorProto, helper, numpy_helper
from typer.testing import CliRunner

from agentpkg.client.cli.app import _register, app
from agentpkg.client.package import verify_path
from agentpkg.manifests.errors import ManifestError, VerificationError
from agentpkg.manifests.policy_runner import PolicyRunner
from tests.factory import manifest_dict, mlp_onnx, onnx_with_external_data, write_agent

_register()
runner = CliRunner()


def verify_problems(folder) -> str:
    with pytest.raises(VerificationError) as caught:
        verify_path(folder)
    return str(caught.value)


def test_a_good_agent_verifies(agent_dir):
    _, verified = verify_path(agent_dir)
    assert verified.manifest.name == "reach_test"


def test_onnx_input_shape_disagreeing_with_the_ports(tmp_path):
    folder = write_agent(tmp_path / "a", onnx_bytes=mlp_onnx(6, 2))
    text = verify_problems(folder)
    assert "input 'obs' has shape [batch, 6], but ports joint_positions, goal declare [B, 5]" in text


def test_onnx_input_dtype_disagreeing_with_the_ports(tmp_path):
    folder = write_agent(tmp_path / "a", onnx_bytes=mlp_onnx(5, 2, in_type=TensorProto.DOUBLE))
    assert "input 'obs' has dtype float64, but ports joint_positions, goal declare float32" in verify_problems(folder)


def test_onnx_output_of_the_wrong_size(tmp_path):
    folder = write_agent(tmp_path / "a", onnx_bytes=mlp_onnx(5, 3))
    assert "output 'action' has shape [batch, 3], but action port joint_velocity_targets" in verify_problems(folder)


def test_output_that_lies_about_its_shape_is_caught_by_running_it(tmp_path):
    folder = write_agent(tmp_path / "a", onnx_bytes=mlp_onnx(5, 3, declared_out=2))
    assert "returned shape [8, 3], expected [8, 2]" in verify_problems(folder)


def test_fixed_batch_dimension_is_refused(tmp_path):
    folder = write_agent(tmp_path / "a", onnx_bytes=mlp_onnx(5, 2, batch=1))
    assert "fixed batch size 1; export it with a dynamic batch axis" in verify_problems(folder)


def test_wrong_input_name_suggests_the_graph_name(tmp_path):
    folder = write_agent(tmp_path / "a", onnx_bytes=mlp_onnx(5, 2, input_name="obs_0"))
    assert "feeds ONNX input 'obs', which the graph does not have (did you mean 'obs_0'?)" in verify_problems(folder)


def test_nan_outputs_are_refused(tmp_path):
    folder = write_agent(tmp_path / "a", onnx_bytes=mlp_onnx(5, 2, nan=True))
    assert "returned NaN or infinite values" in verify_problems(folder)


def test_external_data_is_refused(tmp_path):
    folder = write_agent(tmp_path / "a", onnx_bytes=onnx_with_external_data())
    assert "keeps tensors in external data files; refused" in verify_problems(folder)


def test_garbage_onnx_is_refused(tmp_path):
    folder = write_agent(tmp_path / "a", onnx_bytes=b"not a model")
    assert "not a readable ONNX model" in verify_problems(folder)


def test_declared_file_missing(tmp_path):
    folder = write_agent(tmp_path / "a", manifest_dict(files=["README.md", "metrics.json"]))
    assert "'metrics.json' is declared in agent.toml but missing" in verify_problems(folder)


def test_every_problem_is_listed(tmp_path):
    folder = write_agent(tmp_path / "a", manifest_dict(files=["README.md", "metrics.json"]),
                         onnx_bytes=mlp_onnx(5, 2, input_name="x"))
    text = verify_problems(folder)
    assert "3 problems" in text and "has input 'x' that no manifest policy input feeds" in text and "metrics.json" in text and "'x'" in text


def test_verify_of_a_torch_exported_policy(tmp_path):
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    net = torch.nn.Sequential(torch.nn.Linear(5, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    path = tmp_path / "policy.onnx"
    torch.onnx.export(net, torch.zeros(1, 5), str(path), input_names=["obs"], output_names=["action"],
                      dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}}, dynamo=False)
    folder = write_agent(tmp_path / "a", onnx_bytes=path.read_bytes())
    _, verified = verify_path(folder)
    assert verified.manifest.policy.file == "policy.onnx"


# Transforms and the declared action range ------------------------------------------------------
def constant_onnx(values: list[float], in_dim: int = 5) -> bytes:
    """obs [B, in_dim] -> the same raw action `values` for every sample (obs x 0 + values)."""
    weights = numpy_helper.from_array(np.zeros((in_dim, len(values)), np.float32), "w")
    bias = numpy_helper.from_array(np.asarray(values, np.float32), "b")
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "w"], ["z"]), helper.make_node("Add", ["z", "b"], ["action"])], "const",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", in_dim])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", len(values)])], [weights, bias])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def with_policy(action_range=None, **policy) -> dict:
    data = manifest_dict()
    data["policy"].update(policy)
    data["policy"] = {k: v for k, v in data["policy"].items() if v is not None}
    if action_range is not None:
        data["ports"][2]["range"] = action_range
    return data


def manifest_problems(folder) -> str:
    with pytest.raises(ManifestError) as caught:
        verify_path(folder)
    return str(caught.value)


def act(folder) -> np.ndarray:
    _, verified = verify_path(folder)
    policy = PolicyRunner(verified.manifest, (folder / "policy.onnx").read_bytes())
    return policy.act_one({"joint_positions": np.zeros(2, np.float32), "goal": np.array([0.5, 0.0, 0.3], np.float32)})


def test_clip_scales_then_clips_to_the_declared_range(tmp_path):
    # the factory's meaning: clip + scale 2 + range [-2, 2]; raw 0.7 -> 1.4, raw 1.5 -> 2.0 (not 3.0)
    folder = write_agent(tmp_path / "a", onnx_bytes=constant_onnx([0.7, 1.5]))
    assert np.allclose(act(folder), [1.4, 2.0])


def test_clip_clips_to_an_asymmetric_declared_range_not_to_one(tmp_path):
    data = with_policy(action_range=[-3.0, 0.5], scale=None)
    folder = write_agent(tmp_path / "a", data, onnx_bytes=constant_onnx([-5.0, 5.0]))
    action = act(folder)
    assert np.allclose(action, [-3.0, 0.5]) and action.dtype == np.float32


def test_clip_without_a_declared_range_is_refused(tmp_path):
    data = with_policy()
    del data["ports"][2]["range"]
    text = manifest_problems(write_agent(tmp_path / "a", data))
    assert ("policy.transform: 'clip' clips to the action port's declared range, but port 'joint_velocity_targets' "
            "declares none") in text


def test_tanh_times_a_scale_beyond_the_declared_range_is_refused(tmp_path):
    data = with_policy(transform="tanh", scale=[1.0, 3.0])
    text = manifest_problems(write_agent(tmp_path / "a", data))
    assert ("tanh x scale reaches +-3 for element 1 of 'joint_velocity_targets', outside its declared range "
            "[-2, 2]") in text


def test_tanh_with_no_scale_beyond_an_asymmetric_range_is_refused(tmp_path):
    data = with_policy(transform="tanh", scale=None, action_range=[0.0, 1.0])
    assert "tanh x scale reaches +-1 for element 0" in manifest_problems(write_agent(tmp_path / "a", data))


def test_tanh_times_a_scale_inside_the_range_verifies_without_warnings(tmp_path):
    folder = write_agent(tmp_path / "a", with_policy(transform="tanh"), onnx_bytes=constant_onnx([30.0, -30.0]))
    _, verified = verify_path(folder)
    assert verified.warnings == [] and np.allclose(act(folder), [2.0, -2.0])


def test_identity_outputs_outside_the_declared_range_warn_but_verify(tmp_path):
    folder = write_agent(tmp_path / "a", with_policy(transform="identity", scale=None),
                         onnx_bytes=constant_onnx([5.0, 0.0]))
    _, verified = verify_path(folder)
    assert len(verified.warnings) == 1
    assert ("on 8 sampled inputs, 8 of 16 action values of port 'joint_velocity_targets' fall outside its declared "
            "range [-2.0, 2.0] after the 'identity' transform (seen 0 .. 5)") in verified.warnings[0]


def test_cli_verify_prints_the_warnings(tmp_path):
    folder = write_agent(tmp_path / "a", with_policy(transform="identity", scale=None),
                         onnx_bytes=constant_onnx([5.0, 0.0]))
    result = runner.invoke(app, ["verify", str(folder)])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())  # rich wraps long lines
    assert "warning: upload" not in text and text.startswith("warning: ") and "fall outside its declared range" in text
    assert "ok reach_test 1.0.0" in text
    data = json.loads(runner.invoke(app, ["verify", str(folder), "--json"]).output)
    assert len(data["warnings"]) == 1


def test_a_good_agent_has_no_warnings(agent_dir):
    _, verified = verify_path(agent_dir)
    assert verified.warnings == []
