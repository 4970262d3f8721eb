"""Cold start: a new process to its first action with `agentpkg.load`, vs. a raw onnxruntime session on the same file.

Every sample is a fresh interpreter (`sys.executable -c ...`) timed from just before it is
spawned to the moment its first action exists (the child prints `time.perf_counter()` there:
CLOCK_MONOTONIC, the same clock in both processes), so interpreter start, imports, loading and
the first call count, the child's exit does not. The baseline imports numpy and onnxruntime,
creates an `InferenceSession` on the installed agent's `policy.onnx` (one thread, as agentpkg
does) and runs it once on a prepared input. The subjects:

- `agentpkg.load("low_reach_ur5e")` + `act`: the store of a temporary AGENTPKG_HOME holds it,
  installed from its embedded registry and loaded once beforehand, so this load takes the store's
  match and starts from its verification record (`client/verified_record.py`): numpy, onnxruntime
  and the runner, no pydantic, no registry, no `onnx` (goal <= 1.5x);
- the same with `registry=` the embedded registry: asked for the best match (SQLAlchemy, the
  signature check), then the same record;
- `agentpkg.load(<the store folder>)`: a path, so verified in full, graph and sandboxed run included
  (what every load cost before installed packages kept their verification).

All of them run in the same rounds, the order reversed every other round (`bench.common.in_rounds`),
and the medians give the ratios, printed with each side's p25-p75.
"""
from __future__ import annotations

import functools
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from bench.common import Result, compare, in_rounds

ROOT = Path(__file__).resolve().parent.parent
AGENT = "low_reach_ur5e"
ROUNDS = 15

_OBSERVATION = "{{n: np.zeros(p.shape, p.dtype) for n, p in agent.ports.items()}}"
RAW = """
import time, numpy as np, onnxruntime as ort
options = ort.SessionOptions(); options.intra_op_num_threads = 1; options.inter_op_num_threads = 1
session = ort.InferenceSession({policy!r}, sess_options=options, providers=["CPUExecutionProvider"])
x = session.get_inputs()[0]
session.run(None, {{x.name: np.zeros((1, x.shape[1]), np.float32)}})
print(time.perf_counter())
"""
LOAD = """
import time, numpy as np, agentpkg
agent = agentpkg.load({source!r}{options})
agent.act(""" + _OBSERVATION + """)
print(time.perf_counter())
"""


def _first_action_s(code: str, env: dict[str, str]) -> float:
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, check=True, capture_output=True,
                          text=True).stdout.split()[-1]
    return float(done) - start


def run() -> list[Result]:
    from agentpkg.client.registry import open_registry

    with tempfile.TemporaryDirectory() as home:
        env = {**os.environ, "AGENTPKG_HOME": home}
        env.pop("AGENTPKG_REGISTRY", None)
        env.pop("AGENTPKG_OFFLINE", None)
        previous = os.environ.get("AGENTPKG_HOME")
        os.environ["AGENTPKG_HOME"] = home
        try:
            with open_registry(registry=str(Path(home) / "registry")) as registry:
                registry.publish(ROOT / "agents" / AGENT)
        finally:
            if previous is None:
                os.environ.pop("AGENTPKG_HOME")
            else:
                os.environ["AGENTPKG_HOME"] = previous
        load = LOAD.format(source=AGENT, options="")
        _first_action_s(load, env)  # installs it and verifies it once (the record)
        folder = next((Path(home) / "agents" / AGENT).iterdir())
        codes = {"raw": RAW.format(policy=str(folder / "policy.onnx")), "load": load,
                 "registry": LOAD.format(source=AGENT, options=f", registry={str(Path(home) / 'registry')!r}"),
                 "verified in full": LOAD.format(source=str(folder), options="")}
        calls: dict[str, Callable[[], object]] = {name: functools.partial(_first_action_s, code, env)
                                                   for name, code in codes.items()}
        samples = in_rounds(calls, ROUNDS, warmup=1)
    base = samples["raw"]
    return [
        compare(f"load('{AGENT}') + act, installed", samples["load"], base, "raw session", goal="<= 1.5x",
                note="from the store's record"),
        compare(f"load('{AGENT}', registry=...) + act", samples["registry"], base, "raw session",
                note="the embedded registry asked"),
        compare("load(<store folder>) + act, verified in full", samples["verified in full"], base, "raw session",
                note="graph check + sandboxed run"),
    ]
