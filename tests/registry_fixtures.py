"""Fixtures for the registry tests: one registry per test, embedded or behind a real uvicorn server.

`registry_env` is parametrized over "embedded" and "http" and over the database, SQLite or a real
PostgreSQL (`tests/postgres.py`: one throwaway cluster per session, a fresh database per test;
skipped, saying why, where the server's binaries are not installed), so a test written once runs
all four ways (ids `embedded-sqlite`, `http-sqlite`, `embedded-postgres`, `http-postgres`). It
points AGENTPKG_REGISTRY at the registry (and, for http, AGENTPKG_TOKEN at an admin token) and
offers helpers to build agents and run the real CLI. A PostgreSQL registry is an ordinary registry
folder whose `registry.toml` names the database, so the embedded client and the server share it.
"""
from __future__ import annotations

import http.server
import socket
import threading
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
from typer.testing import CliRunner

from agentpkg.client.cli import app as cli_app
from agentpkg.client.registry import Registry, open_registry
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.serve import ThreadedServer
from agentpkg.registry_server.service import RegistryService
from tests import postgres
from tests.factory import manifest_dict, write_agent

cli_app._register()
RUNNER = CliRunner()


@dataclass
class RegistryEnv:
    mode: str  # "embedded" or "http"
    data_dir: Path
    tmp: Path
    service: RegistryService  # the server's own service (for admin set-up and checking state)
    monkeypatch: pytest.MonkeyPatch
    url: str | None = None
    admin_token: str | None = None
    backend: str = "sqlite"  # or "postgres"
    database_url: str | None = None  # the PostgreSQL database (SQLite: DATA/registry.db)
    _count: list = field(default_factory=lambda: [0])

    @property
    def location(self) -> str:
        return self.url or str(self.data_dir)

    def agent(self, name: str = "reach_test", version: str = "1.0.0", *, onnx: bytes | None = None,
              readme: str | None = None, **overrides) -> Path:
        """A fresh agent folder; `readme` changes the bytes without changing the interface."""
        self._count[0] += 1
        folder = self.tmp / "agents" / f"{name}-{version}-{self._count[0]}"
        extra = {"README.md": readme.encode()} if readme is not None else None
        return write_agent(folder, manifest_dict(name=name, version=version, **overrides), onnx, extra)

    def open(self) -> Registry:
        return open_registry()

    def use_token(self, token: str | None) -> None:
        if token is None:
            self.monkeypatch.delenv("AGENTPKG_TOKEN", raising=False)
        else:
            self.monkeypatch.setenv("AGENTPKG_TOKEN", token)

    def token(self, *scopes: str) -> str:
        return self.service.create_token(list(scopes), "test").token

    def cli(self, *args: str):
        return RUNNER.invoke(cli_app.app, [str(a) for a in args])


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


BACKENDS = ["embedded-sqlite", "http-sqlite", "embedded-postgres", "http-postgres"]


@pytest.fixture(scope="session")
def postgres_cluster():
    """The session's PostgreSQL server, started on first use (only postgres params ask for it)."""
    bin_dir = postgres.find_bin_dir()
    if bin_dir is None:
        pytest.skip(postgres.SKIP_REASON)
    cluster = postgres.Cluster(bin_dir).start()
    yield cluster
    cluster.stop()


def _backend_config(request, config: dict) -> dict:
    """`config` plus the database of the param's backend (a fresh PostgreSQL database, dropped after the test)."""
    if not request.param.endswith("-postgres"):
        return config
    cluster = request.getfixturevalue("postgres_cluster")
    url = cluster.new_database()
    request.addfinalizer(lambda: cluster.drop_database(url))  # after the env's own teardown
    return {**config, "database_url": url}


def _make_env(mode: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, **config) -> tuple[RegistryEnv, object]:
    mode, _, backend = mode.partition("-")
    data = tmp_path / "registry_data"
    if config:  # written to the folder's registry.toml, so the embedded client obeys it too
        data.mkdir(parents=True)
        (data / "registry.toml").write_text("".join(f"{k} = {v!r}\n" for k, v in config.items()))
    service = RegistryService(RegistryConfig.for_folder(data))
    env = RegistryEnv(mode=mode, data_dir=data, tmp=tmp_path, service=service, monkeypatch=monkeypatch,
                      backend=backend or "sqlite", database_url=config.get("database_url"))
    server = None
    if mode == "http":
        server = ThreadedServer(service).__enter__()
        env.url = server.url
        env.admin_token = env.token("admin")
        monkeypatch.setenv("AGENTPKG_REGISTRY", env.url)
        monkeypatch.setenv("AGENTPKG_TOKEN", env.admin_token)
    else:
        monkeypatch.setenv("AGENTPKG_REGISTRY", str(data))
    return env, server


@pytest.fixture(params=BACKENDS)
def registry_env(request, tmp_path, monkeypatch):
    env, server = _make_env(request.param, tmp_path, monkeypatch, **_backend_config(request, {}))
    yield env
    if server:
        server.__exit__(None, None, None)
    env.service.close()


@pytest.fixture
def http_env(tmp_path, monkeypatch):
    # SQLite only: its users (tests/test_hostile_server.py) test the HTTP layer, and some damage the
    # SQLite file itself; the database-backed rules run on both through `registry_env`
    env, server = _make_env("http", tmp_path, monkeypatch)
    env.server = server
    yield env
    server.__exit__(None, None, None)
    env.service.close()


@pytest.fixture(params=BACKENDS)
def small_limit_env(request, tmp_path, monkeypatch):
    """A registry that accepts uploads of at most 4 KiB."""
    env, server = _make_env(request.param, tmp_path, monkeypatch,
                            **_backend_config(request, {"max_upload_bytes": 4096}))
    yield env
    if server:
        server.__exit__(None, None, None)
    env.service.close()


class TruncatingProxy:
    """A plain HTTP proxy to the real server that cuts archive downloads short `cut_times` times.

    It sends the server's full Content-Length and then only half the body, like a connection that
    dropped mid-download.
    """

    def __init__(self, upstream: str, cut_times: int):
        self.upstream = upstream
        self.remaining = cut_times
        proxy = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def log_message(self, *_args):
                pass

            def do_GET(self):
                upstream = httpx.get(proxy.upstream + self.path, headers={"Authorization": self.headers.get(
                    "Authorization", "")})
                body = upstream.content
                # an archive download, or install's one-request answer (`/resolve?...&archive=true`)
                cut = (self.path.endswith("/archive") or "archive=true" in self.path) and proxy.remaining > 0
                if cut:
                    proxy.remaining -= 1
                self.send_response(upstream.status_code)
                for key in ("content-type", "etag", "x-agentpkg-resolved", "x-agentpkg-max-package-bytes"):
                    if key in upstream.headers:
                        self.send_header(key, upstream.headers[key])
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Connection", "close")
                self.end_headers()
                self.wfile.write(body[: len(body) // 2] if cut else body)
                self.close_connection = True

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}"

    def __enter__(self) -> "TruncatingProxy":
        self.thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
