"""Checking an untrusted ONNX graph against its manifest: what verify runs on every package.

`inspect_onnx_graph` checks what the graph may contain (`manifests/onnx_rules.py`, before anything
runs), its real inputs and outputs (names, shapes with their batch dimension, dtypes; recurrent
states in and out) against the declared ports, and a run on inputs sampled inside the declared
ranges (each port type says how its values are sampled, `PortType.sample`) in a sandboxed child
process (`manifests/package_io/sandbox.py`). The feeds and the action transform are the policy runner's
(`manifests/policy_runner.py`); only the run happens elsewhere, because the model is not trusted
yet. This module is the one that imports `onnx`: loading an installed, verified package never
does. No torch is needed on this path.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from agentpkg.manifests.errors import did_you_mean
from agentpkg.manifests.manifest import AgentManifest
from agentpkg.manifests.package_io.sandbox import RunResult, run_untrusted
from agentpkg.manifests.policy_runner import (
    action_bounds,
    apply_transform,
    feeds_for,
    input_layout,
    output_dtype,
    output_layout,
)
from agentpkg.manifests.port_types import PORT_TYPES
from agentpkg.manifests.problems import Problem, Where

if TYPE_CHECKING:
    import onnx

# The sampled run feeds at most this many values (inputs and outputs of the whole batch together),
# so that a port declaring 2^31 floats cannot make the verifier allocate batch x 2^31 of them.
MAX_SAMPLE_ELEMENTS = 1 << 22  # 16 MB of float32
SAMPLE_BATCH = 8  # the batch sampled when it fits the cap; smaller (down to 1) for big ports

# onnx.TensorProto's element types by number (fixed by the ONNX spec). `import onnx` (with ml_dtypes)
# costs ~0.5 s of CPU, so only the graph inspection of an untrusted package imports it: a runtime that
# runs already-checked policies needs onnxruntime alone.
_ONNX_DTYPES = {1: "float32", 11: "float64", 7: "int64", 6: "int32", 9: "bool", 2: "uint8", 4: "uint16"}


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

    problems: list[Problem] = field(default_factory=list)
    warnings: list[Problem] = field(default_factory=list)


Runner = Callable[[bytes, dict, str], RunResult]


def check_onnx_graph(manifest: AgentManifest, model_bytes: bytes, source: str) -> list[Problem]:
    """Every disagreement between the ONNX graph and the manifest, as messages; [] if none."""
    return inspect_onnx_graph(manifest, model_bytes, source).problems


def inspect_onnx_graph(manifest: AgentManifest, model_bytes: bytes, source: str,
                       run: Runner = run_untrusted) -> GraphReport:
    """Checks an untrusted graph: its contents, its layout against the ports, then a sampled run.

    `run` is the sandbox; the benchmark passes `sandbox.run_in_process` to measure what it costs.
    """
    import onnx

    from agentpkg.manifests.onnx_rules import graph_problems

    where = Where(file=manifest.policy.file, label=f"{source}: {manifest.policy.file}")
    try:
        model = onnx.load_model_from_string(model_bytes)
    except Exception as error:  # onnx raises DecodeError and friends; any of them means unreadable
        return GraphReport([Problem(where, f"not a readable ONNX model ({type(error).__name__})")])
    problems = graph_problems(model, where)
    if any("external data" in p for p in problems):
        return GraphReport(problems)
    if not problems:  # the checker walks what the rules let through, never a refused subgraph
        try:
            onnx.checker.check_model(model)
        except onnx.checker.ValidationError as error:
            problems.append(Problem(where, f"the ONNX checker refuses the model: {str(error).splitlines()[0]}"))
    problems += _layout_problems(manifest, model, where)
    if problems:
        return GraphReport(problems)
    return _run_sampled(manifest, model_bytes, where, run)


def _layout_problems(manifest: AgentManifest, model: onnx.ModelProto, where: Where) -> list[Problem]:
    problems = []
    initializers = {i.name for i in model.graph.initializer}
    graph_inputs = {i.name: i for i in model.graph.input if i.name not in initializers}
    graph_outputs = {o.name: o for o in model.graph.output}
    states = manifest.policy.state or []
    declared = {i.name for i in manifest.policy.inputs} | {b.input for b in states}
    for policy_input in manifest.policy.inputs:
        info = graph_inputs.get(policy_input.name)
        if info is None:
            problems.append(Problem(where, f"the manifest feeds ONNX input '{policy_input.name}', which the graph does not "
                            f"have{did_you_mean(policy_input.name, graph_inputs)} (graph inputs: {', '.join(graph_inputs)})"))
            continue
        shape, dtype = input_layout(manifest, policy_input.name)
        problems += _compare_tensor(where, f"input '{policy_input.name}'", info, shape, dtype,
                                    f"ports {', '.join(policy_input.ports)}")
    for binding in states:
        port = manifest.port(binding.port)
        for kind, name, found in (("input", binding.input, graph_inputs), ("output", binding.output, graph_outputs)):
            info = found.get(name)
            if info is None:
                problems.append(Problem(where, f"policy.state feeds recurrent state '{port.name}' through ONNX {kind} "
                                f"'{name}', which the graph does not have{did_you_mean(name, found)} (graph "
                                f"{kind}s: {', '.join(found)})"))
            else:
                problems += _compare_tensor(where, f"{kind} '{name}'", info, list(port.shape), port.dtype,
                                            f"recurrent state {port.name}")
    for name in sorted(set(graph_inputs) - declared):
        problems.append(Problem(where, f"the graph has input '{name}' that no manifest policy input feeds"))
    info = graph_outputs.get(manifest.policy.output)
    if info is None:
        problems.append(Problem(where, f"no ONNX output named '{manifest.policy.output}'"
                        f"{did_you_mean(manifest.policy.output, graph_outputs)} (graph outputs: {', '.join(graph_outputs)})"))
    else:
        problems += _compare_tensor(where, f"output '{manifest.policy.output}'", info, output_layout(manifest),
                                    output_dtype(manifest), f"action port {manifest.policy.action} ({manifest.policy.transform})")
    return problems


def _compare_tensor(where: Where, what: str, info, shape: list[int], dtype: str, declared_by: str) -> list[Problem]:
    problems = []
    dims = _dims(info)
    expected = ["B", *shape]
    got_dtype = _ONNX_DTYPES.get(info.type.tensor_type.elem_type, f"onnx type {info.type.tensor_type.elem_type}")
    if got_dtype != dtype:
        problems.append(Problem(where, f"{what} has dtype {got_dtype}, but {declared_by} declare {dtype}"))
    if len(dims) != len(expected) or [d for d in dims[1:]] != shape:
        problems.append(Problem(where, f"{what} has shape {_show(dims)}, but {declared_by} declare {_show(expected)} "
                        "(batch first)"))
    elif isinstance(dims[0], int) and dims[0] != 0:
        problems.append(Problem(where, f"{what} has a fixed batch size {dims[0]}; export it with a dynamic batch axis "
                        "(dynamic_axes={'<name>': {0: 'batch'}})"))
    return problems


def sample_batch(manifest: AgentManifest) -> int:
    """The sampled batch: `SAMPLE_BATCH`, shrunk so that it holds at most `MAX_SAMPLE_ELEMENTS` values.

    0 when one sample alone is over the cap (the run is then refused, nothing is allocated).
    """
    return min(SAMPLE_BATCH, MAX_SAMPLE_ELEMENTS // max(_sample_size(manifest), 1))


def _sample_size(manifest: AgentManifest) -> int:
    """The values one sample of the run holds: its inputs (recurrent states too) and its action."""
    return sum(p.size for p in [*manifest.input_ports, *manifest.state_ports]) + manifest.action_port.size


def sample_inputs(manifest: AgentManifest, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Values for every input port, as its type samples them (`PortType.sample`), by default drawn inside
    its declared range ([-1, 1] if it declares none)."""
    values = {}
    for port in manifest.input_ports:
        sample = PORT_TYPES[port.type].sample
        if sample is not None:
            x = sample(port, batch, rng)
        else:
            bounds = port.bounds()
            low, high = bounds if bounds is not None else (np.full(port.size, -1.0), np.full(port.size, 1.0))
            x = rng.uniform(low, high, size=(batch, port.size))
        values[port.name] = x.reshape(batch, *port.shape).astype(port.dtype)
    return values


