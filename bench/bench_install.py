"""Install: over HTTP vs a raw GET of the same bytes, 16 concurrent clients, memory of a 200 MB package.

The server runs as its own process (`agentpkg serve`), as a team would run it. Every figure is a
subject and a baseline measured the same way, interleaved, in the same run, medians with p25-p75:
- a cold install of a ~1 MB agent over HTTP (one request: resolve + archive, digest checked while
  it streams to disk, extracted from the verified file) vs an httpx GET of the same archive from
  the same server streamed to a file (goal <= 1.5x), wall and client CPU (`time.process_time`),
  and the same install inflating with zlib (the fallback where isal is missing) in the same rounds;
- the same on the embedded registry vs a plain copy of the blob file;
- 16 client threads: installs/s vs raw GETs/s, rounds alternating (ABAB), errors counted (goal 0);
- a 200 MB package (random data besides a small random-weight policy): publish and install as
  their own processes under `/usr/bin/time -v`, max RSS vs a process that only GETs the same
  archive into a file with httpx (goal < 200 MB), and the server's peak (VmHWM) around them.
  `BENCH_INSTALL_BIG_MB=0` skips it (it takes about a minute here); another number changes its size.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import httpx
import tomli_w

from agentpkg.client.registry import open_registry
from agentpkg.manifests.package_io import archive_stream
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService
from bench.bench_registry import HIDDEN_FOR_1MB, Homes, _archive, _free_port, _start_server
from bench.common import Result, compare, in_rounds, interleaved, median
from tests.factory import manifest_dict, mlp_onnx

ROUNDS = 30
CLIENTS = 16
PER_ROUND = 64  # installs (or GETs) per concurrent round, spread over the 16 clients
CONCURRENT_ROUNDS = 4
BIG_MB = int(os.environ.get("BENCH_INSTALL_BIG_MB", "200"))
GOAL_RSS_MB = 200


def run() -> list[Result]:
    root = Path(tempfile.mkdtemp(prefix="bench_install_"))
    try:
        return _run(root)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _run(root: Path) -> list[Result]:
    data = root / "data"
    service = RegistryService(RegistryConfig.for_folder(data))
    published = service.publish(_archive("big_agent", "1.0.0", mlp_onnx(5, 2, hidden=HIDDEN_FOR_1MB)))
    blob = service.blobs.path(published.sha256)
    results = [_embedded(root, data, blob, published.size)]
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    server = _start_server(data, port)
    try:
        archive_url = f"{url}/api/v1/agents/big_agent/versions/1.0.0/archive"
        results += _http(root, url, archive_url, published.size)
        results.append(_concurrent(root, url, archive_url))
    finally:
        server.terminate()
        server.wait(timeout=10)
        service.close()
    if BIG_MB > 0:
        results += _big(root / "big")
    return results


def _get_to_file(client: httpx.Client, url: str, target: Path) -> None:
    """The baseline: the same bytes from the same server, streamed into a file, nothing checked."""
    with client.stream("GET", url, headers={"Accept-Encoding": "identity"}) as response, open(target, "wb") as out:
        for chunk in response.iter_raw():
            out.write(chunk)


def _cold(root: Path, location: str, count: int):
    """A registry client and an `install()` that uses a fresh AGENTPKG_HOME each time (no store, no
    cache); the settings are made beforehand, so building them is not timed."""
    homes = Homes(root, location)
    fresh = iter([homes.settings() for _ in range(count)])
    registry = open_registry(homes.settings())

    def install() -> None:
        registry.settings = next(fresh)
        registry.install("big_agent@^1")
    return registry, install


def _embedded(root: Path, data: Path, blob: Path, size: int) -> Result:
    registry, install = _cold(root / "embedded_homes", str(data), 2 * ROUNDS + 4)
    copy = root / "copy.agent"

    subject, baseline = interleaved(install, lambda: shutil.copyfile(blob, copy), ROUNDS)
    registry.close()
    return compare("embedded install, 1 MB agent (cold)", subject, baseline, "copy of the blob",
                   note=f"{size / 1e6:.2f} MB archive")


def _http(root: Path, url: str, archive_url: str, size: int) -> list[Result]:
    """Install (ISA-L inflate, as shipped), install inflating with zlib, and the raw GET, in rounds
    (ABC CBA ...); the wall of each and the client's CPU of each, the first rounds untimed."""
    registry, install = _cold(root / "http_homes", url, 3 * ROUNDS + 8)
    plain = httpx.Client()
    target = root / "get.agent"
    cpu: dict[str, list[float]] = {"isal": [], "zlib": [], "get": []}

    def timed(key: str, fn):
        def call() -> None:
            start = time.process_time()
            fn()
            cpu[key].append(time.process_time() - start)
        return call

    def install_zlib() -> None:
        with _inflater(zlib.decompressobj):
            install()

    walls = in_rounds({"isal": timed("isal", install), "zlib": timed("zlib", install_zlib),
                       "get": timed("get", lambda: _get_to_file(plain, archive_url, target))}, ROUNDS)
    cpu = {key: samples[2:] for key, samples in cpu.items()}  # in_rounds' two warm-up rounds
    registry.close()
    plain.close()
    note = f"{size / 1e6:.2f} MB; one request per install"
    shipped = "isal" if archive_stream._decompressobj is not zlib.decompressobj else "zlib: isal is not installed"
    return [
        compare(f"HTTP install, 1 MB agent (cold; {shipped})", walls["isal"], walls["get"], "httpx GET to a file",
                goal="<= 1.5x", note=note),
        compare("HTTP install, 1 MB agent (cold; zlib inflate)", walls["zlib"], walls["get"], "httpx GET to a file",
                note=note + "; the fallback, in the same rounds"),
        compare(f"client CPU per HTTP install ({shipped})", cpu["isal"], cpu["get"], "CPU of the GET",
                note="time.process_time of the client process"),
        compare("client CPU per HTTP install (zlib inflate)", cpu["zlib"], cpu["get"], "CPU of the GET",
                note="time.process_time of the client process"),
    ]


