"""The served registry under hostile requests: each gets a clean JSON error, and nothing changes.

Every case runs against the real uvicorn server on loopback (`http_env` and friends). Requests the
HTTP client would refuse to send (a lying Content-Length, a stalled body, a hang-up) go over a raw
socket. Each answer's status and error code are checked, and `tests.hostile.snapshot` proves the
registry folder is unchanged outside the rows the case was meant to touch.
"""
from __future__ import annotations

import json
import logging
import os
import socket
import stat
import threading
import time
from urllib.parse import urlsplit

import httpx
import pytest

from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.registry_server.db import VersionRow
from tests.hostile import assert_unchanged, bounded, snapshot
from tests.registry_fixtures import _make_env

API = "/api/v1"


def unchanged_but_shm(name: str) -> bool:
    # SQLite's shared-memory index changes on reads; it holds no data of its own
    return name.endswith("-shm")


def archive(env, name: str = "reach_test", version: str = "1.0.0", **overrides) -> bytes:
    """The `.agent` bytes of a test agent, packed here: the server, not the client, must judge them."""
    folder = env.agent(name, version, **overrides)
    return pack_files({p.name: p.read_bytes() for p in sorted(folder.iterdir())})


def error_of(response: httpx.Response, status: int, code: str) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/json")
    error = response.json()["error"]
    assert error["code"] == code, error
    assert "Traceback" not in response.text
    return error


