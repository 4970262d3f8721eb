"""A registry whose database cannot be reached, or is misconfigured, says so cleanly.

At start (`agentpkg serve`, or an embedded client whose registry folder names a `database_url`):
a refused connection (a real closed port), an unknown host, a malformed URL, a wrong password
(a real PostgreSQL cluster that asks for one) and a database that does not exist each give the
registry-unavailable message (docs/deploy.md) with the URL, its password hidden, and what to
check; exit status 1, no traceback. While the server runs, a database outage gives the web pages
an HTML error page with the same message, and the API its JSON 503.
"""
from __future__ import annotations

import html
import os
import socket
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import RegistryUnavailable
from tests import postgres
from tests.hostile import refused

BIN = Path(sys.executable).parent
SECRET = "s3cret-pw"
UNAVAILABLE = "the registry's database is busy or unreachable"
WHAT_TO_CHECK = "Check that PostgreSQL runs there and accepts connections from this machine"
HOW_TO_WRITE_IT = "Write it postgresql://USER:PASSWORD@HOST[:PORT]/DB"


def closed_port() -> int:
    """A loopback port nothing listens on (bound, then closed: connecting to it is refused)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "agentpkg"), *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "COLUMNS": "400", **(env or {})}, stdin=subprocess.DEVNULL)


def assert_clean_unavailable(result: subprocess.CompletedProcess, shown_url: str, check: str = WHAT_TO_CHECK) -> None:
    text = result.stdout + result.stderr
    assert result.returncode == 1, text
    assert f"error: {UNAVAILABLE}: " in result.stderr, text
    assert shown_url in result.stderr, text
    assert check in result.stderr, text
    assert SECRET not in text, text
    for leak in ("Traceback", "internal error", "This is a bug", "OperationalError", "sqlalche.me"):
        assert leak not in text, text


def serve(tmp_path: Path, url: str) -> subprocess.CompletedProcess:
    return cli("serve", "--data", str(tmp_path / "data"), "--database", url, "--port", "0")


@pytest.fixture(scope="module")
def password_cluster():
    """A real PostgreSQL cluster of its own that asks for a password (scram-sha-256)."""
    bin_dir = postgres.find_bin_dir()
    if bin_dir is None:
        pytest.skip(postgres.SKIP_REASON)
    cluster = postgres.Cluster(bin_dir, password="the-right-one").start()
    yield cluster
    cluster.stop()


# ---- agentpkg serve at start ----------------------------------------------------------------------

def test_serve_with_postgresql_refusing_the_connection_says_the_registry_is_unavailable(tmp_path):
    port = closed_port()
    result = serve(tmp_path, f"postgresql://agentpkg:{SECRET}@127.0.0.1:{port}/registry")
    assert_clean_unavailable(result, f"postgresql://agentpkg:***@127.0.0.1:{port}/registry")
    assert "refused" in result.stderr.lower()


def test_serve_with_an_unknown_database_host_says_the_registry_is_unavailable(tmp_path):
    result = serve(tmp_path, f"postgresql+psycopg://agentpkg:{SECRET}@no-such-host.invalid/registry")
    assert_clean_unavailable(result, "postgresql+psycopg://agentpkg:***@no-such-host.invalid/registry")
    assert "no-such-host.invalid" in result.stderr


@pytest.mark.parametrize("url, shown, reason", [
    (f"postgresql://agentpkg:{SECRET}@127.0.0.1:notaport/registry", "postgresql://agentpkg:***@127.0.0.1:notaport/",
     "the URL does not parse or names no installed driver"),
    (f"postgresql+nodriver://agentpkg:{SECRET}@127.0.0.1/registry", "postgresql+nodriver://agentpkg:***@127.0.0.1/",
     "the URL does not parse or names no installed driver"),
    (f"postgresql://agentpkg:{SECRET}@127.0.0.1:1/registry?connect_timeout=soon", "postgresql://agentpkg:***@127.0.0.1:1/",
     "bad value for connect_timeout: 'soon'"),
    (f"postgresql://agentpkg:{SECRET}@127.0.0.1:99999/registry", "postgresql://agentpkg:***@127.0.0.1:99999/",
     'invalid port number: "99999"'),
])
def test_serve_with_a_malformed_database_url_says_the_registry_is_unavailable(tmp_path, url, shown, reason):
    result = serve(tmp_path, url)
    # what failed before any connection: how to write a URL; what the driver refused: what to check
    assert_clean_unavailable(result, shown, HOW_TO_WRITE_IT if "does not parse" in reason else WHAT_TO_CHECK)
    assert reason in result.stderr


def test_serve_with_the_wrong_database_password_says_the_registry_is_unavailable(tmp_path, password_cluster):
    url = password_cluster.url("postgres", driver="postgresql", password=SECRET)
    result = serve(tmp_path, url)
    assert_clean_unavailable(result, f"postgresql://{postgres.USER}:***@/postgres")
    assert "password authentication failed" in result.stderr


def test_the_right_password_opens_the_same_cluster(tmp_path, password_cluster):
    # the control for the test above: the cluster is reachable, only the password was wrong
    from agentpkg.registry_server.db import open_database

    engine, _ = open_database(password_cluster.new_database(template=None))
    engine.dispose()


def test_serve_with_a_database_that_does_not_exist_says_the_registry_is_unavailable(tmp_path, postgres_cluster):
    url = postgres_cluster.url("no_such_registry", driver="postgresql")
    result = serve(tmp_path, url)
    assert_clean_unavailable(result, f"postgresql://{postgres.USER}@/no_such_registry")
    assert 'database "no_such_registry" does not exist' in result.stderr


# ---- the embedded client of a folder that names a database_url --------------------------------------

def embedded_folder(tmp_path: Path, url: str) -> Path:
    folder = tmp_path / "team_registry"
    folder.mkdir()
    (folder / "registry.toml").write_text(f"database_url = {url!r}\n")
    return folder


def test_an_embedded_client_whose_database_refuses_says_the_registry_is_unavailable(tmp_path):
    port = closed_port()
    folder = embedded_folder(tmp_path, f"postgresql://agentpkg:{SECRET}@127.0.0.1:{port}/registry")
    result = cli("search", env={"AGENTPKG_REGISTRY": str(folder)})
    assert_clean_unavailable(result, f"postgresql://agentpkg:***@127.0.0.1:{port}/registry")


def test_an_embedded_client_with_the_wrong_password_is_refused_in_python_too(tmp_path, password_cluster,
                                                                              monkeypatch):
    folder = embedded_folder(tmp_path, password_cluster.url("postgres", password=SECRET))
    monkeypatch.setenv("AGENTPKG_REGISTRY", str(folder))

    def search():
        with open_registry() as registry:
            registry.search("x")
    error = refused(search, RegistryUnavailable, UNAVAILABLE)
    assert SECRET not in str(error) and f"{postgres.USER}:***@" in str(error)
    assert error.code == "registry_unavailable"


def test_an_embedded_client_with_a_missing_database_cannot_install_and_says_why(tmp_path, postgres_cluster):
    folder = embedded_folder(tmp_path, postgres_cluster.url("no_such_registry"))
    result = cli("install", "reach_test", env={"AGENTPKG_REGISTRY": str(folder)})
    assert_clean_unavailable(result, "/no_such_registry")


# ---- a database outage while serving: HTML pages get HTML ---------------------------------------------

def break_database(env) -> None:
    import sqlite3

    with sqlite3.connect(env.data_dir / "registry.db") as db:  # as a failed migration could leave it
        db.execute("DROP TABLE ports")
        db.execute("DROP TABLE versions")


def test_web_pages_during_a_database_outage_get_an_html_503_with_the_message(http_env):
    break_database(http_env)
    for path in ("/", "/agents/reach_test", "/agents/reach_test/1.0.0"):
        answer = httpx.get(http_env.url + path, headers={"Accept": "text/html,application/xhtml+xml"})
        assert answer.status_code == 503, (path, answer.text)
        assert answer.headers["content-type"].startswith("text/html"), path
        assert answer.headers["retry-after"] == "5"
        assert UNAVAILABLE in html.unescape(answer.text) and "<h1>Registry unavailable</h1>" in answer.text
        assert "no such table" not in answer.text and "Traceback" not in answer.text
        assert "content-security-policy" in answer.headers  # the pages' own headers, as on any page


def test_the_api_during_a_database_outage_keeps_its_json_503(http_env):
    break_database(http_env)
    # even a client that prefers HTML gets JSON from the API
    answer = httpx.get(http_env.url + "/api/v1/health", headers={"Accept": "text/html"})
    assert answer.status_code == 503
    assert answer.headers["content-type"].startswith("application/json")
    assert answer.json()["error"]["code"] == "registry_unavailable"
    assert answer.json()["error"]["message"] == UNAVAILABLE
