"""What an ONNX policy may contain, checked on the parsed graph before anything runs.

A package's policy comes from a stranger and is run by the registry on every upload and by every
client that installs it. Feed-forward policies need a small, well-tested part of ONNX, so
everything else is refused before onnxruntime ever sees the bytes: operators outside
`ALLOWED_OPS` (control flow, sequences and optionals, custom domains, model-local functions),
opsets outside `OPSETS`, more than `MAX_NODES` nodes, initializers over `MAX_INITIALIZER_ELEMENTS`,
subgraphs, sparse or external tensors, an Expand or ConstantOfShape to a constant shape over
`MAX_SHAPE_ELEMENTS`. What a graph of allowed operators can still cost at run time (a shape
computed at run time, a long chain of big tensors) is bounded by the sandbox
(`manifests/package_io/sandbox.py`), not here.

`ALLOWED_OPS` holds what the shipped agents use, what `torch.onnx.export(dynamo=False)` emits for
Stable-Baselines3 MLP, CNN and MultiInput policies (PPO, A2C, SAC, TD3, DQN) with observation
normalisation, tanh squashing, clipping and rescaling folded in (measured with torch 2.13, opset
17), and the plain feed-forward operators such exports produce for common layer choices
(activations, pooling, normalisation layers, reshapes).
"""
from __future__ import annotations

import onnx
import onnx.numpy_helper
from onnx import external_data_helper

from agentpkg.manifests.problems import Problem, Where

# Why each group is here: see the module docstring. Anything not listed is refused by name.
ALLOWED_OPS = frozenset({
    # linear layers and convolutions
    "MatMul", "Gemm", "Conv", "ConvTranspose", "MaxPool", "AveragePool", "GlobalAveragePool", "GlobalMaxPool",
    # element-wise arithmetic and comparisons
    "Add", "Sub", "Mul", "Div", "Neg", "Abs", "Exp", "Log", "Sqrt", "Pow", "Reciprocal", "Min", "Max", "Sum",
    "Mean", "Clip", "Floor", "Ceil", "Round", "Sign", "Erf", "Where", "Equal", "Less", "LessOrEqual", "Greater",
    "GreaterOrEqual", "Not", "And", "Or",
    # activations
    "Relu", "LeakyRelu", "Elu", "Selu", "Celu", "Gelu", "Sigmoid", "HardSigmoid", "HardSwish", "Softplus",
    "Softsign", "Tanh", "Softmax", "LogSoftmax", "PRelu",
    # normalisation layers (inference form)
    "BatchNormalization", "LayerNormalization", "InstanceNormalization", "Dropout",
    # reductions and the discrete-action head
    "ReduceSum", "ReduceMean", "ReduceMax", "ReduceMin", "ArgMax", "ArgMin",
    # shapes, indexing and constants
    "Reshape", "Flatten", "Squeeze", "Unsqueeze", "Transpose", "Concat", "Split", "Slice", "Gather",
    "GatherElements", "Shape", "Size", "Expand", "ConstantOfShape", "Identity", "Cast", "CastLike", "Constant", "Pad",
})

CONTROL_FLOW = frozenset({"Loop", "Scan", "If"})
SEQUENCE_OPS_PREFIXES = ("Sequence", "Optional")
SEQUENCE_OPS = frozenset({"SplitToSequence", "ConcatFromSequence"})

OPSETS = (7, 21)  # the default ONNX domain's versions accepted (the shipped agents use 17)
MAX_NODES = 10_000  # the shipped agents have about 30; a big CNN a few hundred
MAX_INITIALIZER_ELEMENTS = 16 * 1024 * 1024  # all weights together: 64 MB of float32, twice the per-file limit
MAX_SHAPE_ELEMENTS = 1 << 28  # a constant shape asking for more (1 GiB of float32) cannot fit the sandbox
MAX_SUBGRAPH_DEPTH = 4  # how deep the walk goes to name what is inside; any subgraph is refused anyway


def graph_problems(model: onnx.ModelProto, where: Where) -> list[Problem]:
    """Every way the parsed model leaves what a feed-forward policy needs, as messages; [] if none."""
    if any(external_data_helper.uses_external_data(t) for t in external_data_helper._get_all_tensors(model)):
        return [Problem(where, "the model keeps tensors in external data files; refused "
                "(export with all weights inside the .onnx file)")]
    problems = _opset_problems(model, where)
    if len(model.functions):
        names = ", ".join(f"{f.domain}.{f.name}" if f.domain else f.name for f in model.functions)
        problems.append(Problem(where, f"the model defines local functions ({names}); refused "
                        "(export without custom functions, e.g. torch.onnx.export(..., dynamo=False))"))
    nodes = list(_walk(model.graph, where, problems))
    if len(nodes) > MAX_NODES:
        problems.append(Problem(where, f"the graph has {len(nodes)} nodes, over the limit of {MAX_NODES}; refused"))
    seen = set()
    for node, depth in nodes:
        problem = _node_problem(node, depth)
        if problem is not None and (node.op_type, node.domain) not in seen:
            # one line per refused operator type: a graph of 10^4 custom nodes is one problem, not 10^4
            seen.add((node.op_type, node.domain))
            count = sum(1 for n, _ in nodes if n.op_type == node.op_type and n.domain == node.domain)
            more = f" (and {count - 1} more)" if count > 1 else ""
            problems.append(Problem(where, f"node '{_name(node)}'{more}: {problem}"))
    problems += _initializer_problems(model, nodes, where)
    problems += _constant_shape_problems(model, nodes, where)
    return problems


