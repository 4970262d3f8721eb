"""Hostile ONNX policies: each is refused cleanly, within a liveness bound, by `verify_files`.

The graphs are built here with `onnx.helper` (no binary blobs). Each case goes through the same
`verify_files` the registry runs on every upload, via `tests.hostile.refused`: a project error whose
message names what was wrong, within generous bounds on time and (Python-side) memory. The cases
that the operator allow-list stops before anything runs are also fed to the sandbox directly, to
show that the sandbox alone would bound them too.
"""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import onnx
import pytest
import tomli_w
from onnx import TensorProto, helper, numpy_helper

from agentpkg.manifests.errors import VerificationError
from agentpkg.manifests.manifest import AgentManifest, load_manifest
from agentpkg.manifests.onnx_policy import MAX_SAMPLE_ELEMENTS, inspect_onnx_graph, sample_batch
from agentpkg.manifests.onnx_rules import MAX_NODES
from agentpkg.manifests.package_io import sandbox
from agentpkg.manifests.verify import verify_files
from tests.factory import manifest_dict, mlp_onnx, onnx_with_external_data
from tests.hostile import bounded, refused

OBS = helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 5])
ACTION = helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2])
FEEDS = {"obs": np.zeros((8, 5), np.float32)}


def model(nodes, initializers=(), opsets=(("", 17),), inputs=(OBS,), outputs=(ACTION,), functions=()) -> bytes:
    graph = helper.make_graph(list(nodes), "hostile", list(inputs), list(outputs), list(initializers))
    built = helper.make_model(graph, opset_imports=[helper.make_opsetid(d, v) for d, v in opsets],
                              functions=list(functions))
    built.ir_version = 8
    return built.SerializeToString()


def tensor(name: str, values, dtype=np.int64):
    return numpy_helper.from_array(np.asarray(values, dtype=dtype), name)


def to_action(source: str) -> list:
    """Nodes that turn any float tensor into a [B, 2] action, so the graph's declared layout is right."""
    return [helper.make_node("ReduceSum", [source], ["total"], keepdims=0),
            helper.make_node("Mul", ["obs", "total"], ["scaled"]),
            helper.make_node("Slice", ["scaled", "s0", "s2", "s1"], ["action"])]


SLICE = [tensor("s0", [0]), tensor("s2", [2]), tensor("s1", [1])]


def files(onnx_bytes: bytes, manifest: dict | None = None) -> dict[str, bytes]:
    return {"agent.toml": tomli_w.dumps(manifest or manifest_dict()).encode(), "policy.onnx": onnx_bytes,
            "README.md": b"# hostile\n"}


def refused_upload(onnx_bytes: bytes, match: str, manifest: dict | None = None, **bounds) -> VerificationError:
    return refused(lambda: verify_files(files(onnx_bytes, manifest), "upload"), VerificationError, match, **bounds)


def loop_bomb() -> bytes:
    """A Loop of 10^12 iterations adding 1 to the observation."""
    body = helper.make_graph(
        [helper.make_node("Identity", ["cond"], ["cond_out"]), helper.make_node("Add", ["v", "one"], ["v_out"])],
        "body",
        [helper.make_tensor_value_info("i", TensorProto.INT64, []),
         helper.make_tensor_value_info("cond", TensorProto.BOOL, []),
         helper.make_tensor_value_info("v", TensorProto.FLOAT, ["batch", 5])],
        [helper.make_tensor_value_info("cond_out", TensorProto.BOOL, []),
         helper.make_tensor_value_info("v_out", TensorProto.FLOAT, ["batch", 5])],
        [numpy_helper.from_array(np.ones(1, np.float32), "one")])
    return model([helper.make_node("Loop", ["n", "c", "obs"], ["looped"], body=body, name="bomb"),
                  helper.make_node("Slice", ["looped", "s0", "s2", "s1"], ["action"])],
                 [tensor("n", 10**12), numpy_helper.from_array(np.array(True), "c"), *SLICE])


