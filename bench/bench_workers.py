"""Registry workers: installs/s and p50/p99 latency of 64 concurrent clients against 1 and 4 workers on PostgreSQL.

The server is a real `agentpkg serve --workers N --database postgresql://...` process over a
throwaway PostgreSQL cluster (`tests/postgres.py`; skipped, saying why, without PostgreSQL's
binaries); the 64 clients are threads here, each with its own `Registry` (its own connections)
and a fresh AGENTPKG_HOME per install, so every install is cold: resolve, download, digest check,
verification, extraction into the store. Both servers (1 worker and 4, over the same database and
blobs) run from the start, and batches of installs go to one then the other in alternating order
(ABBA), so both see the same moments of the machine's load; 4 workers are reported against 1 as a
ratio, with the spread of the per-batch rates. The clients share this machine's cores with the workers: on a 2-core
machine expect little gain (the ratio measures the cores, not the design); the number of cores
is printed with the ratio.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx

from agentpkg.client.registry import open_registry
from agentpkg.registry_server.asgi import WORKER_HEADER_VARIABLE
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService
from bench.bench_registry import Homes, _archive, _free_port
from bench.common import Result, median, percentile
from tests import postgres
from tests.factory import mlp_onnx

CLIENTS = 64
ROUNDS = 4  # per server, alternating
INSTALLS_PER_ROUND = 2  # per client: 64 x 2 x 4 = 512 installs per server
HIDDEN = 3_700  # ~100 KB of weights: the request path, not the copying, is what workers share out


def run() -> list[Result]:
    bin_dir = postgres.find_bin_dir()
    if bin_dir is None:
        print(f"skipped: {postgres.SKIP_REASON}", flush=True)
        return []
    root = Path(tempfile.mkdtemp(prefix="bench_workers_"))
    cluster = postgres.Cluster(bin_dir).start()
    try:
        return _run(root, cluster)
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


def _run(root: Path, cluster: postgres.Cluster) -> list[Result]:
    database = cluster.new_database(template=None)
    data = root / "data"
    service = RegistryService(RegistryConfig.for_folder(data, database_url=database))
    service.publish(_archive("bench_agent", "1.0.0", mlp_onnx(5, 2, hidden=HIDDEN)))
    service.close()
    measured = _measure_alternating(root, data, database)
    one, four = measured[1], measured[4]
    cores = os.cpu_count()
    results = []
    for workers, found in measured.items():
        note = f"{found['installs']} installs, {found['errors']} errors, per-batch installs/s p25-p75 " \
               f"{found['rate_p25']:.0f}-{found['rate_p75']:.0f}"
        results.append(Result(f"{CLIENTS} clients, {workers} worker(s): installs/s", found["rate"], "installs/s",
                              one["rate"], "1 worker", found["rate"] / one["rate"],
                              goal="0 errors", note=note if not found["first_error"] else found["first_error"]))
        results.append(Result(f"{CLIENTS} clients, {workers} worker(s): p50", found["p50"] * 1e3, "ms",
                              one["p50"] * 1e3, "1 worker p50", found["p50"] / one["p50"]))
        results.append(Result(f"{CLIENTS} clients, {workers} worker(s): p99", found["p99"] * 1e3, "ms",
                              one["p99"] * 1e3, "1 worker p99", found["p99"] / one["p99"]))
    print(f"4 workers vs 1: {four['rate'] / one['rate']:.2f}x the installs/s on {cores} cores "
          "(clients and workers share them)", flush=True)
    return results


def _measure_alternating(root: Path, data: Path, database: str) -> dict[int, dict]:
    """Both servers up, then ROUNDS batches to each in ABBA order; the installs/s is the median of
    the batches' rates, the latencies pooled."""
    servers, urls = {}, {}
    try:
        for workers in (1, 4):
            port = _free_port()
            servers[workers] = _start(root, data, database, port, workers)
            urls[workers] = f"http://127.0.0.1:{port}"
        found = {workers: {"latencies": [], "errors": [], "rates": []} for workers in servers}
        for index in range(ROUNDS):
            for workers in ((1, 4) if index % 2 == 0 else (4, 1)):
                latencies, errors, wall = _batch(root / f"homes_{workers}_{index}", urls[workers])
                found[workers]["latencies"] += latencies
                found[workers]["errors"] += errors
                found[workers]["rates"].append(len(latencies) / wall)
    finally:
        for server in servers.values():
            server.terminate()
            server.wait(timeout=30)
    return {workers: {"installs": len(f["latencies"]), "errors": len(f["errors"]),
                      "first_error": f["errors"][0] if f["errors"] else "", "rate": median(f["rates"]),
                      "rate_p25": percentile(f["rates"], 25), "rate_p75": percentile(f["rates"], 75),
                      "p50": median(f["latencies"]), "p99": percentile(f["latencies"], 99)}
            for workers, f in found.items()}


def _cold_install(registry, homes: Homes, requirement: str) -> None:
    registry.settings = homes.settings()  # a fresh home: no store, no cache
    registry.install(requirement)


def _batch(homes_dir: Path, url: str) -> tuple[list[float], list[str], float]:
    """CLIENTS threads, INSTALLS_PER_ROUND cold installs each: (latencies, errors, wall seconds)."""
    homes = Homes(homes_dir, url)
    clients = [open_registry(homes.settings()) for _ in range(CLIENTS)]
    latencies: list[float] = []
    errors: list[str] = []

    def client_work(index: int) -> None:
        for _ in range(INSTALLS_PER_ROUND):
            start = time.perf_counter()
            try:
                _cold_install(clients[index], homes, "bench_agent@^1")
                latencies.append(time.perf_counter() - start)
            except Exception as error:  # counted: the goal is zero
                errors.append(repr(error)[:200])

    start = time.perf_counter()
    with ThreadPoolExecutor(CLIENTS) as pool:
        list(pool.map(client_work, range(CLIENTS)))
    wall = time.perf_counter() - start
    for client in clients:
        client.close()
    shutil.rmtree(homes_dir, ignore_errors=True)
    return latencies, errors, wall


def _start(root: Path, data: Path, database: str, port: int, workers: int) -> subprocess.Popen:
    log = root / f"server_{workers}.log"
    env = {**os.environ, "AGENTPKG_HOME": str(root / "server_home"), WORKER_HEADER_VARIABLE: "1"}
    server = subprocess.Popen([str(Path(sys.executable).with_name("agentpkg")), "serve", "--port", str(port),
                               "--data", str(data), "--database", database, "--workers", str(workers)],
                              stdout=log.open("w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
    deadline = time.monotonic() + 180
    pids: set[str] = set()
    while len(pids) < workers:  # every worker up and warm before the clock starts
        if server.poll() is not None or time.monotonic() > deadline:
            server.kill()
            raise RuntimeError(f"agentpkg serve --workers {workers} did not start: {log.read_text()[-2000:]}")
        try:
            answer = httpx.get(f"http://127.0.0.1:{port}/api/v1/health", headers={"Connection": "close"})
            pids.add(answer.headers.get("x-agentpkg-worker", "one"))
        except httpx.TransportError:
            time.sleep(0.1)
    return server