def _opset_problems(model: onnx.ModelProto, where: Where) -> list[Problem]:
    problems = []
    low, high = OPSETS
    for opset in model.opset_import:
        if opset.domain not in ("", "ai.onnx"):
            problems.append(Problem(where, f"the model imports the custom operator domain '{opset.domain}'; refused "
                            "(only the standard ONNX operators are allowed)"))
        elif not low <= opset.version <= high:
            problems.append(Problem(where, f"ONNX opset {opset.version} is outside the accepted {low}..{high} "
                            f"(export with opset_version={min(max(opset.version, low), high)})"))
    return problems


def _walk(graph: onnx.GraphProto, where: Where, problems: list[Problem]):
    """(node, depth) for the graph and the subgraphs in its nodes' attributes, without recursion."""
    stack = [(graph, 0)]
    too_deep = False
    while stack:
        current, depth = stack.pop()
        for node in current.node:
            yield node, depth
            for attribute in node.attribute:
                for sub in [attribute.g, *attribute.graphs] if attribute.type in (
                        onnx.AttributeProto.GRAPH, onnx.AttributeProto.GRAPHS) else []:
                    if depth + 1 > MAX_SUBGRAPH_DEPTH:
                        too_deep = True
                    else:
                        stack.append((sub, depth + 1))
    if too_deep:
        problems.append(Problem(where, f"subgraphs nest deeper than {MAX_SUBGRAPH_DEPTH} levels; refused "
                        "(a feed-forward policy has none)"))


def _node_problem(node: onnx.NodeProto, depth: int) -> str | None:
    op = node.op_type
    if node.domain not in ("", "ai.onnx"):
        return f"operator {node.domain}.{op} is from a custom domain; refused (only standard ONNX operators run)"
    if op in CONTROL_FLOW:
        return f"control flow ({op}) is refused: a policy must be a feed-forward graph (unroll it at export)"
    if op in SEQUENCE_OPS or op.startswith(SEQUENCE_OPS_PREFIXES):
        return f"sequence / optional operator {op} is refused: a policy maps tensors to tensors"
    if op not in ALLOWED_OPS:
        return (f"operator {op} is not on the allow-list of feed-forward policy operators; refused "
                "(see docs/manifest.md, 'The ONNX policy')")
    if depth > 0:
        return f"operator {op} sits in a subgraph; refused"
    return None


def _name(node: onnx.NodeProto) -> str:
    return node.name or (node.output[0] if len(node.output) else "?")


def _elements(tensor: onnx.TensorProto) -> int:
    count = 1
    for d in tensor.dims:
        count *= max(int(d), 0)
    return count


def _initializer_problems(model: onnx.ModelProto, nodes, where: Where) -> list[Problem]:
    problems = []
    if len(model.graph.sparse_initializer):
        problems.append(Problem(where, "the model has sparse initializers; refused (store weights as dense tensors)"))
    tensors = list(model.graph.initializer)
    for node, _ in nodes:
        for attribute in node.attribute:
            if attribute.type == onnx.AttributeProto.TENSOR:
                tensors.append(attribute.t)
            elif attribute.type == onnx.AttributeProto.SPARSE_TENSOR:
                problems.append(Problem(where, f"node '{_name(node)}' holds a sparse tensor; refused"))
    total = sum(_elements(t) for t in tensors)
    if total > MAX_INITIALIZER_ELEMENTS:
        biggest = max(tensors, key=_elements)
        problems.append(Problem(where, f"the weights and constants hold {total} elements, over the limit of "
                        f"{MAX_INITIALIZER_ELEMENTS} (largest: '{biggest.name}', {_elements(biggest)} elements); refused"))
    return problems


def _constant_shape_problems(model: onnx.ModelProto, nodes, where: Where) -> list[Problem]:
    """Expand / ConstantOfShape to a constant shape too big to ever run: refused by name, early.

    Shapes computed at run time are bounded by the sandbox's memory limit instead.
    """
    constants = {t.name: t for t in model.graph.initializer}
    for node, _ in nodes:
        if node.op_type == "Constant" and len(node.output):
            for attribute in node.attribute:
                if attribute.name == "value" and attribute.type == onnx.AttributeProto.TENSOR:
                    constants[node.output[0]] = attribute.t
    problems = []
    for node, _ in nodes:
        if node.op_type not in ("Expand", "ConstantOfShape"):
            continue
        shape = constants.get(node.input[1 if node.op_type == "Expand" else 0]) if len(node.input) else None
        if shape is None or shape.data_type != onnx.TensorProto.INT64 or _elements(shape) > 16:
            continue
        count = 1
        for d in onnx.numpy_helper.to_array(shape).reshape(-1).tolist():
            count *= max(int(d), 1)
        if count > MAX_SHAPE_ELEMENTS:
            problems.append(Problem(where, f"node '{_name(node)}' ({node.op_type}) asks for a tensor of {count} elements, "
                            f"over the limit of {MAX_SHAPE_ELEMENTS}; refused"))
    return problems
