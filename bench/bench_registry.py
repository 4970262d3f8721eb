"""Registry: install over HTTP and embedded vs raw transfers, 16 concurrent clients, search at 1,000 versions.

The server runs as its own process (`agentpkg serve`), as a team would run it; the clients run here.
Every figure is next to a baseline measured in the same run:
- HTTP install of a ~1 MB agent (cold store and cache: resolve, download, digest, extract) vs a plain
  httpx GET of the same archive from the same server (goal <= 1.5x);
- embedded install vs a plain file copy of the blob;
- 16 client threads doing 500 cold installs in total: p50 / p99 vs one client alone, zero errors;
- search by interface over 1,000 published versions vs a single-row SELECT on the same database.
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
from sqlalchemy import select

from bench.common import Result, median, percentile, time_calls
from client.registry import open_registry
from client.settings import Settings
from manifests.archive import pack_files
from registry_server.config import RegistryConfig
from registry_server.db import VersionRow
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
        return _run(root)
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
        results += _search_results(service, url)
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


def _search_results(service: RegistryService, url: str) -> list[Result]:
    onnx = mlp_onnx(5, 2)
    robots = ("ur5e", "panda", "toy")
    for i in range(100):
        for minor in range(10 if i else 9):  # + big_agent = 1,000 versions
            service.publish(_archive(f"agent_{i:03d}", f"1.{minor}.0", onnx, robots[i % 3]))
    query = dict(level="low", robot="ur5e", goal="position3d", action="joint_velocities")
    search_times = time_calls(lambda: service.search(**query), 50)

    def one_row():
        with service.sessions() as session:
            session.execute(select(VersionRow.id).where(VersionRow.id == 1)).one()

    row_times = time_calls(one_row, 50)
    hits = len(service.search(**query))
    http = httpx.Client()
    params = {"level": "low", "robot": "ur5e", "goal": "position3d", "action": "joint_velocities"}
    http_search = time_calls(lambda: http.get(f"{url}/api/v1/agents", params=params).json(), 50)
    health = time_calls(lambda: http.get(f"{url}/api/v1/health").json(), 50)
    http.close()
    return [
        Result("search 1,000 versions (service, in-process)", median(search_times) * 1e3, "ms",
               median(row_times) * 1e3, "1-row SELECT", median(search_times) / median(row_times),
               note=f"{hits} agents match"),
        Result("search 1,000 versions (HTTP)", median(http_search) * 1e3, "ms", median(health) * 1e3,
               "GET /health", median(http_search) / median(health)),
    ]


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


if __name__ == "__main__":
    for result in run():
        print(result.line())
