"""A registry agent as a node: its manifest's ports, its ONNX policy run by the policy runner.

The same class serves the high level (a discrete action by argmax over q-values) and the low level
(joint velocity targets): the manifest says how ports feed the graph and how the output becomes
the action (`manifests.policy_runner.PolicyRunner`, the one implementation the Python API,
export and verify use too). No torch on this path.

A step writes the port values straight into preallocated input buffers that onnxruntime reads in
place (IO binding: `PolicyRunner.bind`), and the output lands in a preallocated buffer too: a
reach policy runs at 40 Hz between physics steps, where every small allocation and copy shows.
The numbers are those of `PolicyRunner.act_one` (tests compare them call by call). A recurrent
policy's state is carried from step to step and reset at the start of each episode.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agentpkg.manifests.manifest import AgentManifest, load_manifest
from agentpkg.manifests.policy_binding import BoundRunner
from agentpkg.manifests.policy_runner import PolicyRunner
from agentpkg.runtime.nodes.base import Episode, Node, NodeContext


@dataclass(frozen=True)
class ResolvedAgent:
    """An installed agent a stack node uses: exact version, archive digest and folder."""

    requirement: str
    name: str
    version: str
    sha256: str
    path: Path
    signer: str = "unsigned"  # the trusted key id that signed it, verified at install (client.trust)
    kind: str = "agent"  # "stack": a composite (runtime/composite), expanded into its nodes before anything is built

    @property
    def manifest(self) -> AgentManifest:
        return load_manifest(self.path)


class AgentNode(Node):
    def __init__(self, context: NodeContext, agent: ResolvedAgent):
        super().__init__(context)
        self.agent = agent
        self.manifest = agent.manifest
        self.inputs = {p.name: p for p in self.manifest.input_ports}
        self.action = self.manifest.action_port
        self.outputs = {self.action.name: self.action}
        self._policy: PolicyRunner | None = None
        self._bound: BoundRunner | None = None

    @property
    def policy(self) -> PolicyRunner:
        # built on first use: `runtime check` builds nodes only to read their ports
        if self._policy is None:
            self._policy = PolicyRunner(self.manifest, (self.agent.path / self.manifest.policy.file).read_bytes())
        return self._policy

    def reset(self, episode: Episode) -> dict[str, np.ndarray]:
        if self._bound is not None:
            self._bound.reset()
        if self._policy is not None:
            self._policy.reset()
        return {}

    def step(self, t, inputs, new):
        if len(inputs) < len(self.inputs):
            return {}  # a policy needs every observation; the first messages are still on their way
        if self._bound is None:
            self._bound = self.policy.bind({name: inputs[name] for name in self.inputs})
        # a copy: the bound output buffer is overwritten by the next step, the bus may still hold this one
        action = np.array(self._bound.act(inputs), dtype=self.action.dtype)
        return {self.action.name: action.reshape(self.action.shape)}
