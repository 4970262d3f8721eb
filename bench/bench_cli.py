"""CLI start-up: each everyday command, as a process, vs `python -c pass` (interleaved; goal <= +0.3 s).

The console scripts (`agentpkg`, `runtime`) run as a user runs them, each command a fresh process,
against an embedded registry with one published and installed agent; the baseline is the same
interpreter starting and doing nothing, measured in alternation with it. The figure that matters is
the added time (the subject's median minus the baseline's), printed with the ratio and the spread.
The note adds the same for the child's CPU time (user + system), which a loaded machine disturbs
far less than wall time: on a busy 2-core machine the wall figures can be several times the CPU's.
"""
from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import tomli_w

from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService
from bench.common import Result, compare, interleaved, median
from tests.factory import manifest_dict, mlp_onnx

ROUNDS = 10
GOAL_ADDED_S = 0.3
COMMANDS = [("agentpkg", ["--help"]), ("agentpkg", ["--version"]), ("agentpkg", ["list"]),
            ("agentpkg", ["search", "reach"]), ("agentpkg", ["info", "bench_agent"]),
            ("runtime", ["--help"]), ("runtime", ["--version"])]


def _script(name: str) -> list[str]:
    """The installed console script beside this interpreter; else the same entry point through `-c`."""
    installed = Path(sys.executable).with_name(name)
    if installed.is_file():
        return [str(installed)]
    module = "agentpkg.client.cli.app" if name == "agentpkg" else "agentpkg.runtime.cli.app"
    return [sys.executable, "-c", f"from {module} import main; main()"]


def _runner(command: list[str], env: dict, cpu: list[float] | None = None):
    """Runs `command` once per call; appends its CPU seconds (user + system) to `cpu`."""
    def run() -> None:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        done = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, timeout=120)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} failed: {done.stderr.decode(errors='replace')}")
        if cpu is not None:
            cpu.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
    return run


def _home(root: Path) -> dict:
    """An AGENTPKG_HOME whose embedded registry holds one agent, installed."""
    env = {**os.environ, "AGENTPKG_HOME": str(root / "home"), "AGENTPKG_REGISTRY": str(root / "registry")}
    env.pop("AGENTPKG_DEBUG", None)
    manifest = manifest_dict(name="bench_agent", version="1.0.0")
    archive = pack_files({"agent.toml": tomli_w.dumps(manifest).encode(), "policy.onnx": mlp_onnx(5, 2),
                          "README.md": b"# bench_agent\n"})
    service = RegistryService(RegistryConfig.for_folder(root / "registry"))
    try:
        service.publish(archive)
    finally:
        service.close()
    _runner(_script("agentpkg") + ["install", "bench_agent"], env)()
    return env


def run() -> list[Result]:
    root = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        env = _home(root)
        results = []
        for script, args in COMMANDS:
            subject_cpu, base_cpu = [], []
            subject, base = interleaved(_runner(_script(script) + args, env, subject_cpu),
                                        _runner([sys.executable, "-c", "pass"], env, base_cpu), ROUNDS)
            added = median(subject) - median(base)
            # the warm-up rounds ran too: their CPU samples are the first ones
            cpu_added = median(subject_cpu[-ROUNDS:]) - median(base_cpu[-ROUNDS:])
            results.append(compare(f"{script} {' '.join(args)}", subject, base, "python -c pass",
                                   goal=f"<= +{GOAL_ADDED_S * 1e3:.0f} ms",
                                   note=f"wall +{added * 1e3:.0f} ms{'' if added <= GOAL_ADDED_S else ' OVER'}, "
                                        f"CPU +{cpu_added * 1e3:.0f} ms"))
        return results
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    for result in run():
        print(result.line())