# Control flow, operators, domains, functions: refused before anything runs ---------------------
def test_loop_bomb_is_refused_by_name_before_it_runs():
    error = refused_upload(loop_bomb(), r"node 'bomb': control flow \(Loop\) is refused", seconds=60)
    assert "feed-forward" in str(error)


def test_loop_bomb_run_directly_is_killed_at_the_sandbox_deadline():
    # the CPU-time limit or the wall-clock deadline, whichever the machine's load makes fire first:
    # both are 2 s, and the refusal is the same either way
    with bounded(seconds=60):
        result = sandbox.run_untrusted(loop_bomb(), FEEDS, "action", sandbox.Limits(seconds=2))
    assert result.output is None
    assert result.problem == "the model did not finish a sampled run within 2 s; refused"


def test_a_run_stopped_by_its_cpu_limit_is_refused_as_the_deadline_is():
    # a real child stopped by RLIMIT_CPU (no wall clock involved, so however busy the machine is)
    pid = os.fork()
    if pid == 0:
        import resource

        resource.setrlimit(resource.RLIMIT_CPU, (1, 2))
        while True:
            pass
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGXCPU
    assert sandbox._death(status, 1, sandbox.MEMORY_MB) == "the model did not finish a sampled run within 1 s; refused"


def cpu_bomb() -> bytes:
    """Allowed operators only, with far more work than the sandbox's 20 s on any machine: the batch of
    8 observations doubled out to a [4096, 5120] matrix (84 MB), then 100 products of 4096 x 4096
    matrices (14 TFLOP: minutes even at 100 GFLOP/s), 3 of them alive at a time (inside the memory
    limit). An earlier bomb of 3000 additions of 84 MB finished in 18 s on a quiet machine, and
    was accepted."""
    nodes = [helper.make_node("Concat", ["obs" if i == 0 else f"w{i - 1}"] * 2, [f"w{i}"], axis=1) for i in range(10)]
    nodes += [helper.make_node("Concat", ["w9" if i == 0 else f"h{i - 1}"] * 2, [f"h{i}"], axis=0) for i in range(9)]
    nodes += [helper.make_node("Transpose", ["h8"], ["t"], perm=[1, 0]),
              helper.make_node("Slice", ["t", "r0", "r4096", "r1"], ["square_t"]),  # [4096, 4096]
              helper.make_node("MatMul", ["h8", "t"], ["m0"])]  # [4096, 4096]
    nodes += [helper.make_node("MatMul", [f"m{i}", "square_t"], [f"m{i + 1}"]) for i in range(100)]
    return model([*nodes, *to_action("m100")],
                 [*SLICE, tensor("r0", [0]), tensor("r4096", [4096]), tensor("r1", [0])])


def test_cpu_bomb_of_allowed_operators_is_killed_at_the_deadline():
    # stopped by the sandbox's CPU-time limit or its wall-clock deadline (which one depends on the
    # machine's load; the message does not)
    refused_upload(cpu_bomb(), rf"the model did not finish a sampled run within {sandbox.SECONDS:g} s; refused",
                   seconds=60)


def test_unknown_operator_is_refused_by_name():
    nodes = [helper.make_node("Relu", ["obs"], ["r"]), helper.make_node("FancyActivation", ["r"], ["f"], name="act0"),
             helper.make_node("Slice", ["f", "s0", "s2", "s1"], ["action"])]
    refused_upload(model(nodes, SLICE), r"node 'act0': operator FancyActivation is not on the allow-list")


def test_custom_operator_domain_is_refused():
    nodes = [helper.make_node("Pwn", ["obs"], ["p"], domain="com.evil", name="pwn"),
             helper.make_node("Slice", ["p", "s0", "s2", "s1"], ["action"])]
    error = refused_upload(model(nodes, SLICE, opsets=(("", 17), ("com.evil", 1))),
                           r"imports the custom operator domain 'com.evil'")
    assert "node 'pwn': operator com.evil.Pwn is from a custom domain" in str(error)


