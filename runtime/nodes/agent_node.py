"""A registry agent as a node: its manifest's ports, its ONNX policy run with onnxruntime.

The same class serves the high level (a discrete action by argmax over q-values) and the low level
(joint velocity targets): the manifest says how ports feed the graph and how the output becomes
the action. No torch on this path.

A step writes the port values straight into preallocated input buffers that onnxruntime reads in
place (IO binding), and the output lands in a preallocated buffer too (`BoundPolicy`): a reach
policy runs at 40 Hz between physics steps, where every small allocation and copy shows. The
numbers are those of `OnnxPolicy.act` (a test compares them call by call).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from manifests.manifest import AgentManifest, load_manifest
from manifests.onnx_policy import OnnxPolicy, input_layout
from runtime.nodes.base import Node, NodeContext


@dataclass(frozen=True)
class ResolvedAgent:
    """An installed agent a stack node uses: exact version, archive digest and folder."""

    requirement: str
    name: str
    version: str
    sha256: str
    path: Path
    signer: str = "unsigned"  # the trusted key id that signed it, verified at install (client.trust)

    @property
    def manifest(self) -> AgentManifest:
        return load_manifest(self.path)


_ORT_DTYPES = {"tensor(float)": np.float32, "tensor(double)": np.float64, "tensor(int64)": np.int64,
               "tensor(int32)": np.int32}


class BoundPolicy:
    """`OnnxPolicy.act` for one sample on preallocated buffers (onnxruntime IO binding).

    Each policy input is one buffer [1, *shape]; each of its ports writes into its slice, then the
    manifest's normalisation runs in place ((x - mean) / std, as `act` computes it). The output's
    shape and dtype are taken from a first ordinary run, so a graph whose output differs from what
    the manifest says fails the way it always did, never by writing past a buffer.
    """

    def __init__(self, policy: OnnxPolicy, first_values: dict[str, np.ndarray]):
        self.policy = policy
        manifest = policy.manifest
        session = policy.session
        self.binding = session.io_binding()
        self.writes: list[tuple[tuple[str, ...], np.ndarray]] = []  # (ports, their input's flat buffer)
        self.normalise: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # raw, x, mean, std
        for policy_input in manifest.policy.inputs:
            shape, dtype = input_layout(manifest, policy_input)
            x = np.zeros((1, *shape), dtype=dtype)
            raw = x if policy_input.mean is None else np.zeros_like(x)
            self.writes.append((tuple(policy_input.ports), raw.reshape(-1)))
            if policy_input.mean is not None:
                self.normalise.append((raw, x, np.asarray(policy_input.mean, dtype=np.float32),
                                       np.asarray(policy_input.std, dtype=np.float32)))
            self.binding.bind_cpu_input(policy_input.name, x)
        self._output = manifest.policy.output
        first = session.run([self._output], policy.feeds({k: np.asarray(v)[None] for k, v in first_values.items()}))[0]
        kind = next(o.type for o in session.get_outputs() if o.name == self._output)
        self.out = np.zeros(first.shape, dtype=_ORT_DTYPES.get(kind, first.dtype))
        self.binding.bind_output(self._output, "cpu", 0, self.out.dtype, list(self.out.shape), self.out.ctypes.data)

    def act(self, values: dict[str, np.ndarray]) -> np.ndarray:
        for ports, flat in self.writes:
            # one C call lays every port end to end in the buffer, cast as np.asarray(dtype) casts
            np.concatenate([values[name] for name in ports], axis=None, out=flat, casting="unsafe")
        for raw, x, mean, std in self.normalise:
            np.subtract(raw, mean, out=x)
            np.divide(x, std, out=x)
        self.policy.session.run_with_iobinding(self.binding)
        return self.policy.transform(self.out)[0]


class AgentNode(Node):
    def __init__(self, context: NodeContext, agent: ResolvedAgent):
        super().__init__(context)
        self.agent = agent
        self.manifest = agent.manifest
        self.inputs = {p.name: p for p in self.manifest.input_ports}
        self.action = self.manifest.action_port
        self.outputs = {self.action.name: self.action}
        self._policy: OnnxPolicy | None = None
        self._bound: BoundPolicy | None = None

    @property
    def policy(self) -> OnnxPolicy:
        # built on first use: `runtime check` builds nodes only to read their ports
        if self._policy is None:
            self._policy = OnnxPolicy(self.manifest, (self.agent.path / self.manifest.policy.file).read_bytes())
        return self._policy

    def step(self, t, inputs, new):
        if len(inputs) < len(self.inputs):
            return {}  # a policy needs every observation; the first messages are still on their way
        if self._bound is None:
            self._bound = BoundPolicy(self.policy, {name: inputs[name] for name in self.inputs})
        # a copy: the bound output buffer is overwritten by the next step, the bus may still hold this one
        action = np.array(self._bound.act(inputs), dtype=self.action.dtype)
        return {self.action.name: action.reshape(self.action.shape)}
