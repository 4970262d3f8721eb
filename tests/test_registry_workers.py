"""Several workers over one PostgreSQL: a real `agentpkg serve --workers 4` subprocess.

The registry's rules must hold across processes, not only across threads: the one-winner rule for
a version published concurrently (the `(name, version)` unique constraint), installs under load,
and a token revoked or a version yanked through one worker is refused or hidden by every other at
once (each request reads the database; nothing is cached in a worker). The server runs with
`AGENTPKG_SERVE_WORKER_HEADER=1`, so each answer names the worker process (`X-Agentpkg-Worker`)
and the tests can prove that several distinct workers answered. Skipped without PostgreSQL's
binaries (`tests/postgres.py`); `--workers` with SQLite is refused everywhere.

Last, the backup and restore of docs/deploy.md, run as its commands: `pg_dump` and a tar of the
registry folder, a lost database and folder, `pg_restore` and untar into a new server, which
installs the same bytes and knows the old tokens (`AGENTPKG_SHOW_TRANSCRIPT=1 pytest -s -k backed_up`
prints the transcript the doc shows).
"""
from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from agentpkg.client import store
from agentpkg.client.package import load_package
from agentpkg.client.registry import open_registry
from agentpkg.client.retry import RetryPolicy
from agentpkg.client.settings import Settings
from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.service import RegistryService
from tests.factory import manifest_dict, write_agent
from tests.load import serve_workers
from tests.registry_fixtures import RUNNER, cli_app, free_port

WORKERS = 4
API = "/api/v1"
# many tries if need be: a busy machine takes more of them, which is not what these tests check
PATIENT = RetryPolicy(attempts=100, total_s=240.0)


class Workers:
    def __init__(self, url: str, admin: str, process: subprocess.Popen, log: Path):
        self.url, self.admin, self.process, self.log = url, admin, process, log

    def call(self, method: str, path: str, token: str | None = None, **kwargs) -> httpx.Response:
        """One request; a 503 (a worker with its limit of publishes in progress) is asked again, as
        the client does (`client.retry`): how many tries that takes depends on the machine's load,
        what is asserted does not."""
        # a new connection per request: a kept-alive one would stay with the worker that accepted it
        headers = {"Connection": "close", **({"Authorization": f"Bearer {token}"} if token else {})}
        started = time.monotonic()
        for attempt in itertools.count(1):
            answer = httpx.request(method, self.url + API + path, headers=headers, timeout=60, **kwargs)
            retry_after = answer.headers.get("retry-after", "")
            wait = PATIENT.wait(attempt, time.monotonic() - started, float(retry_after) if retry_after.isdigit()
                                else None) if answer.status_code == 503 else None
            if wait is None:
                return answer
            time.sleep(wait)
        raise AssertionError("unreachable")

    def answers_from_workers(self, method: str, path: str, token: str | None = None, want: int = WORKERS,
                             tries: int = 400) -> dict[str, list[int]]:
        """The statuses per worker pid of repeated requests, until `want` distinct workers answered."""
        seen: dict[str, list[int]] = {}
        for _ in range(tries):
            answer = self.call(method, path, token)
            seen.setdefault(answer.headers["x-agentpkg-worker"], []).append(answer.status_code)
            if len(seen) >= want:
                break
        return seen


@pytest.fixture(scope="module")
def workers(postgres_cluster, tmp_path_factory):
    root = tmp_path_factory.mktemp("workers")
    database = postgres_cluster.new_database(template=None)  # empty: the parent migrates it on start
    url = database.replace("postgresql+psycopg://", "postgresql://")
    with serve_workers(root, url, WORKERS, free_port()) as served:
        yield Workers(served.url, served.admin_token, served.process, served.log)
    postgres_cluster.drop_database(database)


def _archive(tmp_path: Path, name: str, version: str = "1.0.0", readme: str | None = None) -> bytes:
    extra = {"README.md": readme.encode()} if readme is not None else None
    folder = write_agent(tmp_path / f"{name}-{readme or 'plain'}", manifest_dict(name=name, version=version), None, extra)
    return pack_files(load_package(folder).files)


def _publish_all(workers: Workers, archives: list[bytes]) -> list[httpx.Response]:
    """Every archive POSTed at once, one client (thread, connection) each, released by one barrier."""
    barrier = threading.Barrier(len(archives))

    def publish(data: bytes) -> httpx.Response:
        barrier.wait()
        return workers.call("POST", "/agents", workers.admin, content=data)

    with ThreadPoolExecutor(len(archives)) as pool:
        return list(pool.map(publish, archives))