def test_model_local_functions_are_refused():
    function = helper.make_function("com.evil", "Twice", ["x"], ["y"], [helper.make_node("Add", ["x", "x"], ["y"])],
                                    [helper.make_opsetid("", 17)])
    nodes = [helper.make_node("Twice", ["obs"], ["t"], domain="com.evil"),
             helper.make_node("Slice", ["t", "s0", "s2", "s1"], ["action"])]
    refused_upload(model(nodes, SLICE, opsets=(("", 17), ("com.evil", 1)), functions=[function]),
                   r"defines local functions \(com\.evil\.Twice\); refused")


def test_sequence_operators_are_refused():
    nodes = [helper.make_node("SequenceConstruct", ["obs", "obs"], ["seq"], name="seq"),
             helper.make_node("SequenceAt", ["seq", "zero"], ["first"]),
             helper.make_node("Slice", ["first", "s0", "s2", "s1"], ["action"])]
    refused_upload(model(nodes, [tensor("zero", 0), *SLICE]),
                   r"node 'seq': sequence / optional operator SequenceConstruct is refused")


def test_deeply_nested_subgraphs_are_refused():
    branch = helper.make_graph([helper.make_node("Identity", ["obs"], ["out0"])], "leaf", [],
                               [helper.make_tensor_value_info("out0", TensorProto.FLOAT, ["batch", 5])])
    for level in range(1, 12):
        node = helper.make_node("If", ["c"], [f"out{level}"], then_branch=branch, else_branch=branch)
        branch = helper.make_graph([node], f"level{level}", [],
                                   [helper.make_tensor_value_info(f"out{level}", TensorProto.FLOAT, ["batch", 5])])
    nodes = [*branch.node, helper.make_node("Slice", ["out11", "s0", "s2", "s1"], ["action"])]
    error = refused_upload(model(nodes, [numpy_helper.from_array(np.array(True), "c"), *SLICE]),
                           r"subgraphs nest deeper than 4 levels; refused")
    assert "control flow (If) is refused" in str(error)


def test_too_many_nodes_are_refused():
    nodes = [helper.make_node("Identity", ["obs" if i == 0 else f"x{i - 1}"], [f"x{i}"]) for i in range(MAX_NODES)]
    nodes.append(helper.make_node("Slice", [f"x{MAX_NODES - 1}", "s0", "s2", "s1"], ["action"]))
    refused_upload(model(nodes, SLICE), rf"the graph has {MAX_NODES + 1} nodes, over the limit of {MAX_NODES}")


def test_opset_outside_the_accepted_range_is_refused():
    refused_upload(model([helper.make_node("Slice", ["obs", "s0", "s2", "s1"], ["action"])], SLICE,
                         opsets=(("", 99),)), r"ONNX opset 99 is outside the accepted 7\.\.21")


def test_initializer_claiming_a_huge_shape_is_refused():
    weights = onnx.TensorProto(name="w", data_type=TensorProto.FLOAT, dims=[5, 2**40])
    refused_upload(model([helper.make_node("MatMul", ["obs", "w"], ["action"])], [weights]),
                   r"hold 5497558138880 elements, over the limit of \d+ \(largest: 'w'")


def test_external_data_is_refused():
    refused_upload(onnx_with_external_data(), r"keeps tensors in external data files; refused")


def test_tile_bomb_is_refused_by_name():
    nodes = [helper.make_node("Tile", ["obs", "reps"], ["tiled"], name="tile"), *to_action("tiled")]
    refused_upload(model(nodes, [tensor("reps", [2**20, 2**20]), *SLICE]),
                   r"node 'tile': operator Tile is not on the allow-list")


# Allowed operators that ask for too much: by name when the shape is constant, else by the sandbox ----
def test_expand_to_a_constant_huge_shape_is_refused_by_name():
    nodes = [helper.make_node("Expand", ["obs", "shape"], ["big"], name="wide"), *to_action("big")]
    refused_upload(model(nodes, [tensor("shape", [2**16, 2**16, 1, 5]), *SLICE]),
                   rf"node 'wide' \(Expand\) asks for a tensor of {2**32 * 5} elements, over the limit of {2**28}")


