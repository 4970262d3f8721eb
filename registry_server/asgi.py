"""The app each worker process of `agentpkg serve --workers N` runs, built from the environment.

uvicorn starts several workers only from an import string (`registry_server.asgi:create`, a
factory), so `registry_server.serve` hands each worker the registry's config the one way a spawned
process inherits it: `AGENTPKG_SERVE_CONFIG`, the `RegistryConfig` as JSON (it may hold the
database URL's password; a process's environment is readable by its own user and root only).
A worker opens its own engine and pool on the shared PostgreSQL and the shared blob folder; it
keeps nothing between requests that another worker could change (tokens, yanks and versions are
read from the database on every request), so the rules hold across workers. Start-up chores
(gc, the first admin token, the registry key) and the certification worker run once, in the
parent, never here.

`AGENTPKG_SERVE_WORKER_HEADER=1` (tests only) adds `X-Agentpkg-Worker: PID` to every answer, so a
test can tell which worker answered.
"""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from fastapi import FastAPI

from agentpkg.manifests.errors import ConfigError
from agentpkg.registry_server.api import create_app
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService

CONFIG_VARIABLE = "AGENTPKG_SERVE_CONFIG"
WORKER_HEADER_VARIABLE = "AGENTPKG_SERVE_WORKER_HEADER"
_PATHS = ("data_dir", "blob_dir")


def config_to_env(config: RegistryConfig) -> str:
    values = dataclasses.asdict(config)
    return json.dumps({k: str(v) if k in _PATHS and v is not None else v for k, v in values.items()})


def config_from_env(text: str | None) -> RegistryConfig:
    if not text:
        raise ConfigError(f"{CONFIG_VARIABLE} is not set: this app is started by `agentpkg serve --workers N`",
                          hint="Run `agentpkg serve --workers N --database postgresql://...` rather than uvicorn directly.")
    values = json.loads(text)
    return RegistryConfig(**{k: Path(v) if k in _PATHS and v is not None else v for k, v in values.items()})


def create() -> FastAPI:
    """The worker's app (uvicorn's `factory=True`), over its own `RegistryService`."""
    app = create_app(RegistryService(config_from_env(os.environ.get(CONFIG_VARIABLE))))
    if os.environ.get(WORKER_HEADER_VARIABLE) == "1":
        app.add_middleware(WorkerHeader)
    return app


class WorkerHeader:
    """ASGI middleware: `X-Agentpkg-Worker: <pid>` on every answer (tests tell the workers apart by it)."""

    def __init__(self, app):
        self.app = app
        self.pid = str(os.getpid()).encode()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_pid(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), (b"x-agentpkg-worker", self.pid)]}
            await send(message)

        await self.app(scope, receive, send_with_pid)