@contextmanager
def _inflater(decompressobj):
    """Installs inflate with `decompressobj` inside the block (the bench's before/after of isal)."""
    shipped = archive_stream._decompressobj
    archive_stream._decompressobj = decompressobj
    try:
        yield
    finally:
        archive_stream._decompressobj = shipped


def _concurrent(root: Path, url: str, archive_url: str) -> Result:
    """Installs/s and GETs/s of 16 client threads, each with its own connection, rounds alternating."""
    homes = Homes(root / "concurrent_homes", url)
    fresh = [homes.settings() for _ in range((CONCURRENT_ROUNDS + 1) * PER_ROUND)]
    errors: list[str] = []
    lock = threading.Lock()
    mine = threading.local()  # each of the 16 threads: its own registry client and httpx client
    opened: list = []

    def clients():
        if not hasattr(mine, "registry"):
            mine.registry, mine.plain = open_registry(homes.settings()), httpx.Client()
            with lock:
                opened.extend((mine.registry, mine.plain))
        return mine.registry, mine.plain

    def install(_index: int) -> None:
        registry, _plain = clients()
        try:
            with lock:
                registry.settings = fresh.pop()
            registry.install("big_agent@^1")
        except Exception as error:  # counted: the goal is zero
            with lock:
                errors.append(repr(error))

    def get(_index: int) -> None:
        _registry, plain = clients()
        try:
            _get_to_file(plain, archive_url, root / f"concurrent_{threading.get_ident()}.agent")
        except Exception as error:
            with lock:
                errors.append(repr(error))

    pool = ThreadPoolExecutor(CLIENTS)

    def round_of(work) -> float:
        start = time.perf_counter()
        list(pool.map(work, range(PER_ROUND)))
        return PER_ROUND / (time.perf_counter() - start)

    installs, gets = [], []
    round_of(install), round_of(get)  # warm-up
    for index in range(CONCURRENT_ROUNDS):
        pair = ((install, installs), (get, gets))
        for work, rates in (pair if index % 2 == 0 else pair[::-1]):
            rates.append(round_of(work))
    pool.shutdown()
    for client in opened:
        client.close()
    # a rate: the ratio is installs/s over GETs/s (1.0 would be as fast as raw GETs)
    return Result(f"{CLIENTS} clients: installs/s", median(installs), "per s", median(gets), "raw GETs/s",
                  median(installs) / median(gets), goal="0 errors",
                  spread=f"min-max {min(installs):.0f}-{max(installs):.0f} vs {min(gets):.0f}-{max(gets):.0f} per s",
                  note=f"{len(installs) * PER_ROUND} installs, {len(errors)} errors"
                       + (f": {errors[0][:120]}" if errors else ""))


