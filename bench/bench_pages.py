"""Web page latency with 1,000 versions in the registry vs 10, and vs a `/api/v1/health` call.

Registries behind real uvicorn servers (`ThreadedServer`): one with 10 versions of one agent,
one with 1,000 (100 agents x 10 versions, each published for real: verified, semver-checked), and
one whose 1,000 versions are all one agent's (the worst case for an agent page).
Each page (the index, a filtered search, an agent page, a version page, a diff) is fetched from
both, and the health call beside them, one after the other in rounds (interleaved, the order
reversed every other round, so all see the same moments of the machine's load), over keep-alive
connections; each line prints both sides' p25-p75. The median of each gives the
page's time at 1,000 versions (goal < 50 ms), its ratio to the same page at 10 versions (paging in
SQL keeps it near 1x) and to the health call (the cost of the page itself over the HTTP round trip).
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import httpx
import tomli_w

from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.serve import ThreadedServer
from agentpkg.registry_server.service import RegistryService
from bench.common import Result, compare, in_rounds
from tests.factory import manifest_dict, mlp_onnx

ROUNDS = 200
AGENTS, VERSIONS = 100, 10
PAGES = {"index": "/", "search": "/?q=reach&goal=position3d&level=low", "agent": "/agents/agent_000",
         "version": "/agents/agent_000/1.3.0", "diff": "/agents/agent_000/diff/1.3.0...1.4.0"}
# the worst case for an agent page: all 1,000 versions are one agent's (its versions table lists them all)
DEEP_PAGES = ("index", "agent", "version", "diff")


def _fill(service: RegistryService, agents: int, versions: int = VERSIONS) -> None:
    onnx = mlp_onnx(5, 2)
    for a in range(agents):
        for v in range(versions):
            manifest = manifest_dict(name=f"agent_{a:03d}", version=f"1.{v}.0", tags=["reach", f"batch{a % 7}"],
                                     description=f"Reach agent number {a}, version {v}.")
            service.publish(pack_files({"agent.toml": tomli_w.dumps(manifest).encode(), "policy.onnx": onnx,
                                        "README.md": f"# agent {a}\n\nVersion {v}.\n".encode()}))


def run() -> list[Result]:
    root = Path(tempfile.mkdtemp(prefix="bench_pages_"))
    try:
        return _run(root)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _run(root: Path) -> list[Result]:
    small, large, deep = (RegistryService(RegistryConfig.for_folder(root / name)) for name in ("small", "large", "deep"))
    _fill(small, 1)
    _fill(large, AGENTS)
    _fill(deep, 1, AGENTS * VERSIONS)
    with ThreadedServer(small) as small_server, ThreadedServer(large) as large_server, \
            ThreadedServer(deep) as deep_server, httpx.Client(base_url=small_server.url) as at_10, \
            httpx.Client(base_url=large_server.url) as at_1000, httpx.Client(base_url=deep_server.url) as one_agent:
        calls = {("health", "1000"): lambda: at_1000.get("/api/v1/health")}
        for page, path in PAGES.items():
            calls[(page, "10")] = lambda path=path: at_10.get(path, headers={"Accept": "text/html"})
            calls[(page, "1000")] = lambda path=path: at_1000.get(path, headers={"Accept": "text/html"})
        for page in DEEP_PAGES:
            calls[(page, "deep")] = lambda path=PAGES[page]: one_agent.get(path, headers={"Accept": "text/html"})
        for call in calls.values():  # every page must answer
            call().raise_for_status()
        samples = in_rounds(calls, ROUNDS, warmup=5)
    for service in (small, large, deep):
        service.close()
    health = samples[("health", "1000")]
    results = []
    for page in PAGES:
        at_1000, at_10 = samples[(page, "1000")], samples[(page, "10")]
        results.append(compare(f"page {page} at 1,000 versions vs at 10", at_1000, at_10, "10 versions",
                               goal="< 50 ms"))
        results.append(compare(f"page {page} at 1,000 versions vs health", at_1000, health, "health"))
    for page in DEEP_PAGES:
        results.append(compare(f"page {page}, one agent of 1,000 versions vs 10", samples[(page, "deep")],
                               samples[(page, "10")], "10 versions", goal="< 50 ms"))
    return results
