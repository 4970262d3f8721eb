"""Load on a served registry: many clients publishing and installing, busy loops beside them, a tally.

Shared by `tests/test_registry_load.py` (half a minute, asserts) and `bench/bench_load.py` (minutes,
prints). The server is a real `agentpkg serve --workers N` subprocess over PostgreSQL; the CPU
stress is plain busy-loop processes (`python -c 'while True: pass'`), one per core by default.

Each client is a thread with its own connections. It publishes new versions of its own agent
(the archive's bytes straight to `POST /agents`, as `agentpkg publish` sends them), now and then
publishes the same bytes again (which must answer "already published"), and installs versions any
client published, cold (a fresh AGENTPKG_HOME each time), checking that the installed archive is
byte for byte what was published (its sha256 against the one taken before the upload). What a
client met is counted by kind: requests done, 503s retried (the client retries them itself,
`client.retry`), connections lost (retried or not), other 5xx, and every error that reached it.
The server's log is read for workers its supervisor killed ("Child process [...] died").
"""
from __future__ import annotations

import hashlib
import os
import random
import shutil
import subprocess
import sys
import threading
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import httpx
import tomli_w

from agentpkg.client.registry import open_registry
from agentpkg.client.remote import RemoteBackend
from agentpkg.client.retry import RetryPolicy
from agentpkg.client.settings import Settings
from agentpkg.manifests.errors import AgentpkgError, RegistryBusy
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.asgi import WORKER_HEADER_VARIABLE
from tests.factory import manifest_dict, mlp_onnx

API = "/api/v1"
REPUBLISH_SHARE = 0.2  # of publishes: the same bytes again, answered 200 "already published"
WORKER_DIED = "died"  # uvicorn's supervisor: "Child process [PID] died" when it killed a silent worker


@contextmanager
def cpu_stress(processes: int | None = None) -> Iterator[list[subprocess.Popen]]:
    """Busy loops, one per core unless told, for the length of the block."""
    count = (os.cpu_count() or 2) if processes is None else processes
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
             for _ in range(count)]
    try:
        yield loops
    finally:
        for loop in loops:
            loop.kill()
            loop.wait()


@dataclass
class Served:
    url: str
    admin_token: str
    process: subprocess.Popen
    log: Path

    def deaths(self) -> int:
        """How many workers the supervisor found silent and killed (each with the requests it held)."""
        return sum(WORKER_DIED in line for line in self.log.read_text(errors="replace").splitlines())


