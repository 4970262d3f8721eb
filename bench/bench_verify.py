"""Sandboxed graph verification of the shipped agents vs. the same checks run in process (interleaved).

The first sandboxed call of a process starts the helper interpreter: that cold call is measured
several times (the helper closed before each) in alternation with warm sandboxed calls.
"""
from __future__ import annotations

from pathlib import Path

from agentpkg.manifests.manifest import load_manifest
from agentpkg.manifests.onnx_policy import inspect_onnx_graph
from agentpkg.manifests.package_io import sandbox
from bench.common import Result, compare, interleaved

AGENTS = Path(__file__).resolve().parent.parent / "agents"


COLD_ROUNDS = 5


def run() -> list[Result]:
    results = []
    for name in ("low_reach_panda", "high_stacking"):
        manifest = load_manifest(AGENTS / name)
        model = (AGENTS / name / manifest.policy.file).read_bytes()

        def sandboxed():
            assert not inspect_onnx_graph(manifest, model, "bench").problems

        def in_process():
            assert not inspect_onnx_graph(manifest, model, "bench", run=sandbox.run_in_process).problems

        ours, base = interleaved(sandboxed, in_process, rounds=20)
        results.append(compare(f"verify graph {name}, sandboxed", ours, base, "in process",
                               note="fork of a warm helper + rlimits + pipes"))
    manifest = load_manifest(AGENTS / "low_reach_panda")
    model = (AGENTS / "low_reach_panda" / manifest.policy.file).read_bytes()

    def cold():
        sandbox._pool.close()  # the next sandboxed call starts the helper interpreter again
        inspect_onnx_graph(manifest, model, "bench")

    cold_s, warm_s = interleaved(cold, lambda: inspect_onnx_graph(manifest, model, "bench"), rounds=COLD_ROUNDS,
                                 warmup=1)
    results.append(compare("verify graph, first sandboxed call", cold_s, warm_s, "warm sandboxed",
                           note="starts the helper interpreter once per process"))
    return results
