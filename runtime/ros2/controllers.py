"""What a ROS 2 node runs, behind one shape: `act(values) -> action`, with the ports and rate it declares.

An agent's policy runs through the project's one runner (`manifests.policy_runner.PolicyRunner`,
on IO-bound buffers like `runtime.nodes.agent_node.AgentNode`); the IK module
(`runtime.logic.ik.IKController`) takes the same reach ports and rate. Each comes with a
`plan.NodeSpec` saying what the node subscribes and publishes; the node knows nothing else of it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from agentpkg.manifests.manifest import AgentManifest
from agentpkg.manifests.policy_binding import BoundRunner
from agentpkg.manifests.policy_runner import PolicyRunner
from agentpkg.manifests.ports import Port
from agentpkg.runtime.robots.models import RobotModel
from agentpkg.runtime.ros2.plan import NodeSpec


class Controller(Protocol):
    def act(self, values: dict[str, np.ndarray]) -> np.ndarray: ...


class PolicyController:
    """An agent's ONNX policy: the runner's `act_one`, on preallocated buffers after the first call."""

    def __init__(self, manifest: AgentManifest, folder: Path):
        self.runner = PolicyRunner(manifest, (folder / manifest.policy.file).read_bytes())
        self.names = [port.name for port in manifest.input_ports]
        self.bound: BoundRunner | None = None

    def act(self, values: dict[str, np.ndarray]) -> np.ndarray:
        if self.bound is None:
            self.bound = self.runner.bind({name: values[name] for name in self.names})
        return self.bound.act(values)


def agent_node(manifest: AgentManifest, folder: Path, model: RobotModel | None) -> tuple[NodeSpec, Controller]:
    """An installed agent's node: its manifest's ports and rate, its embodiment, the robot file's model."""
    embodiment = manifest.embodiment
    spec = NodeSpec(label=f"{manifest.name}@{manifest.version}", name=manifest.name,
                    inputs=tuple(manifest.input_ports), action=manifest.action_port, rate_hz=manifest.rate.hz,
                    robot=None if embodiment is None else embodiment.robot,
                    joints=None if embodiment is None else tuple(embodiment.joints), model=model)
    return spec, PolicyController(manifest, folder)


def ik_node(model: RobotModel) -> tuple[NodeSpec, Controller]:
    """The IK module for the robot file's arm: the reach agents' ports and rate."""
    from agentpkg.runtime.logic.ik import IKController

    controller = IKController(model)
    ports = [Port.model_validate(port) for port in controller.ports]
    spec = NodeSpec(label=f"ik ({model.name})", name="ik", inputs=tuple(p for p in ports if p.role != "action"),
                    action=next(p for p in ports if p.role == "action"), rate_hz=controller.rate_hz,
                    robot=model.name, joints=tuple(model.arm_joints), model=model)
    return spec, controller