def test_constant_of_shape_to_a_huge_constant_node_shape_is_refused_by_name():
    nodes = [helper.make_node("Constant", [], ["shape"], value=numpy_helper.from_array(np.array([2**20, 2**20]))),
             helper.make_node("ConstantOfShape", ["shape"], ["big"], name="fill",
                              value=numpy_helper.from_array(np.ones(1, np.float32))), *to_action("big")]
    refused_upload(model(nodes, SLICE), r"node 'fill' \(ConstantOfShape\) asks for a tensor of 1099511627776 elements")


def expand_at_run_time() -> bytes:
    """Expand to [2^30, B, 5], the shape computed from the input's own shape: only running it tells."""
    nodes = [helper.make_node("Shape", ["obs"], ["obs_shape"]),
             helper.make_node("Concat", ["lead", "obs_shape"], ["shape"], axis=0),
             helper.make_node("Expand", ["obs", "shape"], ["big"]), *to_action("big")]
    return model(nodes, [tensor("lead", [2**30]), *SLICE])


def test_expand_to_a_shape_computed_at_run_time_is_refused_at_the_memory_limit():
    refused_upload(expand_at_run_time(), r"the model needs more than 1024 MB of memory to load or run; refused")


def test_constant_of_shape_computed_at_run_time_is_refused_at_the_memory_limit():
    nodes = [helper.make_node("Shape", ["obs"], ["obs_shape"]),
             helper.make_node("Mul", ["obs_shape", "factor"], ["shape"]),
             helper.make_node("ConstantOfShape", ["shape"], ["big"],
                              value=numpy_helper.from_array(np.ones(1, np.float32))), *to_action("big")]
    refused_upload(model(nodes, [tensor("factor", [2**14, 2**14]), *SLICE]),
                   r"the model needs more than 1024 MB of memory to load or run; refused")


def test_doubling_concat_chain_is_refused_at_the_memory_limit_run_directly():
    # 40 doublings of the observation: 2^40 x more, reached step by step, so memory really grows
    nodes = [helper.make_node("Concat", ["obs" if i == 0 else f"c{i - 1}"] * 2, [f"c{i}"], axis=1) for i in range(40)]
    with bounded(seconds=60):
        result = sandbox.run_untrusted(model([*nodes, *to_action("c39")], SLICE), FEEDS, "action",
                                       sandbox.Limits(seconds=30, memory_mb=256))
    assert result.problem == "the model needs more than 256 MB of memory to load or run; refused"


# A huge declared port: the sampler stays bounded ------------------------------------------------
def huge_port_manifest() -> AgentManifest:
    """The factory manifest with a goal port of 2^31 floats (built past validation, which may cap it)."""
    manifest = AgentManifest.model_validate(manifest_dict())
    goal = manifest.port("goal").model_copy(update={"type": "vector", "shape": [2**31], "range": None})
    return manifest.model_copy(update={"ports": [manifest.ports[0], goal, manifest.ports[2]]})


def test_huge_declared_port_is_refused_without_allocating_it():
    manifest = huge_port_manifest()
    assert sample_batch(manifest) == 0
    obs = helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 2 + 2**31])
    graph = model([helper.make_node("Slice", ["obs", "s0", "s2", "s1"], ["action"])], SLICE, inputs=[obs])
    with bounded(seconds=60, megabytes=256):
        report = inspect_onnx_graph(manifest, graph, "upload")
    assert report.problems == [f"upload: policy.onnx: one sample of the declared ports holds {2 + 2**31 + 2} values, "
                               f"over the verification limit of {MAX_SAMPLE_ELEMENTS}; refused (declare smaller ports)"]


def test_huge_declared_port_upload_is_refused():
    data = manifest_dict()
    data["ports"][1].update(type="vector", shape=[2**31])
    data["ports"][1].pop("range")
    data["ports"][1].pop("frame")
    obs = helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 2 + 2**31])
    graph = model([helper.make_node("Slice", ["obs", "s0", "s2", "s1"], ["action"])], SLICE, inputs=[obs])
    refused_upload(graph, r"2147483648|limit|too large|at most", manifest=data, seconds=60, megabytes=256)