@contextmanager
def serve_workers(root: Path, database_url: str, workers: int, port: int) -> Iterator[Served]:
    """`agentpkg serve --workers N` on PostgreSQL in a subprocess, up and answering; stopped after."""
    root.mkdir(parents=True, exist_ok=True)
    log = root / "serve.log"
    env = {**os.environ, "AGENTPKG_HOME": str(root / "server_home"), WORKER_HEADER_VARIABLE: "1"}
    env.pop("AGENTPKG_REGISTRY", None)
    with open(log, "wb") as out:
        process = subprocess.Popen(
            [str(Path(sys.executable).with_name("agentpkg")), "serve", "--data", str(root / "data"), "--port",
             str(port), "--database", database_url, "--workers", str(workers)],
            env=env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        while True:  # until it answers, or exits: pytest's (or the bench's caller's) timeout bounds a hang
            if process.poll() is not None:
                raise RuntimeError(f"agentpkg serve exited ({process.returncode}):\n{log.read_text()[-3000:]}")
            try:
                if httpx.get(url + API + "/health", timeout=5).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        yield Served(url, (root / "data" / "admin-token").read_text().strip(), process, log)
    finally:
        process.terminate()
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def agent_archive(name: str, version: str, policy: bytes) -> bytes:
    """A small valid `.agent` archive (the factory's test agent) named `name` at `version`."""
    manifest = manifest_dict(name=name, version=version)
    return pack_files({"agent.toml": tomli_w.dumps(manifest).encode(), "policy.onnx": policy,
                       "README.md": f"# {name}\n\nA load-test agent.\n".encode()})


@dataclass
class Tally:
    """What the clients met."""

    seconds: float = 0.0
    published: int = 0  # new versions (201)
    republished: int = 0  # the same bytes again (200 "already published")
    installs: int = 0  # cold installs, each checked byte for byte
    retried: Counter = field(default_factory=Counter)  # by client.retry.kind: busy, unavailable, dropped
    gave_up_busy: int = 0  # 503 registry_busy that outlasted the client's tries
    unexpected_5xx: int = 0  # any other 5xx that reached a client
    lost: int = 0  # connections lost that reached a client (not retried, or out of tries)
    errors: list[str] = field(default_factory=list)  # every error that reached a client
    mismatches: list[str] = field(default_factory=list)  # an install whose bytes differ from the publish
    notices: list[str] = field(default_factory=list)  # the clients' retry lines
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def requests(self) -> int:
        return self.published + self.republished + self.installs

    @property
    def dropped(self) -> int:
        """Requests whose connection was lost, whether the client's retry then got an answer or not."""
        return self.retried["dropped"] + self.lost

    @property
    def per_second(self) -> float:
        return self.requests / self.seconds if self.seconds else 0.0

    def add(self, other: "Tally") -> None:
        for name in ("seconds", "published", "republished", "installs", "gave_up_busy", "unexpected_5xx", "lost"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.retried.update(other.retried)
        self.errors += other.errors
        self.mismatches += other.mismatches
        self.notices += other.notices

    def summary(self) -> str:
        return (f"{self.requests} requests in {self.seconds:.0f} s ({self.per_second:.1f}/s: {self.published} "
                f"publishes, {self.republished} republishes, {self.installs} installs), {self.dropped} dropped, "
                f"{self.unexpected_5xx} unexpected 5xx, {self.retried['busy']} 503s retried, "
                f"{self.gave_up_busy} 503s given up, {len(self.errors)} errors, {len(self.mismatches)} mismatches")


class _Published:
    """(name, version, sha256) of every version published so far, shared by the clients."""

    def __init__(self):
        self.lock = threading.Lock()
        self.items: list[tuple[str, str, str]] = []

    def add(self, item: tuple[str, str, str]) -> None:
        with self.lock:
            self.items.append(item)

    def pick(self, rng: random.Random) -> tuple[str, str, str] | None:
        with self.lock:
            return rng.choice(self.items) if self.items else None


def run_load(url: str, token: str, clients: int, seconds: float, workdir: Path, *, publish_share: float = 0.5,
             retry: RetryPolicy = RetryPolicy(), seed: int = 0, prefix: str = "load") -> Tally:
    """`clients` threads publishing and installing against `url` for `seconds`; their tally."""
    policy = mlp_onnx(5, 2)
    published = _Published()
    tally = Tally()
    stop_at = time.monotonic() + seconds
    start = time.monotonic()

    def client(index: int) -> None:
        rng = random.Random(seed * 100_003 + index)
        mine = Tally()
        name = f"{prefix}_c{index}"
        backend = RemoteBackend(url, token, retry=retry, notice=mine.notices.append)
        installer = open_registry(Settings(home=workdir / f"c{index}" / "0", registry=url, token=token,
                                           retry_attempts=retry.attempts, retry_total_s=retry.total_s),
                                  notify=mine.notices.append)
        last: tuple[str, bytes] | None = None
        count = 0
        try:
            while time.monotonic() < stop_at:
                count += 1
                wanted = published.pick(rng)
                try:
                    if wanted is None or rng.random() < publish_share:
                        if last is not None and rng.random() < REPUBLISH_SHARE:
                            answer = backend.publish(last[1])
                            if answer.created is not False or answer.sha256 != last[0]:
                                mine.mismatches.append(f"republish of {name}: {answer}")
                            mine.republished += 1
                        else:
                            version = f"1.0.{count}"
                            data = agent_archive(name, version, policy)
                            sha256 = hashlib.sha256(data).hexdigest()
                            answer = backend.publish(data)
                            if answer.created is not True or answer.sha256 != sha256:
                                mine.mismatches.append(f"publish of {name} {version}: {answer}")
                            published.add((name, version, sha256))
                            last = (sha256, data)
                            mine.published += 1
                    else:
                        _install(installer, workdir / f"c{index}" / str(count), wanted, mine)
                except Exception as error:  # counted, never lost: the tally is what a test asserts on
                    _count_error(mine, error)
        finally:
            mine.retried.update(backend.retried)
            mine.retried.update(installer.backend.retried)
            backend.close()
            installer.close()
            with tally.lock:
                tally.add(mine)

    threads = [threading.Thread(target=client, args=(i,), daemon=True) for i in range(clients)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    tally.seconds = time.monotonic() - start
    return tally


def _install(installer, home: Path, wanted: tuple[str, str, str], mine: Tally) -> None:
    name, version, sha256 = wanted
    installer.settings = installer.settings.replaced(home=home)  # cold: no store, no cache
    try:
        got = installer.install(f"{name}@{version}")
        cached = installer.settings.cache_dir / got.sha256
        if got.sha256 != sha256 or hashlib.sha256(cached.read_bytes()).hexdigest() != sha256:
            mine.mismatches.append(f"install of {name} {version}: {got.sha256} (cache {cached})")
        mine.installs += 1
    finally:
        shutil.rmtree(home, ignore_errors=True)


def _count_error(mine: Tally, error: Exception) -> None:
    mine.errors.append(f"{type(error).__name__}: {str(error)[:300]}")
    if isinstance(error, RegistryBusy):
        mine.gave_up_busy += 1
    elif str(error).startswith("cannot reach the registry"):  # client.remote's words for a lost connection
        mine.lost += 1
    elif not isinstance(error, AgentpkgError) or error.status >= 500:
        mine.unexpected_5xx += 1
