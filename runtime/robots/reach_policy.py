"""The reach node interface: observation layout, port specs and `ReachPolicy` (ONNX, no torch).

A reach node (the PPO agents and the IK module alike) takes one observation dict per tick,
with the keys of `OBSERVATION_PORTS` plus the `goal`, and returns joint velocity targets in
rad/s. The ONNX policies take the ports concatenated in this order as one float32 vector `obs`;
everything else (derived features, normalisation, clipping to [-1, 1] and the scaling by the
velocity limits) is folded into the graph, so the manifest's transform is `identity`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from agentpkg.manifests.errors import ManifestError, NotFound
from agentpkg.manifests.policy_runner import PolicyRunner
from agentpkg.manifests.runner_plan import InputPlan, PortPlan, RunnerPlan
from agentpkg.runtime.robots.models import RobotModel

OBSERVATION_PORTS = ("joint_positions", "joint_velocities", "tcp_position", "tcp_z_axis", "dt")
INPUT_PORTS = OBSERVATION_PORTS + ("goal",)
ACTION_PORT = "joint_velocity_targets"
RATE_HZ = 40.0  # physics 240 Hz / controlFrequencyInv 6
TCP_RANGE = ([-1.5, -1.5, -0.5], [1.5, 1.5, 1.5])


def port_sizes(dof: int) -> dict[str, int]:
    return {"joint_positions": dof, "joint_velocities": dof, "tcp_position": 3, "tcp_z_axis": 3, "dt": 1, "goal": 3}


def obs_size(dof: int) -> int:
    return sum(port_sizes(dof).values())


def observation_vector(observation: dict[str, np.ndarray], dof: int) -> np.ndarray:
    """The ports concatenated in manifest order, float32 [n]; a missing or mis-sized key is a clear error."""
    parts = []
    for name, size in port_sizes(dof).items():
        if name not in observation:
            raise KeyError(f"reach observation lacks '{name}' (needs {', '.join(INPUT_PORTS)})")
        value = np.asarray(observation[name], dtype=np.float32).reshape(-1)
        if value.size != size:
            raise ValueError(f"reach observation '{name}' has {value.size} values, expected {size}")
        parts.append(value)
    return np.concatenate(parts)


def _list(a) -> list[float]:
    return [round(float(v), 6) for v in a]


def position_goal_port(range_: list[list[float]]) -> dict:
    """A position3d goal in base_link over `range_`: what any arm's reach node takes, robot or not."""
    return {"name": "goal", "role": "goal", "type": "position3d", "shape": [3], "dtype": "float32",
            "unit": "m", "frame": "base_link", "range": range_}


def goal_port(model: RobotModel) -> dict:
    low, high = model.workspace.goal_box()
    return position_goal_port([_list(low), _list(high)])


def tcp_position_port() -> dict:
    """The measured TCP position in base_link: the same for every arm."""
    return {"name": "tcp_position", "role": "observation", "type": "position3d", "shape": [3], "dtype": "float32",
            "unit": "m", "frame": "base_link", "range": [list(TCP_RANGE[0]), list(TCP_RANGE[1])]}


def action_port(model: RobotModel) -> dict:
    v = model.velocity_limits
    return {"name": ACTION_PORT, "role": "action", "type": "joint_velocities", "shape": [model.dof],
            "dtype": "float32", "unit": "rad/s", "joints": list(model.arm_joints), "range": [_list(-v), _list(v)]}


def reach_ports(model: RobotModel) -> list[dict]:
    """Every port of a reach node for `model`, as manifest `[[ports]]` tables (inputs, then the action)."""
    joints = list(model.arm_joints)
    v = model.velocity_limits
    return [
        {"name": "joint_positions", "role": "observation", "type": "joint_positions", "shape": [model.dof],
         "dtype": "float32", "unit": "rad", "joints": joints, "range": [_list(model.lower), _list(model.upper)]},
        {"name": "joint_velocities", "role": "observation", "type": "joint_velocities", "shape": [model.dof],
         "dtype": "float32", "unit": "rad/s", "joints": joints, "range": [_list(-v), _list(v)]},
        tcp_position_port(),
        {"name": "tcp_z_axis", "role": "observation", "type": "direction3d", "shape": [3], "dtype": "float32",
         "unit": "1", "frame": "base_link", "range": [-1.0, 1.0]},
        {"name": "dt", "role": "observation", "type": "duration", "shape": [1], "dtype": "float32",
         "unit": "s", "range": [0.0, 0.2]},
        goal_port(model),
        action_port(model),
    ]


class ReachPolicy:
    """An exported reach agent run by the policy runner: `act(observation) -> joint velocity targets (rad/s)`,
    `act_batch(obs)` for a vectorised simulation's [B, n] observation matrix.

    `from_manifest` runs it as its manifest declares; `ReachPolicy(onnx_path, model)` (a policy just
    exported by the reach recipe, before its manifest exists) as the reach ports of `model` declare
    it, fed through the ONNX input `input_name` (the recipe's `obs`)."""

    def __init__(self, onnx_path: str | Path, model: RobotModel, output: str = "action",
                 transform: str = "identity", scale: list[float] | None = None, input_name: str = "obs",
                 plan: RunnerPlan | None = None):
        path = Path(onnx_path)
        if not path.is_file():
            raise NotFound(f"No policy file at {path}.", hint="Point at an agent folder or archive that holds its policy.")
        self.model = model
        self.runner = PolicyRunner(plan or reach_plan(model, input_name, output, transform, scale), path.read_bytes())
        graph_input = self.runner.session.get_inputs()[0]
        self.input_name = self.runner.layouts[0].name
        if len(self.runner.layouts) != 1 or graph_input.name != self.input_name:
            raise ManifestError(f"{path}: a reach policy takes one ONNX input, '{self.input_name}'; the graph's is "
                                f"'{graph_input.name}'")
        width = graph_input.shape[-1]
        if isinstance(width, int) and width != obs_size(model.dof):
            raise ManifestError(
                f"{path}: the policy takes {width} inputs, but a reach observation for {model.name} has "
                f"{obs_size(model.dof)} ({', '.join(INPUT_PORTS)})."
            )

    @classmethod
    def from_manifest(cls, folder: str | Path, manifest, model: RobotModel) -> "ReachPolicy":
        policy = manifest.policy
        ports = [p for i in policy.inputs for p in i.ports]
        if len(policy.inputs) != 1 or ports != list(INPUT_PORTS):
            raise ManifestError(
                f"{manifest.name}: a reach policy takes one input with the ports {list(INPUT_PORTS)} in this order; "
                f"its manifest declares {[(i.name, i.ports) for i in policy.inputs]}."
            )
        return cls(Path(folder) / policy.file, model, plan=RunnerPlan.of(manifest))

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        return self.runner.act_input(obs)

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return self.act_batch(observation_vector(observation, self.model.dof)[None])[0]


def reach_plan(model: RobotModel, input_name: str = "obs", output: str = "action", transform: str = "identity",
               scale: list[float] | None = None) -> RunnerPlan:
    """The runner's plan of a reach policy for `model` that has no manifest yet: its reach ports, one input."""
    from agentpkg.manifests.ports import Port

    ports = tuple(PortPlan.of(Port.model_validate(port)) for port in reach_ports(model))
    return RunnerPlan(f"reach_{model.name}", "0.0.0", ports, (InputPlan(input_name, INPUT_PORTS),), output,
                      ACTION_PORT, transform, None if scale is None else tuple(scale), ())