# The big package: memory ----------------------------------------------------------------------------

def _big_agent(folder: Path, megabytes: int) -> Path:
    """A small random-weight policy and `megabytes` of random data in four files (incompressible)."""
    folder.mkdir(parents=True)
    parts = [f"data/rollouts_{i}.csv" for i in range(4)]
    manifest = manifest_dict(name="huge_agent", version="1.0.0", files=["README.md", *parts])
    (folder / "agent.toml").write_text(tomli_w.dumps(manifest))
    (folder / "policy.onnx").write_bytes(mlp_onnx(5, 2, hidden=4096))
    (folder / "README.md").write_text("# huge_agent\n")
    (folder / "data").mkdir()
    for part in parts:
        with open(folder / part, "wb") as handle:
            for _ in range(megabytes // 4):
                handle.write(os.urandom(2**20))
    return folder


def _max_rss_mb(command: list[str], env: dict) -> tuple[float, float]:
    """(max RSS in MB, wall seconds) of `command` under /usr/bin/time -v."""
    start = time.perf_counter()
    done = subprocess.run(["/usr/bin/time", "-v", *command], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command[:4])}... failed: {done.stderr[-2000:]}")
    found = re.search(r"Maximum resident set size \(kbytes\): (\d+)", done.stderr)
    return int(found.group(1)) / 1024, wall


def _peak_mb(pid: int) -> float:
    """A running process's peak RSS (VmHWM) in MB."""
    status = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmHWM:\s+(\d+) kB", status).group(1)) / 1024


def _big(root: Path) -> list[Result]:
    folder = _big_agent(root / "huge_agent", BIG_MB)
    data = root / "data"
    data.mkdir(parents=True)
    (data / "registry.toml").write_text(f"max_upload_bytes = {(BIG_MB + 64) * 2**20}\n")
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    server = _start_server(data, port)
    cli = [sys.executable, "-c", "from agentpkg.client.cli.app import main; main()"]
    try:
        env = {**os.environ, "AGENTPKG_HOME": str(root / "home"), "AGENTPKG_REGISTRY": url,
               "AGENTPKG_TOKEN": (data / "admin-token").read_text().strip()}
        publish_rss, publish_s = _max_rss_mb(cli + ["publish", str(folder)], env)
        size = next((data / "blobs").iterdir()).stat().st_size
        install_rss, install_s = _max_rss_mb(cli + ["install", "huge_agent"], env)
        get = ("import httpx, sys\n"
               "with httpx.stream('GET', sys.argv[1]) as r, open(sys.argv[2], 'wb') as f:\n"
               "    [f.write(c) for c in r.iter_raw()]\n")
        get_rss, get_s = _max_rss_mb([sys.executable, "-c", get, f"{url}/api/v1/agents/huge_agent/versions/1.0.0"
                                      "/archive", str(root / "get.agent")], env)
        server_peak = _peak_mb(server.pid)
    finally:
        server.terminate()
        server.wait(timeout=10)
    note = f"{size / 1e6:.0f} MB archive"
    return [
        Result(f"publish {BIG_MB} MB package: client max RSS", publish_rss, "MB", get_rss, "httpx GET to a file",
               publish_rss / get_rss, goal=f"< {GOAL_RSS_MB} MB", note=f"{note}, {publish_s:.1f} s"),
        Result(f"install {BIG_MB} MB package: client max RSS", install_rss, "MB", get_rss, "httpx GET to a file",
               install_rss / get_rss, goal=f"< {GOAL_RSS_MB} MB",
               note=f"{note}, {install_s:.1f} s vs GET {get_s:.1f} s"),
        Result("server peak RSS after publish + install", server_peak, "MB", get_rss, "httpx GET to a file",
               server_peak / get_rss, note="the server process (VmHWM); the sandbox's helpers are their own"),
    ]


if __name__ == "__main__":
    for result in run():
        print(result.line())
