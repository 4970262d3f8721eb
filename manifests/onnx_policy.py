"""Running an agent's ONNX policy as its manifest declares, and checking the graph against it.

`OnnxPolicy` turns port values into ONNX inputs (ports concatenated and normalised as the
manifest says), runs onnxruntime, and turns the output into the action (argmax, tanh, scale,
clip to the declared range). `inspect_onnx_graph` checks an untrusted graph: what it may contain
(`manifests/onnx_rules.py`, before anything runs), its real inputs and outputs (names, shapes
with their batch dimension, dtypes) against the declared ports, and a run on inputs sampled
inside the declared ranges, in a sandboxed child process (`manifests/sandbox.py`). No torch is
needed on this path.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np
import onnxruntime as ort

from manifests.errors import did_you_mean
from manifests.manifest import AgentManifest, PolicyInput
from manifests.sandbox import RunResult, run_untrusted

if TYPE_CHECKING:
    import onnx

# The sampled run feeds at most this many values (inputs and outputs of the whole batch together),
# so that a port declaring 2^31 floats cannot make the verifier allocate batch x 2^31 of them.
MAX_SAMPLE_ELEMENTS = 1 << 22  # 16 MB of float32
SAMPLE_BATCH = 8  # the batch sampled when it fits the cap; smaller (down to 1) for big ports

# onnx.TensorProto's element types by number (fixed by the ONNX spec). `import onnx` (with ml_dtypes)
# costs ~0.5 s of CPU, so only the graph inspection of an untrusted package imports it: a runtime that
# runs already-checked policies needs onnxruntime alone.
_ONNX_DTYPES = {1: "float32", 11: "float64", 7: "int64", 6: "int32", 9: "bool"}


def session_from_bytes(model_bytes: bytes) -> ort.InferenceSession:
    options = ort.SessionOptions()
    # One thread: a single-sample policy is latency-bound, and the other core runs the simulation.
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    return ort.InferenceSession(model_bytes, sess_options=options, providers=["CPUExecutionProvider"])


def input_layout(manifest: AgentManifest, policy_input: PolicyInput) -> tuple[list[int], str]:
    """The shape without batch and the dtype this ONNX input must have."""
    ports = [manifest.port(p) for p in policy_input.ports]
    if len(ports) == 1:
        return list(ports[0].shape), ports[0].dtype
    return [sum(p.size for p in ports)], ports[0].dtype


def output_layout(manifest: AgentManifest) -> list[int]:
    action = manifest.action_port
    return [action.n] if manifest.policy.transform == "argmax" else list(action.shape)


class OnnxPolicy:
    """An agent's policy: `act({port: value}) -> action` for one sample, `act_batch` for many."""

    def __init__(self, manifest: AgentManifest, model_bytes: bytes):
        self.manifest = manifest
        self.session = session_from_bytes(model_bytes)
        self._inputs = _prepared_inputs(manifest)
        scale = manifest.policy.scale
        self._scale = None if scale is None else np.asarray(scale, dtype=np.float32)
        self._bounds = action_bounds(manifest)  # float32, once: `clip` runs on the hot path
        self._output = manifest.policy.output

    def feeds(self, values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The ONNX inputs for a batch of port values (concatenated, reshaped, normalised)."""
        return _batch_feeds(self._inputs, values)

    def raw_batch(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """The ONNX output before the action transform (q-values, or the unscaled action)."""
        return self.session.run([self._output], self.feeds(values))[0]

    def act_batch(self, values: dict[str, np.ndarray]) -> np.ndarray:
        return self.transform(self.raw_batch(values))

    def act(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """One sample: the runtime's hot path (a reach policy runs at 40 Hz), so no batch dicts."""
        feeds = {}
        for policy_input, (shape, dtype), (mean, std) in self._inputs:
            ports = policy_input.ports
            x = (np.asarray(values[ports[0]], dtype=dtype) if len(ports) == 1
                 else np.concatenate([np.asarray(values[p], dtype=dtype).reshape(-1) for p in ports]))
            x = x.reshape(1, *shape)
            feeds[policy_input.name] = x if mean is None else (x - mean) / std
        return self.transform(self.session.run([self._output], feeds)[0])[0]

    def transform(self, out: np.ndarray) -> np.ndarray:
        """A batch of raw ONNX outputs -> actions (for callers that run the session themselves)."""
        return apply_transform(out, self.manifest.policy.transform, self._scale, self._bounds)


def _prepared_inputs(manifest: AgentManifest) -> list:
    return [(i, input_layout(manifest, i), _as_arrays(i)) for i in manifest.policy.inputs]


def _batch_feeds(prepared: list, values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    feeds = {}
    for policy_input, (shape, dtype), (mean, std) in prepared:
        parts = [np.asarray(values[p]) for p in policy_input.ports]
        batch = parts[0].shape[0]
        x = parts[0] if len(parts) == 1 else np.concatenate([p.reshape(batch, -1) for p in parts], axis=1)
        x = x.astype(dtype, copy=False).reshape(batch, *shape)
        if mean is not None:
            x = (x - mean) / std
        feeds[policy_input.name] = x
    return feeds


def action_bounds(manifest: AgentManifest) -> tuple[np.ndarray, np.ndarray] | None:
    """The action port's declared (low, high) as float32 arrays of its shape; None without a range."""
    action = manifest.action_port
    bounds = action.bounds() if manifest.policy.transform != "argmax" else None
    if bounds is None:
        return None
    return tuple(np.asarray(b, dtype=np.float32).reshape(action.shape) for b in bounds)


def apply_transform(out: np.ndarray, transform: str, scale: np.ndarray | None,
                    bounds: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """A batch of raw policy outputs -> actions, as the manifest's `policy.transform` and `scale` say.

    `tanh` squashes then scales; `clip` scales then clips to the action port's declared range
    (`bounds`), so its actions are always inside that range: clip with scale 2 and range [-2, 2]
    maps a raw 0.7 to 1.4 and a raw 1.5 to 2.0.
    """
    if transform == "argmax":
        return out.argmax(axis=-1).astype(np.int64)[:, None]
    if transform == "tanh":
        out = np.tanh(out)
    if scale is not None:
        out = out * scale
    if transform == "clip":
        if bounds is None:
            raise ValueError("transform 'clip' clips to the action port's range: pass its bounds (action_bounds)")
        out = np.clip(out, bounds[0], bounds[1])
    return out


def _as_arrays(policy_input: PolicyInput):
    if policy_input.mean is None:
        return None, None
    return np.asarray(policy_input.mean, dtype=np.float32), np.asarray(policy_input.std, dtype=np.float32)


def _dims(value_info) -> list[int | str]:
    dims = []
    for d in value_info.type.tensor_type.shape.dim:
        dims.append(d.dim_value if d.HasField("dim_value") else (d.dim_param or "?"))
    return dims


def _show(dims: list) -> str:
    return "[" + ", ".join(str(d) for d in dims) + "]"


@dataclass
class GraphReport:
    """What verifying the graph found: `problems` refuse the package, `warnings` are shown."""

    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


Runner = Callable[[bytes, dict, str], RunResult]


def check_onnx_graph(manifest: AgentManifest, model_bytes: bytes, source: str) -> list[str]:
    """Every disagreement between the ONNX graph and the manifest, as messages; [] if none."""
    return inspect_onnx_graph(manifest, model_bytes, source).problems


def inspect_onnx_graph(manifest: AgentManifest, model_bytes: bytes, source: str,
                       run: Runner = run_untrusted) -> GraphReport:
    """Checks an untrusted graph: its contents, its layout against the ports, then a sampled run.

    `run` is the sandbox; the benchmark passes `sandbox.run_in_process` to measure what it costs.
    """
    import onnx

    from manifests.onnx_rules import graph_problems

    where = f"{source}: {manifest.policy.file}"
    try:
        model = onnx.load_model_from_string(model_bytes)
    except Exception as error:  # onnx raises DecodeError and friends; any of them means unreadable
        return GraphReport([f"{where}: not a readable ONNX model ({type(error).__name__})"])
    problems = graph_problems(model, where)
    if any("external data" in p for p in problems):
        return GraphReport(problems)
    if not problems:  # the checker walks what the rules let through, never a refused subgraph
        try:
            onnx.checker.check_model(model)
        except onnx.checker.ValidationError as error:
            problems.append(f"{where}: the ONNX checker refuses the model: {str(error).splitlines()[0]}")
    problems += _layout_problems(manifest, model, where)
    if problems:
        return GraphReport(problems)
    return _run_sampled(manifest, model_bytes, where, run)


def _layout_problems(manifest: AgentManifest, model: onnx.ModelProto, where: str) -> list[str]:
    problems = []
    initializers = {i.name for i in model.graph.initializer}
    graph_inputs = {i.name: i for i in model.graph.input if i.name not in initializers}
    graph_outputs = {o.name: o for o in model.graph.output}
    declared = {i.name for i in manifest.policy.inputs}
    for policy_input in manifest.policy.inputs:
        info = graph_inputs.get(policy_input.name)
        if info is None:
            problems.append(f"{where}: the manifest feeds ONNX input '{policy_input.name}', which the graph does not "
                            f"have{did_you_mean(policy_input.name, graph_inputs)} (graph inputs: {', '.join(graph_inputs)})")
            continue
        shape, dtype = input_layout(manifest, policy_input)
        problems += _compare_tensor(where, f"input '{policy_input.name}'", info, shape, dtype,
                                    f"ports {', '.join(policy_input.ports)}")
    for name in sorted(set(graph_inputs) - declared):
        problems.append(f"{where}: the graph has input '{name}' that no manifest policy input feeds")
    info = graph_outputs.get(manifest.policy.output)
    if info is None:
        problems.append(f"{where}: no ONNX output named '{manifest.policy.output}'"
                        f"{did_you_mean(manifest.policy.output, graph_outputs)} (graph outputs: {', '.join(graph_outputs)})")
    else:
        problems += _compare_tensor(where, f"output '{manifest.policy.output}'", info, output_layout(manifest),
                                    "float32", f"action port {manifest.policy.action} ({manifest.policy.transform})")
    return problems


def _compare_tensor(where: str, what: str, info, shape: list[int], dtype: str, declared_by: str) -> list[str]:
    problems = []
    dims = _dims(info)
    expected = ["B", *shape]
    got_dtype = _ONNX_DTYPES.get(info.type.tensor_type.elem_type, f"onnx type {info.type.tensor_type.elem_type}")
    if got_dtype != dtype:
        problems.append(f"{where}: {what} has dtype {got_dtype}, but {declared_by} declare {dtype}")
    if len(dims) != len(expected) or [d for d in dims[1:]] != shape:
        problems.append(f"{where}: {what} has shape {_show(dims)}, but {declared_by} declare {_show(expected)} "
                        "(batch first)")
    elif isinstance(dims[0], int) and dims[0] != 0:
        problems.append(f"{where}: {what} has a fixed batch size {dims[0]}; export it with a dynamic batch axis "
                        "(dynamic_axes={'<name>': {0: 'batch'}})")
    return problems


def sample_batch(manifest: AgentManifest) -> int:
    """The sampled batch: `SAMPLE_BATCH`, shrunk so that it holds at most `MAX_SAMPLE_ELEMENTS` values.

    0 when one sample alone is over the cap (the run is then refused, nothing is allocated).
    """
    per_sample = sum(p.size for p in manifest.input_ports) + manifest.action_port.size
    return min(SAMPLE_BATCH, MAX_SAMPLE_ELEMENTS // max(per_sample, 1))


def sample_inputs(manifest: AgentManifest, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Values for every input port, drawn inside its declared range ([-1, 1] if it declares none)."""
    values = {}
    for port in manifest.input_ports:
        if port.type in ("occupancy_grid", "flag"):
            x = rng.integers(0, 2, size=(batch, port.size)).astype(np.float64)
        else:
            bounds = port.bounds()
            low, high = bounds if bounds is not None else (np.full(port.size, -1.0), np.full(port.size, 1.0))
            x = rng.uniform(low, high, size=(batch, port.size))
        values[port.name] = x.reshape(batch, *port.shape).astype(port.dtype)
    return values


def _run_sampled(manifest: AgentManifest, model_bytes: bytes, where: str, run: Runner) -> GraphReport:
    batch = sample_batch(manifest)
    if batch < 1:
        size = sum(p.size for p in manifest.input_ports) + manifest.action_port.size
        return GraphReport([f"{where}: one sample of the declared ports holds {size} values, over the "
                            f"verification limit of {MAX_SAMPLE_ELEMENTS}; refused (declare smaller ports)"])
    values = sample_inputs(manifest, batch, np.random.default_rng(0))
    result = run(model_bytes, _batch_feeds(_prepared_inputs(manifest), values), manifest.policy.output)
    if result.problem is not None:
        return GraphReport([f"{where}: {result.problem}"])
    raw = result.output
    expected = (batch, *output_layout(manifest))
    if raw.shape != expected:
        return GraphReport([f"{where}: on a batch of {batch} the model returned shape {list(raw.shape)}, "
                            f"expected {list(expected)}"])
    if not np.all(np.isfinite(raw)):
        return GraphReport([f"{where}: the model returned NaN or infinite values on inputs inside the declared ranges"])
    return GraphReport(warnings=_range_warnings(manifest, raw, where))


def _range_warnings(manifest: AgentManifest, raw: np.ndarray, where: str) -> list[str]:
    """Actions outside the declared range on sampled inputs: legal, but a consumer may refuse them."""
    bounds = action_bounds(manifest)
    if bounds is None:
        return []
    scale = None if manifest.policy.scale is None else np.asarray(manifest.policy.scale, dtype=np.float32)
    actions = apply_transform(raw, manifest.policy.transform, scale, bounds)
    low, high = bounds
    slack = 1e-5 * np.maximum(1.0, np.maximum(np.abs(low), np.abs(high)))  # float32 rounding of the range
    outside = (actions < low - slack) | (actions > high + slack)
    if not outside.any():
        return []
    action = manifest.action_port
    return [f"{where}: on {raw.shape[0]} sampled inputs, {int(outside.sum())} of {outside.size} action values of "
            f"port '{action.name}' fall outside its declared range {list(action.range)} after the "
            f"'{manifest.policy.transform}' transform (seen {float(actions.min()):.3g} .. {float(actions.max()):.3g}); "
            "clip them in the graph, or use transform = \"clip\""]