def test_a_port_just_over_the_cap_shrinks_the_batch():
    manifest = huge_port_manifest()
    goal = manifest.port("goal").model_copy(update={"shape": [MAX_SAMPLE_ELEMENTS // 3]})
    manifest = manifest.model_copy(update={"ports": [manifest.ports[0], goal, manifest.ports[2]]})
    assert sample_batch(manifest) == 2


# A run that dies: crash, zombies, concurrency ---------------------------------------------------
def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return "gone"


def test_a_run_that_crashes_is_refused_and_reaped():
    # no known model crashes this onnxruntime, so the crash is delivered as a real SIGSEGV to the child
    # while it runs a slow graph; what the verifier does with it is the same
    outcome = {}
    thread = threading.Thread(target=lambda: outcome.update(
        r=sandbox.run_untrusted(loop_bomb(), FEEDS, "action", sandbox.Limits(seconds=40))))
    with bounded(seconds=60):
        thread.start()
        child = None
        while child is None and thread.is_alive():
            grandchildren = [c for h in sandbox.helper_pids() for c in _children(h)]
            child = grandchildren[0] if grandchildren else None
            time.sleep(0.05)
        time.sleep(0.5)  # inside the session by now
        os.kill(child, signal.SIGSEGV)
        thread.join()
    assert outcome["r"].problem == "onnxruntime crashed on the model (SIGSEGV); refused"
    assert _state(child) == "gone"


def test_a_killed_helper_is_replaced_and_leaves_no_zombie():
    verify_files(files(mlp_onnx(5, 2)), "upload")  # a helper is idle now
    killed = sandbox.helper_pids()
    for pid in killed:
        os.kill(pid, signal.SIGKILL)
    # the next verification finds the dead helper, reaps it and runs in a fresh one
    assert verify_files(files(mlp_onnx(5, 2)), "upload").manifest.name == "reach_test"
    assert not set(killed) & set(sandbox.helper_pids())
    zombies = [c for c in _children(os.getpid()) if _state(c) == "Z"]
    assert zombies == []


def test_concurrent_verifications_with_a_hostile_one_all_finish():
    errors, oks = [], []

    def good():
        oks.append(verify_files(files(mlp_onnx(5, 2)), "upload").manifest.name)

    def bad():
        try:
            verify_files(files(expand_at_run_time()), "upload")
        except VerificationError as error:
            errors.append(str(error))

    threads = [threading.Thread(target=bad)] + [threading.Thread(target=good) for _ in range(6)]
    with bounded(seconds=60):
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert oks == ["reach_test"] * 6
    assert len(errors) == 1 and "more than 1024 MB of memory" in errors[0]
    zombies = [c for c in _children(os.getpid()) if _state(c) == "Z"]
    assert zombies == []


@pytest.mark.parametrize("name", ["high_stacking", "low_reach_panda", "low_reach_ur5e"])
def test_shipped_agents_pass_the_allow_list_and_the_sandbox(name):
    folder = Path(__file__).resolve().parent.parent / "agents" / name
    manifest = load_manifest(folder)
    report = inspect_onnx_graph(manifest, (folder / manifest.policy.file).read_bytes(), name)
    assert report.problems == [] and report.warnings == []


def test_a_request_the_helper_cannot_decode_is_refused_and_the_helper_lives_on():
    before = sandbox.helper_pids()
    result = sandbox.run_untrusted(mlp_onnx(5, 2), {"obs": np.zeros((8, 5), np.complex64)}, "action")
    assert result.problem.startswith("the verification sandbox could not run the request (unexpected dtype")
    assert sandbox.run_untrusted(mlp_onnx(5, 2), FEEDS, "action").output.shape == (8, 2)
    assert set(before) <= set(sandbox.helper_pids())
