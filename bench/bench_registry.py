"""Registry: install over HTTP and embedded vs raw transfers, 16 concurrent clients, search at 1,000 versions.

The server runs as its own process (`agentpkg serve`), as a team would run it; the clients run here.
Every figure is next to a baseline measured in the same run:
- HTTP install of a ~1 MB agent (cold store and cache: resolve, download, digest, extract) vs a plain
  httpx GET of the same archive from the same server (goal <= 1.5x);
- embedded install vs a plain file copy of the blob;
- 16 client threads doing 500 cold installs in total: p50 / p99 vs one client alone, zero errors;
- resolve, info and search of an agent with 1,000 versions vs one with 10, embedded and over HTTP
  (interleaved, medians and p25-p75; goal <= 1.5x).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import tomli_w

from bench.common import Result, compare, interleaved, median, percentile, time_calls
from client.registry import open_registry
from client.settings import Settings
from manifests.archive import pack_files
from manifests.manifest import parse_manifest
from registry_server.auth import LOCAL
from registry_server.config import RegistryConfig
from registry_server.service import RegistryService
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
    server = subprocess.Popen([sys.executable, "-c", "from client.cli.app import main; main()", "serve",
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


def _cold_install(registry, homes: Homes, requirement: str) -> None:
    registry.settings = homes.settings()
    registry.install(requirement)


def run() -> list[Result]:
    root = Path(tempfile.mkdtemp(prefix="bench_registry_"))
    try:
        return _run(root) + _depth_results(root)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _run(root: Path) -> list[Result]:
    data = root / "data"
    big = _archive("big_agent", "1.0.0", mlp_onnx(5, 2, hidden=HIDDEN_FOR_1MB))
    service = RegistryService(RegistryConfig.for_folder(data))
    published = service.publish(big)
    sha, size = published["sha256"], published["size"]
    results = []

    # embedded install vs a plain copy of the blob
    homes = Homes(root / "embedded_homes", str(data))
    embedded = open_registry(homes.settings())
    copy_target = root / "copy.agent"
    copy_times = time_calls(lambda: shutil.copyfile(service.blobs.path(sha), copy_target), 30)
    install_times = time_calls(lambda: _cold_install(embedded, homes, "big_agent@^1"), 30)
    embedded.close()
    results.append(Result("embedded install, 1 MB agent (cold)", median(install_times) * 1e3, "ms",
                          median(copy_times) * 1e3, "file copy", median(install_times) / median(copy_times),
                          note=f"{size / 1e6:.2f} MB"))

    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    server = _start_server(data, port)
    try:
        results += _http_results(root, url, sha, size)
    finally:
        server.terminate()
        server.wait(timeout=10)
        service.close()
    return results


def _http_results(root: Path, url: str, sha: str, size: int) -> list[Result]:
    homes = Homes(root / "http_homes", url)
    registry = open_registry(homes.settings())
    plain = httpx.Client()
    archive_url = f"{url}/api/v1/agents/big_agent/versions/1.0.0/archive"
    get_times = time_calls(lambda: plain.get(archive_url).content, 30)
    install_times = time_calls(lambda: _cold_install(registry, homes, "big_agent@^1"), 30)
    registry.close()
    results = [Result("HTTP install, 1 MB agent (cold)", median(install_times) * 1e3, "ms", median(get_times) * 1e3,
                      "httpx GET same bytes", median(install_times) / median(get_times), goal="<= 1.5x")]

    # 16 clients, each with its own connection, 500 cold installs between them
    clients = [open_registry(homes.settings()) for _ in range(16)]
    latencies: list[float] = []
    errors: list[str] = []

    def client_work(index: int) -> None:
        registry = clients[index]
        for _ in range(500 // 16 + (1 if index < 500 % 16 else 0)):
            start = time.perf_counter()
            try:
                _cold_install(registry, homes, "big_agent@^1")
                latencies.append(time.perf_counter() - start)
            except Exception as error:  # counted: the goal is zero
                errors.append(repr(error))

    start = time.perf_counter()
    with ThreadPoolExecutor(16) as pool:
        list(pool.map(client_work, range(16)))
    wall = time.perf_counter() - start
    for client in clients:
        client.close()
    solo = median(install_times)
    note = f"{len(latencies)} installs, {len(errors)} errors, {len(latencies) / wall:.0f} installs/s"
    results.append(Result("16 clients x 500 installs: p50", median(latencies) * 1e3, "ms", solo * 1e3,
                          "one client p50", median(latencies) / solo, note=note))
    results.append(Result("16 clients x 500 installs: p99", percentile(latencies, 99) * 1e3, "ms", solo * 1e3,
                          "one client p50", percentile(latencies, 99) / solo, goal="0 errors",
                          note=errors[0] if errors else "0 errors"))
    return results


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
            session.add_all(service._new_row(template.model_copy(update={"version": v}), first["sha256"],
                                             first["size"], LOCAL) for v in versions[1:])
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
