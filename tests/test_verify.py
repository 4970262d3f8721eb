"""`verify`: the ONNX graph is checked against the declared ports; every problem is listed."""
from __future__ import annotations

import pytest
from onnx import TensorProto

from client.package import verify_path
from manifests.errors import VerificationError
from tests.factory import manifest_dict, mlp_onnx, onnx_with_external_data, write_agent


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