def test_the_same_version_published_by_16_clients_through_4_workers_is_created_once(workers, tmp_path):
    # Which worker accepts a connection is the kernel's choice: on a busy machine one worker can take all
    # 16. Each round races a fresh name; every round must create it once, and rounds go on until one
    # has run across processes (at most 8).
    workers_seen: set[str] = set()
    for round_ in range(8):
        name = f"race_same_{round_}"
        answers = _publish_all(workers, [_archive(tmp_path, name)] * 16)
        statuses = sorted(a.status_code for a in answers)
        assert statuses == [200] * 15 + [201], [a.text for a in answers if a.status_code not in (200, 201)]
        assert len({a.json()["sha256"] for a in answers}) == 1
        assert [v["version"] for v in workers.call("GET", f"/agents/{name}").json()["versions"]] == ["1.0.0"]
        workers_seen = {a.headers["x-agentpkg-worker"] for a in answers}
        if len(workers_seen) >= 2:
            break
    assert len(workers_seen) >= 2, "eight rounds of 16 publishes were all answered by one worker process"
    # the verifications ran in helper processes: no worker went silent and was killed by the supervisor
    assert "died" not in workers.log.read_text()


def test_different_bytes_for_one_version_from_16_clients_have_one_winner_and_15_conflicts(workers, tmp_path):
    answers = _publish_all(workers, [_archive(tmp_path, "race_other", readme=f"copy {i}") for i in range(16)])
    statuses = sorted(a.status_code for a in answers)
    assert statuses == [201] + [409] * 15, [a.text for a in answers]
    winner = next(a.json() for a in answers if a.status_code == 201)
    conflicts = [a.json()["error"] for a in answers if a.status_code == 409]
    assert all(e["code"] == "conflict" and "already published with other content" in e["message"] for e in conflicts)
    stored = workers.call("GET", "/agents/race_other/versions/1.0.0").json()
    assert stored["sha256"] == winner["sha256"]


def test_32_clients_install_at_once_through_4_workers_without_an_error(workers, tmp_path):
    published = workers.call("POST", "/agents", workers.admin, content=_archive(tmp_path, "many_installs"))
    assert published.status_code == 201, published.text
    sha256 = published.json()["sha256"]

    def install(index: int):
        settings = Settings(home=tmp_path / f"client{index}", registry=workers.url)
        with open_registry(settings) as registry:
            return registry.install("many_installs@^1.0")

    with ThreadPoolExecutor(32) as pool:
        installed = list(pool.map(install, range(32)))  # any error raises here
    assert len(installed) == 32
    assert {(i.name, i.version, i.sha256) for i in installed} == {("many_installs", "1.0.0", sha256)}


def test_a_token_revoked_through_one_worker_is_refused_by_every_other_at_once(workers):
    made = workers.call("POST", "/tokens", workers.admin, json={"scopes": ["publish:revoked_*"], "description": "t"})
    assert made.status_code == 201, made.text
    token, token_id = made.json()["token"], made.json()["id"]
    before = workers.answers_from_workers("GET", "/whoami", token)
    assert len(before) >= 2 and all(s == [200] * len(s) for s in before.values()), before
    revoked = workers.call("DELETE", f"/tokens/{token_id}", workers.admin)
    assert revoked.status_code == 200 and revoked.json()["revoked"] is True
    after = workers.answers_from_workers("GET", "/whoami", token, want=len(before))
    assert set(before) <= set(after), (before, after)  # every worker that accepted it was asked again
    assert all(s == [401] * len(s) for s in after.values()), after
    refusal = workers.call("GET", "/whoami", token).json()["error"]
    assert refusal["message"] == "the token is revoked"


def test_a_version_yanked_through_one_worker_is_not_resolved_by_any_other(workers, tmp_path):
    assert workers.call("POST", "/agents", workers.admin, content=_archive(tmp_path, "yank_across")).status_code == 201
    yanked = workers.call("POST", "/agents/yank_across/versions/1.0.0/yank", workers.admin, json={"reason": "broken"})
    assert yanked.status_code == 200 and yanked.json()["yanked"] is True
    seen = workers.answers_from_workers("GET", "/resolve?requirement=yank_across@^1.0")
    assert len(seen) >= 2 and all(s == [404] * len(s) for s in seen.values()), seen
    message = workers.call("GET", "/resolve?requirement=yank_across@^1.0").json()["error"]["message"]
    assert "matching but yanked: 1.0.0" in message


