"""`agentpkg.Agent.act` on one sample vs. a raw onnxruntime `InferenceSession.run` on the same prepared input.

The baseline is the same session (the agent's policy runner's, one thread) fed the ONNX input already built
(ports concatenated, float32, batch of one): all that is left is onnxruntime. `act` gets the port
values as a caller has them (a dict of float32 arrays of the ports' shapes, or the one array of a
single-input agent) and adds the input checks, the concatenation and the action transform. The
calls alternate one by one (`bench.common.in_rounds`: raw, act, ... then the reverse) and each is
timed alone, so all see the same moment of the machine's load; the medians of the per-call times
give the ratio (goal <= 1.5x), printed with each side's p25-p75.
`strict=True` (the range checked too) and the checked path (float64 lists, converted and checked
port by port) are shown for reference.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from agentpkg.client.agent import Agent, load
from agentpkg.manifests.onnx_policy import sample_inputs
from bench.common import Result, compare, in_rounds

ROOT = Path(__file__).resolve().parent.parent
AGENTS = ["low_reach_ur5e", "high_stacking"]
CALLS = 20000


def _inputs(agent: Agent):
    """(what a caller passes to act, the prepared ONNX feeds for the raw session)."""
    batch = sample_inputs(agent.manifest, 1, np.random.default_rng(0))
    values = {name: value[0] for name, value in batch.items()}
    feeds = agent._runner.inputs(batch)
    given = values if len(values) > 1 else next(iter(values.values()))
    return given, feeds


def run() -> list[Result]:
    results = []
    for name in AGENTS:
        agent = load(ROOT / "agents" / name)
        given, feeds = _inputs(agent)
        session, outputs = agent._runner.session, [agent.manifest.policy.output]
        slow = {k: np.asarray(v, dtype=np.float64).tolist() for k, v in (given.items() if isinstance(given, dict)
                                                                          else [(next(iter(agent.ports)), given)])}
        raw = lambda: session.run(outputs, feeds)  # noqa: E731
        fast = lambda: agent.act(given)  # noqa: E731
        checked = lambda: agent.act(slow)  # noqa: E731
        strict_agent = load(ROOT / "agents" / name, strict=True)
        strict = lambda: strict_agent.act(given)  # noqa: E731
        samples = in_rounds({"raw": raw, "act": fast, "checked": checked, "strict": strict}, CALLS, warmup=500)
        shape = "dict of " + str(len(agent.ports)) + " ports" if isinstance(given, dict) else "one array"
        results.append(compare(f"act {name} ({shape})", samples["act"], samples["raw"], "session.run",
                               scale=1e6, unit="us/call", goal="<= 1.5x"))
        results.append(compare(f"act {name} (strict=True: range checked)", samples["strict"], samples["raw"],
                               "session.run", scale=1e6, unit="us/call"))
        results.append(compare(f"act {name} (float64 lists: checked path)", samples["checked"], samples["raw"],
                               "session.run", scale=1e6, unit="us/call"))
    return results
