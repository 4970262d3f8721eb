"""Builders for test agents: small ONNX models made here (no torch) and manifests around them."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import onnx
import tomli_w
from onnx import TensorProto, helper, numpy_helper

JOINTS = ["j1", "j2"]


def mlp_onnx(in_dim: int, out_dim: int, *, input_name: str = "obs", output_name: str = "action",
             batch: int | str = "batch", in_type: int = TensorProto.FLOAT, hidden: int = 16,
             declared_out: int | None = None, seed: int = 0, nan: bool = False) -> bytes:
    """obs [B, in_dim] -> tanh(obs W1 + b1) W2 + b2 -> [B, out_dim]; `declared_out` lies about the size."""
    rng = np.random.default_rng(seed)
    w1 = numpy_helper.from_array(rng.normal(size=(in_dim, hidden)).astype(np.float32), "w1")
    b1 = numpy_helper.from_array(np.zeros(hidden, np.float32), "b1")
    w2 = numpy_helper.from_array(rng.normal(size=(hidden, out_dim)).astype(np.float32) * 0.1, "w2")
    b2 = numpy_helper.from_array(np.full(out_dim, np.nan if nan else 0.0, np.float32), "b2")
    nodes = []
    source = input_name
    if in_type != TensorProto.FLOAT:
        nodes.append(helper.make_node("Cast", [input_name], ["x"], to=TensorProto.FLOAT))
        source = "x"
    nodes += [
        helper.make_node("MatMul", [source, "w1"], ["h0"]),
        helper.make_node("Add", ["h0", "b1"], ["h1"]),
        helper.make_node("Tanh", ["h1"], ["h2"]),
        helper.make_node("MatMul", ["h2", "w2"], ["o0"]),
        helper.make_node("Add", ["o0", "b2"], [output_name]),
    ]
    graph = helper.make_graph(
        nodes, "mlp",
        [helper.make_tensor_value_info(input_name, in_type, [batch, in_dim])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, [batch, declared_out or out_dim])],
        [w1, b1, w2, b2],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


BASE_MANIFEST = {
    "name": "reach_test",
    "version": "1.0.0",
    "level": "low",
    "description": "A tiny reach agent for tests.",
    "license": "MIT",
    "authors": ["tests"],
    "files": ["README.md"],
    "rate": {"hz": 40.0, "tolerance": 0.05},
    "embodiment": {"robot": "toy", "joints": JOINTS, "dof": 2},
    "policy": {
        "file": "policy.onnx",
        "output": "action",
        "action": "joint_velocity_targets",
        "transform": "clip",
        "scale": [2.0, 2.0],
        "inputs": [{"name": "obs", "ports": ["joint_positions", "goal"]}],
    },
    "ports": [
        {"name": "joint_positions", "role": "observation", "type": "joint_positions", "shape": [2],
         "unit": "rad", "joints": JOINTS, "range": [-3.0, 3.0]},
        {"name": "goal", "role": "goal", "type": "position3d", "shape": [3], "unit": "m", "frame": "base_link",
         "range": [[0.2, -0.5, 0.0], [0.9, 0.5, 0.6]]},
        {"name": "joint_velocity_targets", "role": "action", "type": "joint_velocities", "shape": [2],
         "unit": "rad/s", "joints": JOINTS, "range": [-2.0, 2.0]},
    ],
}


def manifest_dict(**overrides) -> dict:
    data = copy.deepcopy(BASE_MANIFEST)
    data.update(overrides)
    return data


def write_agent(folder: Path, manifest: dict | None = None, onnx_bytes: bytes | None = None,
                extra_files: dict[str, bytes] | None = None) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    manifest = manifest_dict() if manifest is None else manifest
    (folder / "agent.toml").write_text(tomli_w.dumps(manifest))
    (folder / "policy.onnx").write_bytes(mlp_onnx(5, 2) if onnx_bytes is None else onnx_bytes)
    (folder / "README.md").write_text("# reach_test\n\nA tiny agent.\n")
    for name, data in (extra_files or {}).items():
        (folder / name).write_bytes(data)
    return folder


def nan_reach_agent(folder: Path, robot: str = "panda") -> Path:
    """A low-level reach agent for `robot` (the shipped reach agents' ports) whose policy outputs NaN:
    a stack running it fails at the low level's first step, naming the port."""
    from agentpkg.runtime.robots.lookup import get_robot
    from agentpkg.runtime.robots.reach_policy import reach_ports

    model = get_robot(robot)
    ports = reach_ports(model)
    manifest = {
        "name": "nan_reach", "version": "1.0.0", "level": "low", "description": "outputs NaN", "license": "MIT",
        "authors": ["tests"], "files": ["README.md"], "rate": {"hz": 40.0},
        "embodiment": {"robot": robot, "joints": list(model.arm_joints), "dof": model.dof},
        "policy": {"file": "policy.onnx", "output": "action", "action": "joint_velocity_targets",
                   "inputs": [{"name": "obs", "ports": [p["name"] for p in ports[:-1]]}]},
        "ports": ports,
    }
    inputs = int(sum(np.prod(p["shape"]) for p in ports[:-1]))
    return write_agent(folder, manifest, mlp_onnx(inputs, model.dof, nan=True))


def onnx_with_external_data(in_dim: int = 5, out_dim: int = 2) -> bytes:
    model = onnx.load_model_from_string(mlp_onnx(in_dim, out_dim))
    tensor = model.graph.initializer[0]
    tensor.data_location = TensorProto.EXTERNAL
    entry = tensor.external_data.add()
    entry.key, entry.value = "location", "weights.bin"
    tensor.ClearField("raw_data")
    return model.SerializeToString()


def high_onnx(seed: int = 0) -> bytes:
    """obs [B, 3, 3, 3, 3] -> flatten -> linear -> q [B, 29]: a (bad) high-level policy of the right shape."""
    rng = np.random.default_rng(seed)
    w = numpy_helper.from_array(rng.normal(size=(81, 29)).astype(np.float32), "w")
    shape = numpy_helper.from_array(np.array([-1, 81], dtype=np.int64), "shape")
    graph = helper.make_graph(
        [helper.make_node("Reshape", ["obs", "shape"], ["flat"]), helper.make_node("MatMul", ["flat", "w"], ["q"])],
        "high",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 3, 3, 3, 3])],
        [helper.make_tensor_value_info("q", TensorProto.FLOAT, ["batch", 29])],
        [w, shape],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def high_manifest_dict(**overrides) -> dict:
    from agentpkg.runtime.tasks.stacking.high_ports import ACTION, OCCUPANCY

    data = {
        "name": "high_test", "version": "1.0.0", "level": "high", "description": "A tiny high level for tests.",
        "license": "MIT", "authors": ["tests"], "files": ["README.md"],
        "rate": {"hz": 1.0, "tolerance": 0.5, "mode": "event"},
        "policy": {"file": "policy.onnx", "output": "q", "action": "action", "transform": "argmax",
                   "inputs": [{"name": "obs", "ports": ["occupancy"]}]},
        "ports": [OCCUPANCY.model_dump(mode="json", exclude_none=True),
                  ACTION.model_dump(mode="json", exclude_none=True)],
    }
    data.update(overrides)
    return data


def write_high_agent(folder: Path, manifest: dict | None = None) -> Path:
    return write_agent(folder, manifest or high_manifest_dict(), high_onnx())


# A grid-world stack around `write_high_agent`'s high_test agent (published by the `published_high` fixture).
GRID_STACK = {
    "name": "grid_test",
    "world": {"kind": "grid", "physics_hz": 1.0},
    "nodes": {"high": {"agent": "high_test@^1", "trigger": "world.step_done"}},
    "wires": [{"from": "world.occupancy", "to": "high.occupancy"}, {"from": "high.action", "to": "world.action"}],
}