def test_serve_refuses_several_workers_on_sqlite_and_says_why(tmp_path):
    result = RUNNER.invoke(cli_app.app, ["serve", "--data", str(tmp_path / "data"), "--workers", "2"])
    assert isinstance(result.exception, ConfigError)
    message = str(result.exception)
    assert message.startswith("--workers 2 needs PostgreSQL: this registry's database is SQLite")
    assert "one writer at a time" in message and "Use --database postgresql://" in message
    assert not (tmp_path / "data").exists()  # refused before anything was made


# Backup and restore (docs/deploy.md shows this test's transcript) ------------------------------------
def _shell(transcript: list[str], command: str, env: dict) -> str:
    """Runs `command` in bash as an operator would, recording `$ command` and its output."""
    done = subprocess.run(["bash", "-euo", "pipefail", "-c", command], env=env, capture_output=True, text=True,
                          timeout=120)
    transcript.append(f"$ {command}\n{done.stdout}{done.stderr}".rstrip())
    assert done.returncode == 0, "\n".join(transcript)
    return done.stdout


def test_a_registry_backed_up_with_pg_dump_and_its_folder_restores_and_installs_the_same_bytes(
        postgres_cluster, tmp_path, capsys):
    database = postgres_cluster.new_database(template=None)
    restored = postgres_cluster.new_database(template=None)  # the new server's empty database
    data, backup, new_data = tmp_path / "registry", tmp_path / "backup", tmp_path / "restored"
    service = RegistryService(RegistryConfig.for_folder(data, database_url=database))
    published = service.publish(_archive(tmp_path, "restore_me"))
    admin = service.create_token(["admin"], "team admin").token
    service.close()
    port = free_port()
    bins = str(postgres_cluster.bin_dir)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{bins}:{os.environ['PATH']}", "DATA": str(data),
           "BACKUP": str(backup), "NEW_DATA": str(new_data), "DATABASE": _libpq(database), "RESTORED": _libpq(restored),
           "AGENTPKG_HOME": str(tmp_path / "client_home"), "AGENTPKG_REGISTRY": f"http://127.0.0.1:{port}",
           "AGENTPKG_TOKEN": admin}
    transcript: list[str] = []
    # the database first, then the folder: blobs are written before their rows, so every row in the
    # dump has its blob in the folder copied after it
    _shell(transcript, 'mkdir -p "$BACKUP" && pg_dump --format=custom --file="$BACKUP/registry.dump" "$DATABASE"', env)
    _shell(transcript, 'tar -C "$DATA" -czf "$BACKUP/registry-folder.tar.gz" . && ls "$BACKUP"', env)
    postgres_cluster.drop_database(database)  # the disaster
    shutil.rmtree(data)
    _shell(transcript, 'pg_restore --no-owner --exit-on-error --dbname="$RESTORED" "$BACKUP/registry.dump"', env)
    _shell(transcript, 'mkdir -m 700 "$NEW_DATA" && tar -C "$NEW_DATA" -xzf "$BACKUP/registry-folder.tar.gz"', env)
    with open(tmp_path / "serve.log", "wb") as log:
        server = subprocess.Popen(["agentpkg", "serve", "--data", str(new_data), "--database", restored, "--workers",
                                   "2", "--port", str(port)], env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        _wait_healthy(f"http://127.0.0.1:{port}", server, tmp_path / "serve.log")
        transcript.append("$ agentpkg serve --data \"$NEW_DATA\" --database \"$RESTORED\" --workers 2 &\n" +
                          (tmp_path / "serve.log").read_text().split("INFO:")[0].strip())
        out = _shell(transcript, "agentpkg install restore_me@1.0.0", env)
        _shell(transcript, "agentpkg token list", env)  # the old tokens are there too
    finally:
        server.terminate()
        server.wait(timeout=30)
        postgres_cluster.drop_database(restored)
    assert "restore_me" in out
    installed = store.installed("restore_me", "1.0.0", Settings(home=tmp_path / "client_home"))
    assert installed is not None and installed.sha256 == published.sha256  # the same bytes as before the loss
    with capsys.disabled():  # `pytest -s -k backed_up` prints what docs/deploy.md shows
        if os.environ.get("AGENTPKG_SHOW_TRANSCRIPT") == "1":
            print("\n" + "\n".join(transcript).replace(str(tmp_path), "/srv"))


def _libpq(url: str) -> str:
    return url.replace("postgresql+psycopg://", "postgresql://")


def _wait_healthy(url: str, server: subprocess.Popen, log: Path) -> None:
    """Until the server answers, or exits: four interpreters starting on busy cores take what they
    take, and a hang is pytest's timeout."""
    while True:
        try:
            if httpx.get(url + API + "/health", timeout=5).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if server.poll() is not None:
            pytest.fail(f"agentpkg serve exited before it answered:\n{log.read_text()[-3000:]}")
        time.sleep(0.2)
