"""Registry: resolve, info and search at 1,000 versions of one agent vs 10.

The server runs as its own process (`agentpkg serve`), as a team would run it; the clients run here.
Every figure is next to a baseline measured in the same run:
- resolve, info and search of an agent with 1,000 versions vs one with 10, embedded and over HTTP
  (interleaved, medians and p25-p75; goal <= 1.5x).
Installs (one request vs a raw GET, 16 clients, the memory of a 200 MB package) are
`bench/bench_install.py`, which uses the helpers here (`_archive`, `_start_server`, `Homes`).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import tomli_w

from agentpkg.client.registry import open_registry
from agentpkg.client.settings import Settings
from agentpkg.manifests.manifest import parse_manifest
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.auth import LOCAL
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService
from bench.common import Result, compare, interleaved
from tests.factory import manifest_dict, mlp_onnx

HIDDEN_FOR_1MB = 37_000  # (5 + 2) floats per hidden unit: ~1 MB of weights


def _archive(name: str, version: str, onnx: bytes, robot: str = "toy") -> bytes:
    manifest = manifest_dict(name=name, version=version)
    manifest["embodiment"]["robot"] = robot
    return pack_files({"agent.toml": tomli_w.dumps(manifest).encode(), "policy.onnx": onnx,
                       "README.md": f"# {name}\n".encode()})


def _start_server(data: Path, port: int) -> subprocess.Popen:
    # its output goes to a file: an undrained pipe fills with access-log lines and stalls the server
    log = data.parent / "server.log"
    server = subprocess.Popen([sys.executable, "-c", "from agentpkg.client.cli.app import main; main()", "serve",
                               "--port", str(port), "--data", str(data)], stdout=log.open("w"),
                              stderr=subprocess.STDOUT, env={**os.environ, "AGENTPKG_HOME": str(data.parent)})
    for _ in range(600):
        if server.poll() is not None:
            raise RuntimeError(f"the registry server did not start: {log.read_text()}")
        try:
            httpx.get(f"http://127.0.0.1:{port}/api/v1/health")
            return server
        except httpx.TransportError:
            time.sleep(0.05)
    raise RuntimeError("the registry server does not answer")


class Homes:
    """A fresh AGENTPKG_HOME per install, so every install is cold (no store, no cache)."""

    def __init__(self, root: Path, registry: str, token: str | None = None):
        self.root, self.registry, self.token = root, registry, token
        self.count = 0
        self.lock = threading.Lock()

    def settings(self) -> Settings:
        with self.lock:
            self.count += 1
            home = self.root / f"home{self.count}"
        return Settings(home=home, registry=self.registry, token=self.token, debug=False)


def run() -> list[Result]:
    root = Path(tempfile.mkdtemp(prefix="bench_registry_"))
    try:
        return _depth_results(root)
    finally:
        shutil.rmtree(root, ignore_errors=True)


DEPTH = {"shallow_agent": 10, "deep_agent": 1000}
DEPTH_ROUNDS = 40


def _depth_results(root: Path) -> list[Result]:
    """resolve / info / search of one agent with 1,000 versions vs one with 10 (same registry,
    interleaved), through the client, embedded and over HTTP; goal <= 1.5x.

    Each agent's first version is published for real; its other versions are rows as publish
    writes them (`RegistryService._new_row`, the manifest with that version) pointing at the same
    archive, which is enough for these calls (none downloads) and takes seconds, not minutes.
    """
    data = root / "depth"
    service = RegistryService(RegistryConfig.for_folder(data))
    onnx = mlp_onnx(5, 2)
    for name, count in DEPTH.items():
        versions = [f"{1 + i // 100}.{i % 100}.0" for i in range(count)]
        first = service.publish(_archive(name, versions[0], onnx))
        template = parse_manifest(tomli_w.dumps(manifest_dict(name=name, version=versions[0])), "bench")
        with service.sessions() as session:
            session.add_all(service._new_row(template.model_copy(update={"version": v}), first.sha256,
                                             first.size, LOCAL) for v in versions[1:])
            session.commit()
    port = _free_port()
    server = _start_server(data, port)
    results = []
    try:
        for way, location in (("embedded", str(data)), ("HTTP", f"http://127.0.0.1:{port}")):
            registry = open_registry(Settings(home=root / "depth_home", registry=location))
            calls = {"resolve": lambda name: registry.resolve(name), "info": lambda name: registry.info(name),
                     "search": lambda name: registry.search(name)}
            for call_name, call in calls.items():
                deep, shallow = interleaved(lambda: call("deep_agent"), lambda: call("shallow_agent"), DEPTH_ROUNDS)
                results.append(compare(f"{call_name}, 1,000 versions vs 10 ({way})", deep, shallow,
                                       "same, 10 versions", goal="<= 1.5x"))
            registry.close()
    finally:
        server.terminate()
        server.wait(timeout=10)
        service.close()
    return results


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


if __name__ == "__main__":
    for result in run():
        print(result.line())