def bearer(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


def raw(url: str, request: bytes, *, then: bytes = b"", pause: float = 0.0, timeout: float = 30.0) -> tuple[int, dict]:
    """Sends bytes as they are over a socket and reads one answer: (status, JSON body)."""
    parts = urlsplit(url)
    with socket.create_connection((parts.hostname, parts.port), timeout=timeout) as sock:
        sock.sendall(request)
        if pause:
            time.sleep(pause)
        if then:
            sock.sendall(then)
        received = b""
        while b"\r\n\r\n" not in received:
            received += sock.recv(65536)
        head, _, body = received.partition(b"\r\n\r\n")
        headers = dict(line.split(": ", 1) for line in head.decode("latin-1").split("\r\n")[1:])
        length = int(headers.get("content-length", 0))
        while len(body) < length:
            chunk = sock.recv(65536)
            if not chunk:
                break
            body += chunk
    assert headers.get("content-type", "").startswith("application/json"), (head, body)
    return int(head.split()[1]), json.loads(body[:length])


def post_head(path: str, length: int, token: str) -> bytes:
    return (f"POST {API}{path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\n"
            f"Content-Type: application/octet-stream\r\nContent-Length: {length}\r\n\r\n").encode()


class Records(logging.Handler):
    """Everything the server logs (uvicorn's loggers do not propagate to the root)."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record):
        self.records.append(record)


@pytest.fixture
def server_log():
    handler = Records()
    loggers = [logging.getLogger(name) for name in ("uvicorn", "uvicorn.error", "uvicorn.access")]
    levels = [logger.level for logger in loggers]
    # uvicorn.error propagates to uvicorn (so it gets no handler of its own); uvicorn.access does not
    for logger in loggers:
        logger.setLevel(logging.DEBUG)
        if logger.name != "uvicorn.error":
            logger.addHandler(handler)
    yield handler.records
    for logger, level in zip(loggers, levels):
        logger.removeHandler(handler)
        logger.setLevel(level)


@pytest.fixture
def impatient_env(tmp_path, monkeypatch):
    """A served registry that cuts off an upload idle for 1 s and accepts at most 64 KiB."""
    env, server = _make_env("http", tmp_path, monkeypatch, upload_idle_timeout_s=1.0, max_upload_bytes=65536)
    yield env
    server.__exit__(None, None, None)
    env.service.close()


# 1. Scope before verification --------------------------------------------------------------------
def test_a_token_outside_its_scope_is_refused_before_the_upload_is_verified(http_env):
    # a policy that cannot even be loaded: verifying it fails with its own message
    broken = archive(http_env, onnx=b"this is not an ONNX model")
    other, anything = http_env.token("publish:other_*"), http_env.token("publish:*")
    before = snapshot(http_env.data_dir)
    with bounded(seconds=30):
        answer = httpx.post(http_env.url + API + "/agents", content=broken, headers=bearer(other))
    error = error_of(answer, 403, "forbidden")
    assert error["message"].endswith("may not publish 'reach_test' (its scopes: publish:other_*)")
    assert "verification" not in answer.text
    # the same bytes with a token that may publish them do fail verification: the 403 came first
    allowed = httpx.post(http_env.url + API + "/agents", content=broken, headers=bearer(anything))
    assert "failed verification" in error_of(allowed, 422, "verification_failed")["message"]
    assert_unchanged(before, http_env.data_dir, ignore=unchanged_but_shm)


# 2. Every error is JSON ----------------------------------------------------------------------------
def test_an_unexpected_error_is_a_json_500_without_traceback_and_logged_once(http_env, server_log):
    http_env.open().publish(http_env.agent())
    with http_env.service.sessions() as session:  # a damaged row, as a bad restore could leave it
        row = session.query(VersionRow).one()
        row.size = "not a number"
        session.commit()
    del server_log[:]
    answer = httpx.get(http_env.url + API + "/agents/reach_test/versions/1.0.0")
    error = error_of(answer, 500, "internal_error")
    assert error["message"] == "the registry hit an unexpected error; it is logged on the server"
    assert "not a number" not in answer.text and "File " not in answer.text
    errors = [r for r in server_log if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and errors[0].exc_info is not None
    assert "GET /api/v1/agents/reach_test/versions/1.0.0: unexpected error" in errors[0].getMessage()
    assert httpx.get(http_env.url + API + "/health").json()["status"] == "ok"  # and it keeps serving


@pytest.mark.parametrize("token_id", [str(2**63), str(10**30), "0", "-1", "1e3", "x" * 500])
def test_a_token_id_outside_64_bits_is_a_bad_request_not_an_overflow(http_env, token_id):
    before = snapshot(http_env.data_dir)
    answer = httpx.delete(http_env.url + API + f"/tokens/{token_id}", headers=bearer(http_env.admin_token))
    error = error_of(answer, 400, "error")
    assert error["message"] == "the request is not valid"
    assert error["problems"][0].startswith("path.token_id: ") and len(error["problems"][0]) < 300
    assert_unchanged(before, http_env.data_dir, ignore=unchanged_but_shm)


def test_the_largest_token_id_is_looked_up(http_env):
    answer = httpx.delete(http_env.url + API + f"/tokens/{2**63 - 1}", headers=bearer(http_env.admin_token))
    assert error_of(answer, 404, "not_found")["message"] == f"no token with id {2**63 - 1}"


def test_a_deeply_nested_manifest_in_an_upload_is_refused_cleanly(http_env):
    nested = "[" * 5000 + "]" * 5000
    data = pack_files({"agent.toml": f"name = \"reach_test\"\ndeep = {nested}\n".encode(),
                       "policy.onnx": b"x"})
    answer = httpx.post(http_env.url + API + "/agents", content=data, headers=bearer(http_env.admin_token))
    assert answer.status_code == 422 and "nests arrays or tables more than" in answer.text, answer.text


@pytest.mark.parametrize("body, status, code, what", [
    (b"[" * 100_000, 413, "payload_too_large", "over the limit of 65,536 bytes"),
    (b"[" * 60_000 + b"]" * 60_000, 413, "payload_too_large", "over the limit"),
    (b'{"scopes": ' + b"[" * 30_000 + b"]" * 30_000 + b"}", 400, "error", ""),
    (b'{"scopes": ["admin"], "extra": 1}', 400, "error", "body.extra: Extra inputs are not permitted"),
])
def test_hostile_json_bodies_are_refused_cleanly(http_env, body, status, code, what):
    before = snapshot(http_env.data_dir)
    answer = httpx.post(http_env.url + API + "/tokens", content=body,
                        headers={**bearer(http_env.admin_token), "Content-Type": "application/json"})
    assert what in str(error_of(answer, status, code))
    assert_unchanged(before, http_env.data_dir, ignore=unchanged_but_shm)


# 7. Malformed headers, traversal, huge queries -----------------------------------------------------
@pytest.mark.parametrize("header, message", [
    (b"Bearer " + b"x" * 10_000, "the token is not known to this registry"),
    (b"Bearer apk_\xe9\xe8\xff", "the token is not known to this registry"),
    (b"Basic dXNlcjpwYXNz", "the Authorization header is not `Bearer <token>`"),
    (b"Bearer ", "the Authorization header is not `Bearer <token>`"),
])
def test_malformed_authorization_headers_are_unauthorized(http_env, header, message):
    before = snapshot(http_env.data_dir)
    request = (f"GET {API}/whoami HTTP/1.1\r\nHost: x\r\nConnection: close\r\n").encode() + \
        b"Authorization: " + header + b"\r\n\r\n"
    status, body = raw(http_env.url, request)
    assert status == 401 and body["error"]["code"] == "unauthorized"
    assert body["error"]["message"] == message
    shown = json.dumps(body)
    assert "xxxx" not in shown and "dXNlcjpwYXNz" not in shown and "apk_\\u00e9" not in shown
    assert_unchanged(before, http_env.data_dir, ignore=unchanged_but_shm)


@pytest.mark.parametrize("path, status, code", [
    ("/agents/..%2f..%2fregistry.db/versions/1.0.0/archive", 404, "not_found"),
    ("/agents/%2e%2e/versions/1.0.0/archive", 400, "error"),
    ("/agents/reach_test/versions/..%2f..%2f..%2fadmin-token/archive", 404, "not_found"),
    ("/agents/reach_test/versions/%2e%2e/archive", 400, "error"),
    ("/agents/reach_test%00/versions/1.0.0", 400, "error"),
    ("/agents/" + "a" * 65, 400, "error"),
    ("/agents/reach_test/versions/1.0.0+evil", 400, "error"),
    ("/agents/reach_test/versions/" + "1" * 70 + ".0.0", 400, "error"),
])
def test_path_traversal_and_impostor_names_are_refused(http_env, path, status, code):
    http_env.open().publish(http_env.agent())
    before = snapshot(http_env.data_dir)
    answer = httpx.get(http_env.url + API + path)
    error = error_of(answer, status, code)
    assert "apk_" not in answer.text and "SQLite" not in answer.text
    if status == 400:
        assert error["problems"][0].startswith("path."), error
    assert_unchanged(before, http_env.data_dir, ignore=unchanged_but_shm)


@pytest.mark.parametrize("query, problem", [
    ("q=" + "a" * 8000, "query.q: String should have at most 200 characters"),
    ("q=%00drop", "query.q: String should match pattern"),
    ("limit=" + "9" * 40, "query.limit: "),
    ("limit=0", "query.limit: Input should be greater than or equal to 1"),
    ("robot=" + "r" * 129, "query.robot: String should have at most 128 characters"),
    ("goal=" + "g" * 65, "query.goal: String should have at most 64 characters"),
    ("level=mid", "query.level: String should match pattern"),
    ("level=medium", "query.level: String should have at most 4 characters"),
])
def test_huge_and_malformed_queries_are_bad_requests(http_env, query, problem):
    answer = httpx.get(http_env.url + API + "/agents?" + query)
    error = error_of(answer, 400, "error")
    assert error["problems"][0].startswith(problem), error


def test_a_huge_requirement_and_gc_grace_are_bad_requests(http_env):
    answer = httpx.get(http_env.url + API + "/resolve", params={"requirement": "reach_test@" + "^1" * 200})
    assert error_of(answer, 400, "error")["problems"][0].startswith("query.requirement: String should have at most")
    answer = httpx.post(http_env.url + API + "/gc?grace_s=inf", headers=bearer(http_env.admin_token))
    assert error_of(answer, 400, "error")["problems"][0].startswith("query.grace_s: ")
    answer = httpx.post(http_env.url + API + "/gc?grace_s=1e12", headers=bearer(http_env.admin_token))
    assert "less than or equal to 2592000" in error_of(answer, 400, "error")["problems"][0]


# 7. Lying, oversized, slow and concurrent uploads --------------------------------------------------
def test_a_declared_length_over_the_limit_is_refused_before_the_body(impatient_env):
    before = snapshot(impatient_env.data_dir)
    with bounded(seconds=30):
        status, body = raw(impatient_env.url, post_head("/agents", 10 * 2**30, impatient_env.admin_token))
    assert status == 413 and body["error"]["code"] == "payload_too_large"
    assert body["error"]["message"] == ("the upload is 10,737,418,240 bytes, over this registry's limit of "
                                        "65,536 bytes")
    assert_unchanged(before, impatient_env.data_dir, ignore=unchanged_but_shm)


def test_a_content_length_shorter_than_the_body_reads_only_what_it_declared(impatient_env):
    data = archive(impatient_env)
    before = snapshot(impatient_env.data_dir)
    status, body = raw(impatient_env.url, post_head("/agents", 100, impatient_env.admin_token) + data)
    assert status == 422 and body["error"]["code"] == "invalid_archive", body
    assert_unchanged(before, impatient_env.data_dir, ignore=unchanged_but_shm)


def test_an_upload_over_the_limit_is_cut_off_while_streaming(impatient_env):
    before = snapshot(impatient_env.data_dir)

    def endless():
        for _ in range(1000):  # 64 MB if the server kept reading; it stops after 64 KiB
            yield os.urandom(65536)

    with bounded(seconds=60):
        answer = httpx.post(impatient_env.url + API + "/agents", content=endless(),
                            headers=bearer(impatient_env.admin_token))
    error = error_of(answer, 413, "payload_too_large")
    assert "over this registry's limit of 65,536 bytes" in error["message"]
    assert_unchanged(before, impatient_env.data_dir, ignore=unchanged_but_shm)


def test_a_stalled_upload_is_cut_off_and_the_server_keeps_serving(impatient_env, server_log):
    before = snapshot(impatient_env.data_dir)
    answers = {}

    def stall():
        answers["stalled"] = raw(impatient_env.url, post_head("/agents", 5000, impatient_env.admin_token) + b"x" * 100)

    slow = threading.Thread(target=stall)
    with bounded(seconds=30):
        slow.start()
        time.sleep(0.2)
        assert httpx.get(impatient_env.url + API + "/health").status_code == 200  # not blocked by the slow one
        slow.join(timeout=30)
    status, body = answers["stalled"]
    assert status == 408 and body["error"]["code"] == "request_timeout"
    assert body["error"]["message"] == "the upload sent nothing for 1 s after 100 bytes; cut off"
    assert not [r for r in server_log if r.exc_info]
    assert_unchanged(before, impatient_env.data_dir, ignore=unchanged_but_shm)


def test_an_upload_that_drips_is_cut_off_at_its_deadline(tmp_path, monkeypatch):
    # the idle limit is far past the deadline, so the deadline is what cuts the drip off however
    # unevenly a busy machine lets this test send its bytes
    env, server = _make_env("http", tmp_path, monkeypatch, upload_idle_timeout_s=60.0, upload_deadline_s=2.0)
    try:
        url = urlsplit(env.url)
        with bounded(seconds=30), socket.create_connection((url.hostname, url.port), timeout=30) as sock:
            sock.sendall(post_head("/agents", 5000, env.admin_token))
            received = b""
            for _ in range(1000):  # a byte every 0.1 s, never done (the 5000 declared never all come)
                try:
                    sock.sendall(b"x")
                except OSError:
                    break
                time.sleep(0.1)
                sock.setblocking(False)
                try:
                    received += sock.recv(65536)
                except BlockingIOError:
                    pass
                sock.setblocking(True)
                if b"\r\n\r\n" in received:
                    break
            while b"\r\n\r\n" not in received and (chunk := sock.recv(65536)):  # the answer, if not in yet
                received += chunk
            head, _, body = received.partition(b"\r\n\r\n")
            length = int(next(line.split(b": ")[1] for line in head.split(b"\r\n") if line.lower().startswith(
                b"content-length")))
            while len(body) < length and (chunk := sock.recv(65536)):
                body += chunk
        assert head.startswith(b"HTTP/1.1 408")
        error = json.loads(body)["error"]
        assert error["code"] == "request_timeout" and error["message"].startswith("the upload took longer than 2 s")
    finally:
        server.__exit__(None, None, None)
        env.service.close()


def test_concurrent_publishes_of_one_version_with_other_bytes_leave_one_winner(http_env):
    uploads = [archive(http_env, readme=f"variant {i}") for i in range(2)]
    answers: list[httpx.Response] = []
    start = threading.Barrier(2)

    def publish(data):
        start.wait()
        answers.append(httpx.post(http_env.url + API + "/agents", content=data, headers=bearer(http_env.admin_token)))

    threads = [threading.Thread(target=publish, args=(data,)) for data in uploads]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()  # a hang is pytest's timeout; a slow machine only takes longer
    assert sorted(a.status_code for a in answers) == [201, 409]
    winner = next(a for a in answers if a.status_code == 201).json()
    loser = next(a for a in answers if a.status_code == 409)
    assert "is already published with other content" in error_of(loser, 409, "conflict")["message"]
    with http_env.service.sessions() as session:
        rows = session.query(VersionRow).all()
    assert [(r.name, r.version, r.sha256) for r in rows] == [("reach_test", "1.0.0", winner["sha256"])]
    # the loser's blob does not linger as an orphan
    assert http_env.service.blobs.names() == [winner["sha256"]]


# 5. Hang-ups are quiet ----------------------------------------------------------------------------
def test_a_client_that_hangs_up_mid_upload_or_download_is_logged_in_one_line(http_env, server_log):
    big = os.urandom(4 * 2**20).hex()  # an 8 MB card: the download is still streaming when we hang up
    with http_env.open() as registry:  # closed: its kept-alive connection is not one of those waited for below
        registry.publish(http_env.agent(readme=big))
    del server_log[:]
    url = urlsplit(http_env.url)
    with socket.create_connection((url.hostname, url.port)) as sock:
        sock.sendall(post_head("/agents", 100_000, http_env.admin_token) + b"x" * 1000)
    with socket.create_connection((url.hostname, url.port)) as sock:
        sock.sendall(f"GET {API}/agents/reach_test/versions/1.0.0/archive HTTP/1.1\r\nHost: x\r\n\r\n".encode())
        assert sock.recv(1000).startswith(b"HTTP/1.1 200")
    # both hang-ups handled: the server has let go of both connections (however long a busy machine takes)
    state = http_env.server.server.server_state
    while state.connections or not any("disconnected" in r.getMessage() for r in server_log):
        time.sleep(0.05)
    assert not [r for r in server_log if r.exc_info], [r.getMessage() for r in server_log]
    assert not [r for r in server_log if r.levelno >= logging.ERROR], [r.getMessage() for r in server_log]
    hangups = [r.getMessage() for r in server_log if "disconnected" in r.getMessage()]
    assert hangups == ["POST /api/v1/agents: the client disconnected before the request was done"]
    assert httpx.get(http_env.url + API + "/health").status_code == 200


# 5. Private files ----------------------------------------------------------------------------------
def test_a_new_registry_keeps_its_database_and_blobs_private(http_env):
    http_env.open().publish(http_env.agent())
    data = http_env.data_dir
    modes = {str(p.relative_to(data)): stat.S_IMODE(p.stat().st_mode) for p in [data, *data.rglob("*")]}
    assert modes["."] == 0o700 and modes["blobs"] == 0o700
    assert modes["registry.db"] == 0o600
    for name, mode in modes.items():
        if name.startswith("registry.db") or name.startswith("blobs/"):
            assert mode == 0o600, f"{name} is {mode:o}"


# 6. Typed registry.toml -----------------------------------------------------------------------------
def test_a_mistyped_registry_toml_is_one_config_error_naming_file_and_keys(tmp_path, monkeypatch):
    folder = tmp_path / "registry"
    folder.mkdir()
    settings = folder / "registry.toml"
    settings.write_text('max_upload_bytes = "64MB"\ngc_grace_s = -5\ndatabase_url = "mongodb://u:secret@h/db"\n'
                        "max_uploads = 3\n")
    monkeypatch.setenv("AGENTPKG_REGISTRY", str(folder))
    from agentpkg.client.cli import app as cli_app
    from tests.registry_fixtures import RUNNER
    for args in (["search"], ["serve", "--data", str(folder), "--port", "0"]):
        result = RUNNER.invoke(cli_app.app, args)
        text = str(result.exception) if result.exception else result.output
        assert result.exit_code != 0
        assert f"{settings}: invalid registry settings (4 problems):" in text, text
        assert "max_upload_bytes: Input should be a valid integer" in text
        assert "gc_grace_s: Input should be greater than or equal to 0" in text
        assert "database_url: 'mongodb:...' is not a database URL this registry knows" in text
        assert "max_uploads: not a registry setting" in text
        assert "secret" not in text and "TypeError" not in text
    settings.write_text("max_upload_bytes = 512\ngc_grace_s = nan\n")
    result = RUNNER.invoke(cli_app.app, ["search"])
    assert "gc_grace_s: nan is not a finite number" in str(result.exception)


def test_a_broken_database_is_a_json_503_not_a_traceback(http_env, server_log):
    import sqlite3

    with sqlite3.connect(http_env.data_dir / "registry.db") as db:  # as a failed migration could leave it
        db.execute("DROP TABLE ports")
        db.execute("DROP TABLE versions")
    answer = httpx.get(http_env.url + API + "/health")
    error = error_of(answer, 503, "registry_unavailable")
    assert error["message"] == "the registry's database is busy or unreachable"
    assert answer.headers["retry-after"] == "5" and "no such table" not in answer.text
    assert not [r for r in server_log if r.exc_info]
