"""Running the registry under uvicorn: `agentpkg serve` calls `serve`, tests call `start_in_thread`.

On start the service collects garbage left by killed publishes and, on a fresh data folder,
creates the first admin token (written 0600 to `DATA/admin-token`) and the registry's signing key
(`DATA/registry-key`, 0600); a background thread drains the certification queue (`certify`).

`workers > 1` (PostgreSQL only): uvicorn's supervisor forks N worker processes over one listening
socket, each running `registry_server.asgi:create` with the config passed in its environment. It
pings each worker (a thread there answers) and kills one that does not answer within
`worker_healthcheck_s`; a worker verifies uploads in helper processes (`verification`), so its
GIL stays free for that answer however long verifications take. The
start-up chores above and the certification thread run once, in the supervising parent, which
serves no requests itself: one process claims jobs (the conditional UPDATE in `certify._claim`
would keep two from running one job, but one evaluator at a time is the worker's CPU budget).
"""
from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import uvicorn
from uvicorn.supervisors import Multiprocess

from agentpkg.manifests.errors import ConfigError
from agentpkg.registry_server import asgi
from agentpkg.registry_server.api import create_app
from agentpkg.registry_server.certify import CertifyWorker, registry_key
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService


@dataclass
class Started:
    service: RegistryService
    admin_token_file: Path | None
    collected: list[str]


def prepare(config: RegistryConfig) -> Started:
    service = RegistryService(config)
    collected = service.gc().removed
    registry_key(service)  # generated on the first start, so clients can pin it before any certificate
    return Started(service=service, admin_token_file=service.bootstrap_admin(), collected=collected)


# An idle kept-alive connection is closed after this. Clients reuse theirs for 5 s (httpx's
# keepalive_expiry); with the server's own 5 s (uvicorn's default) a request sent on a connection
# just as the server closed it was lost ("Server disconnected without sending a response").
KEEP_ALIVE_S = 30


def uvicorn_config(service: RegistryService, host: str, port: int, **options) -> uvicorn.Config:
    return uvicorn.Config(create_app(service), host=host, port=port, log_level=options.pop("log_level", "warning"),
                          lifespan="off", timeout_graceful_shutdown=2, timeout_keep_alive=KEEP_ALIVE_S, **options)


MAX_WORKERS = 64


def check_workers(config: RegistryConfig, workers: int) -> None:
    if not 1 <= workers <= MAX_WORKERS:
        raise ConfigError(f"--workers {workers}: give 1 to {MAX_WORKERS} worker processes")
    if workers > 1 and not config.url.startswith("postgresql"):
        raise ConfigError(
            f"--workers {workers} needs PostgreSQL: this registry's database is SQLite ({config.url}), which takes "
            "one writer at a time under a file lock, so several worker processes would queue on it (and cannot "
            "share it across machines)",
            hint="Use --database postgresql://USER:PASSWORD@HOST/DB (docs/deploy.md), or serve SQLite with one worker.")


def serve(config: RegistryConfig, host: str, port: int, announce: Callable[[Started], None], workers_log: str = "info",
          workers: int = 1) -> None:
    check_workers(config, workers)
    started = prepare(config)
    announce(started)
    worker = CertifyWorker(started.service, log=_log_certify)  # drains the certification queue
    if workers == 1:
        server_config = uvicorn_config(started.service, host, port, log_level=workers_log)
        server_config.app.state.certify_worker = worker
    else:
        os.environ[asgi.CONFIG_VARIABLE] = asgi.config_to_env(config)  # inherited by the spawned workers
        # the supervisor kills a worker that does not answer its health ping within this (with every
        # request the worker holds): uvicorn's 5 s is too short for a busy machine (docs/deploy.md)
        server_config = uvicorn.Config("agentpkg.registry_server.asgi:create", factory=True, host=host, port=port,
                                       workers=workers, log_level=workers_log, lifespan="off",
                                       timeout_graceful_shutdown=2, timeout_keep_alive=KEEP_ALIVE_S,
                                       timeout_worker_healthcheck=config.worker_healthcheck_s)
    worker.start()  # here, once: with several workers the parent only supervises them
    try:
        if workers == 1:
            uvicorn.Server(server_config).run()
        else:
            Multiprocess(server_config, sockets=[server_config.bind_socket()]).run()
    finally:
        worker.stop()
        started.service.close()


def _log_certify(text: str) -> None:
    logging.getLogger("agentpkg.certify").warning(text)


class ThreadedServer:
    """The real app on a real loopback port, in a background thread (for tests and benchmarks)."""

    def __init__(self, service: RegistryService, host: str = "127.0.0.1", port: int = 0, certify: bool = False):
        config = uvicorn_config(service, host, port)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        # `certify`: a certification worker beside it, as `agentpkg serve` runs one
        self.worker = CertifyWorker(service, poll_s=0.2) if certify else None
        config.app.state.certify_worker = self.worker

    def __enter__(self) -> "ThreadedServer":
        self.thread.start()
        if self.worker is not None:
            self.worker.start()
        deadline = time.monotonic() + 10
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the registry server did not start")
            time.sleep(0.01)
        return self

    @property
    def url(self) -> str:
        host, port = self.server.servers[0].sockets[0].getsockname()[:2]
        return f"http://{host}:{port}"

    def __exit__(self, *_exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)
        if self.worker is not None:
            self.worker.stop()