def _run_sampled(manifest: AgentManifest, model_bytes: bytes, where: Where, run: Runner) -> GraphReport:
    batch = sample_batch(manifest)
    if batch < 1:
        size = _sample_size(manifest)
        return GraphReport([Problem(where, f"one sample of the declared ports holds {size} values, over the "
                            f"verification limit of {MAX_SAMPLE_ELEMENTS}; refused (declare smaller ports)")])
    values = sample_inputs(manifest, batch, np.random.default_rng(0))
    result = run(model_bytes, feeds_for(manifest, values, batch), manifest.policy.output)
    raw = result.output
    if result.problem is not None or raw is None:  # a RunResult holds one or the other
        return GraphReport([Problem(where, f"{result.problem}")])
    expected = (batch, *output_layout(manifest))
    if raw.shape != expected:
        return GraphReport([Problem(where, f"on a batch of {batch} the model returned shape {list(raw.shape)}, "
                            f"expected {list(expected)}")])
    if not np.all(np.isfinite(raw)):
        return GraphReport([Problem(where, "the model returned NaN or infinite values on inputs inside the declared ranges")])
    return GraphReport(warnings=_range_warnings(manifest, raw, where))


def _range_warnings(manifest: AgentManifest, raw: np.ndarray, where: Where) -> list[Problem]:
    """Actions outside the declared range on sampled inputs: legal, but a consumer may refuse them."""
    action = manifest.action_port
    bounds = action_bounds(manifest)
    if bounds is None or action.range is None:  # bounds come from the range
        return []
    scale = None if manifest.policy.scale is None else np.asarray(manifest.policy.scale, dtype=np.float32)
    actions = apply_transform(raw, manifest.policy.transform, scale, bounds)
    low, high = bounds
    slack = 1e-5 * np.maximum(1.0, np.maximum(np.abs(low), np.abs(high)))  # float32 rounding of the range
    outside = (actions < low - slack) | (actions > high + slack)
    if not outside.any():
        return []
    return [Problem(where, f"on {raw.shape[0]} sampled inputs, {int(outside.sum())} of {outside.size} action values of "
            f"port '{action.name}' fall outside its declared range {list(action.range)} after the "
            f"'{manifest.policy.transform}' transform (seen {float(actions.min()):.3g} .. {float(actions.max()):.3g}); "
            "clip them in the graph, or use transform = \"clip\"")]
