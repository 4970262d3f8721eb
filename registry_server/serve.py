"""Running the registry under uvicorn: `agentpkg serve` calls `serve`, tests call `start_in_thread`.

On start the service collects garbage left by killed publishes and, on a fresh data folder,
creates the first admin token (written 0600 to `DATA/admin-token`).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import uvicorn

from registry_server.api import create_app
from registry_server.config import RegistryConfig
from registry_server.service import RegistryService


@dataclass
class Started:
    service: RegistryService
    admin_token_file: Path | None
    collected: list[str]


def prepare(config: RegistryConfig) -> Started:
    service = RegistryService(config)
    collected = service.gc()["removed"]
    return Started(service=service, admin_token_file=service.bootstrap_admin(), collected=collected)


def uvicorn_config(service: RegistryService, host: str, port: int, **options) -> uvicorn.Config:
    return uvicorn.Config(create_app(service), host=host, port=port, log_level=options.pop("log_level", "warning"),
                          lifespan="off", timeout_graceful_shutdown=2, **options)


def serve(config: RegistryConfig, host: str, port: int, announce: Callable[[Started], None], workers_log: str = "info") -> None:
    started = prepare(config)
    announce(started)
    uvicorn.Server(uvicorn_config(started.service, host, port, log_level=workers_log)).run()


class ThreadedServer:
    """The real app on a real loopback port, in a background thread (for tests and benchmarks)."""

    def __init__(self, service: RegistryService, host: str = "127.0.0.1", port: int = 0):
        self.server = uvicorn.Server(uvicorn_config(service, host, port))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> "ThreadedServer":
        self.thread.start()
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
