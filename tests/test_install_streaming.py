"""Installs in one request, verified while streaming; streamed publish; one package-size limit.

Against the real server (uvicorn on a loopback port, counted through its own access log) and the
embedded registry; a small lying server stands in for a hostile registry's one-request answer
(`GET /resolve?archive=true`: the archive, the resolution in `X-Agentpkg-Resolved`). The streaming
reader (`manifests.package_io.archive_stream`) is held to the in-memory one by the property tests' archives.
"""
from __future__ import annotations

import functools
import gzip
import http.server
import io
import json
import logging
import os
import re
import threading
import tracemalloc
import zlib
from pathlib import Path

import httpx
import pytest
from hypothesis import given

from agentpkg.client.registry import open_registry
from agentpkg.client.store import installed_path
from agentpkg.manifests.errors import AgentpkgError, IntegrityError, InvalidAnswer, PayloadTooLarge
from agentpkg.manifests.package_io import archive_stream
from agentpkg.manifests.package_io.archive import COMPRESS_LEVEL, DEFAULT_LIMITS, read_archive, sha256_hex
from agentpkg.manifests.package_io.archive_stream import pack_files, packs_to, read_stream
from agentpkg.registry_server.config import RegistryConfig
from agentpkg.registry_server.serve import ThreadedServer
from agentpkg.registry_server.service import RegistryService
from tests.hostile import assert_unchanged, refused, snapshot
from tests.test_properties import SETTINGS, SMALL, mutated_archives, mutated_tars, random_tars

API = "/api/v1"
# a refused install may leave the (empty) home and cache folders it made: nothing in them
EMPTY_CACHE = {"agentpkg_home", "agentpkg_home/cache"}.__contains__
SQLITE = ["embedded-sqlite", "http-sqlite"]


class AccessLog(logging.Handler):
    """The server's own access log lines (uvicorn.access), for counting requests."""

    def __init__(self):
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


@pytest.fixture
def access_log():
    logger = logging.getLogger("uvicorn.access")
    handler, level = AccessLog(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    yield handler.lines
    logger.removeHandler(handler)
    logger.setLevel(level)


def big_agent(env, megabytes: float, name: str = "reach_test") -> Path:
    """An agent with `megabytes` of random data besides its policy (incompressible: the archive is as big)."""
    data = os.urandom(int(megabytes * 2**20))
    folder = env.agent(name=name, files=["README.md", "data/rollouts.csv"])
    (folder / "data").mkdir()
    (folder / "data" / "rollouts.csv").write_bytes(data)
    return folder


# One request ---------------------------------------------------------------------------------------

def test_http_install_is_one_request(http_env, access_log):
    open_registry().publish(http_env.agent())
    access_log.clear()
    with open_registry() as registry:
        agent = registry.install("reach_test@^1")
    assert len(access_log) == 1, access_log
    assert "GET /api/v1/resolve?requirement=reach_test%40%5E1&archive=true" in access_log[0]
    assert (agent.path / "policy.onnx").is_file()
    access_log.clear()
    with open_registry() as registry:  # installed already: the answer's body is not read
        assert registry.install("reach_test@^1").path == agent.path
    assert len(access_log) == 1, access_log


def test_the_answer_carries_what_resolve_says(http_env):
    open_registry().publish(http_env.agent())
    plain = httpx.get(f"{http_env.url}{API}/resolve", params={"requirement": "reach_test"}).json()
    answer = httpx.get(f"{http_env.url}{API}/resolve", params={"requirement": "reach_test", "archive": "true"})
    resolved = json.loads(answer.headers["x-agentpkg-resolved"])
    assert {k: plain[k] for k in resolved} == resolved
    assert sha256_hex(answer.content) == plain["sha256"] and len(answer.content) == plain["size"]
    assert answer.headers["x-agentpkg-max-package-bytes"] == str(http_env.service.config.max_upload_bytes)
    assert answer.headers["content-type"] == "application/octet-stream"


@pytest.mark.parametrize("registry_env", SQLITE, indirect=True)  # the database plays no part in streaming
def test_a_damaged_blob_is_refused_while_streaming_and_nothing_is_left(registry_env, tmp_path):
    published = open_registry().publish(registry_env.agent())
    blob = registry_env.service.blobs.path(published.sha256)
    damaged = bytearray(blob.read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF  # same size, other bytes
    blob.write_bytes(bytes(damaged))
    before = snapshot(tmp_path)
    with open_registry() as registry:
        error = refused(lambda: registry.install("reach_test"), IntegrityError,
                        "refused to install after 3 failed downloads")
    assert all("does not match the registry's" in p for p in error.problems), error.problems
    assert installed_path("reach_test", "1.0.0") is None
    # no store folder, no cache file, no temp file (only the empty cache folder itself)
    assert_unchanged(before, tmp_path, ignore=EMPTY_CACHE)


def test_an_interrupted_install_leaves_nothing_half_visible(http_env, tmp_path):
    open_registry().publish(big_agent(http_env, 2))
    before = snapshot(tmp_path)

    def interrupt(received: int, size: int) -> None:
        if received > size // 2:
            raise KeyboardInterrupt  # a Ctrl-C (or a kill) half way through the download

    with open_registry() as registry, pytest.raises(KeyboardInterrupt):
        registry.install("reach_test", interrupt)
    assert_unchanged(before, tmp_path, ignore=EMPTY_CACHE)


# A lying registry's one-request answer -----------------------------------------------------------

class OneRequestLiar:
    """Answers `/resolve?archive=true` (and the retries' `/archive`) with `headers` and `body` as a case
    says, 404 to the rest."""

    def __init__(self):
        self.headers: dict[str, str] = {}
        self.body = b""
        self.length: int | None = None
        liar = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *_args):
                pass

            def do_GET(self):
                try:
                    if not (self.path.startswith(f"{API}/resolve") or self.path.endswith("/archive")):
                        self.send_error(404)
                        return
                    self.send_response(200)
                    self.send_header("Content-Type", "application/octet-stream")
                    for key, value in liar.headers.items():
                        self.send_header(key, value)
                    if liar.length != -1:
                        self.send_header("Content-Length", str(len(liar.body) if liar.length is None else liar.length))
                    self.send_header("Connection", "close")
                    self.end_headers()
                    self.wfile.write(liar.body)
                    self.close_connection = True
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}"

    def serve(self, archive: bytes, limit: str | None = "67108864", **lies) -> None:
        resolved = {"name": "reach_test", "version": "1.0.0", "sha256": sha256_hex(archive), "size": len(archive),
                    "yanked": False, "yank_reason": None, "signatures": [], **lies}
        self.headers = {"X-Agentpkg-Resolved": json.dumps(resolved)}
        if limit is not None:
            self.headers["X-Agentpkg-Max-Package-Bytes"] = limit
        self.body = archive


@pytest.fixture
def liar(tmp_path, monkeypatch, isolated_home):
    from tests.test_malicious_registry import _archive

    with_server = OneRequestLiar()
    with_server.thread.start()
    monkeypatch.setenv("AGENTPKG_REGISTRY", with_server.url)
    monkeypatch.setenv("AGENTPKG_READ_TIMEOUT_S", "0.5")
    monkeypatch.setenv("AGENTPKG_DOWNLOAD_DEADLINE_S", "2")
    with_server.archive = _archive(tmp_path / "src", "reach_test", "1.0.0")
    yield with_server
    with_server.httpd.shutdown()
    with_server.httpd.server_close()


def _lie(case: str, server: OneRequestLiar) -> None:
    archive = server.archive
    if case == "wrong digest":
        server.serve(archive, sha256="ab" * 32)
    elif case == "more bytes than promised":
        server.serve(archive + b"x" * 5000, size=len(archive))
        server.length = len(archive) + 5000
    elif case == "endless body without a length":
        server.serve(archive + b"x" * 300_000, size=len(archive))
        server.length = -1  # no Content-Length: the body runs until the connection closes
    elif case == "size over the announced limit":
        server.serve(archive, limit=str(len(archive) - 1))
    elif case == "limit that is not a number":
        server.serve(archive, limit="lots")
    elif case == "limit over the client's bound":
        server.serve(archive, limit=str(2**50))
    elif case == "header that is not JSON":
        server.serve(archive)
        server.headers["X-Agentpkg-Resolved"] = "<html>"
    elif case == "huge header":
        server.serve(archive, yank_reason="x" * 40_000)
    elif case == "another agent":
        server.serve(archive, name="other_agent")
    elif case == "version outside the range":
        server.serve(archive, version="2.0.0")
    elif case == "name traversal":
        server.serve(archive, name="../../etc")
    else:
        raise AssertionError(case)


ONE_REQUEST_LIES = {
    "wrong digest": "refused to install after 3 failed downloads(.|\n)*does not match the registry's",
    "more bytes than promised": "Content-Length is [0-9,]+ bytes, but the registry promised",
    "endless body without a length": "sent more than the [0-9,]+ bytes promised; stopped",
    "size over the announced limit": "over its own package limit of [0-9,]+ bytes \\(the client takes up to "
                                     "4,294,967,296, AGENTPKG_MAX_ARCHIVE_BYTES\\)",
    "limit that is not a number": "its package limit(.|\n)*max_package_bytes: Input should be a valid integer",
    "limit over the client's bound": "its package limit(.|\n)*max_package_bytes: Input should be less than or "
                                     "equal to 4294967296",
    "header that is not JSON": "X-Agentpkg-Resolved header that is not JSON of at most 32,768 characters",
    "huge header": "X-Agentpkg-Resolved header that is not JSON of at most 32,768 characters",
    "another agent": "asked for reach_test@\\^1, but it offered the agent 'other_agent'",
    "version outside the range": "offered version 2.0.0, which does not match",
    "name traversal": "name: .*not a valid agent name",
}


@pytest.mark.parametrize("case", list(ONE_REQUEST_LIES))
def test_a_lying_one_request_answer_is_refused_and_changes_nothing(case, liar, tmp_path):
    _lie(case, liar)
    before = snapshot(tmp_path)
    with open_registry() as registry:
        refused(lambda: registry.install("reach_test@^1"), AgentpkgError, ONE_REQUEST_LIES[case])
    assert_unchanged(before, tmp_path, ignore=EMPTY_CACHE)


def test_an_honest_one_request_answer_installs(liar):
    liar.serve(liar.archive)
    with open_registry() as registry:
        agent = registry.install("reach_test@^1")
    assert agent.sha256 == sha256_hex(liar.archive)


# Streamed publish and install of a large package ---------------------------------------------------

@pytest.mark.parametrize("registry_env", SQLITE, indirect=True)
def test_a_30_mb_package_publishes_and_installs_streaming(registry_env, tmp_path):
    folder = big_agent(registry_env, 30)
    archive = tmp_path / "big.agent"
    from agentpkg.client.package import pack_folder

    packed = pack_folder(folder, archive)
    tracemalloc.start()
    try:
        with open_registry() as registry:
            published = registry.publish(archive)  # the file, streamed (a folder streams through a temp file)
            agent = registry.install("reach_test")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # client and (for http) the in-process server together: far below one copy of the 30 MB
    assert peak < 12 * 2**20, f"{peak / 2**20:.1f} MB allocated at peak"
    assert (published.sha256, published.size) == (packed.sha256, packed.size)
    assert (agent.path / "data" / "rollouts.csv").read_bytes() == (folder / "data" / "rollouts.csv").read_bytes()
    assert registry_env.service.blobs.path(published.sha256).stat().st_size == packed.size
    assert not [p for p in registry_env.service.blobs.folder.iterdir() if p.name.startswith(".")]  # no temp left


@pytest.mark.parametrize("registry_env", SQLITE, indirect=True)
def test_publishing_a_folder_streams_the_same_bytes_as_pack(registry_env, tmp_path):
    folder = registry_env.agent()
    from agentpkg.client.package import pack_folder, read_folder

    packed = pack_folder(folder, tmp_path / "a.agent")
    assert (tmp_path / "a.agent").read_bytes() == pack_files(read_folder(folder).files)
    published = open_registry().publish(folder)
    assert (published.sha256, published.size) == (packed.sha256, packed.size)


@functools.cache
def _raw_uploads() -> dict[str, tuple[bytes, int, str]]:
    from tests.test_hostile_archive import _hostile_archives

    hostile = _hostile_archives()
    # ~130 KB that would inflate to 130 MiB, past the 128 MiB unpacked limit of a 64 MiB registry
    bomb = gzip.compress(b"\0" * (130 * 2**20), compresslevel=1, mtime=0)
    return {
        "traversal": (hostile["traversal"], 422, "escapes or is not a plain path"),
        "symlink": (hostile["symlink"], 422, "is a symbolic link"),
        "trailing": (hostile["trailing"], 422, "bytes follow the end of the gzip stream"),
        "tampered": (hostile["tampered"], 422, "do not match its index"),
        "gzip bomb": (bomb, 413, "upload: unpacked size over the limit of 134217728 bytes"),
    }


@pytest.mark.parametrize("kind", list(_raw_uploads()))
def test_a_hostile_upload_is_refused_from_its_temp_file_and_leaves_nothing(http_env, kind):
    data, status, message = _raw_uploads()[kind]
    blobs = http_env.service.blobs.folder
    before = snapshot(blobs)
    answer = httpx.post(f"{http_env.url}{API}/agents", content=data,
                        headers={"Authorization": f"Bearer {http_env.admin_token}"})
    assert answer.status_code == status, answer.text
    assert re.search(message, answer.json()["error"]["message"] + " ".join(answer.json()["error"]["problems"]))
    assert_unchanged(before, blobs)  # no blob, no `.upload-*.tmp`
    assert http_env.service.health().versions == 0


# One package-size limit ----------------------------------------------------------------------------

def _registry_with_limit(data: Path, limit: int) -> None:
    (data / "registry.toml").write_text(f"max_upload_bytes = {limit}\n")


@pytest.mark.parametrize("mode", ["embedded", "http"])
def test_the_registry_limit_is_announced_and_honoured_on_both_sides(mode, tmp_path, monkeypatch, isolated_home):
    data = tmp_path / "registry"
    service = RegistryService(RegistryConfig.for_folder(data))
    from tests.test_malicious_registry import _archive

    archive = _archive(tmp_path / "src", "reach_test", "1.0.0")
    service.publish(archive)  # published while the limit was 64 MiB
    service.close()
    limit = len(archive) - 100
    _registry_with_limit(data, limit)
    service = RegistryService(RegistryConfig.for_folder(data))
    server = ThreadedServer(service).__enter__() if mode == "http" else None
    try:
        monkeypatch.setenv("AGENTPKG_REGISTRY", server.url if server else str(data))
        if server:
            assert httpx.get(f"{server.url}{API}/limits").json() == {"max_package_bytes": limit}
            monkeypatch.setenv("AGENTPKG_TOKEN", service.create_token(["admin"]).token)
        other = _archive(tmp_path / "src2", "reach_test", "1.1.0")
        before = snapshot(tmp_path)
        with open_registry() as registry:
            assert registry.backend.limits().max_package_bytes == limit
            refused(lambda: registry.install("reach_test"), InvalidAnswer,
                    f"promised an archive of {len(archive):,} bytes, over its own package limit of {limit:,} bytes "
                    r"\(the client takes up to 4,294,967,296, AGENTPKG_MAX_ARCHIVE_BYTES\)")
            refused(lambda: registry.publish(other), PayloadTooLarge,
                    f"the archive is {len(other):,} bytes, over the package limit of {limit:,} bytes of the "
                    f"registry at .*; nothing was uploaded")
        assert_unchanged(before, tmp_path, ignore=lambda p: "registry" in Path(p).parts[-3:-1]
                         and Path(p).name.startswith("registry.db"))
        if server:  # a client that ignores the limit is refused by the server itself, as it streams
            answer = httpx.post(f"{server.url}{API}/agents", content=other,
                                headers={"Authorization": f"Bearer {os.environ['AGENTPKG_TOKEN']}"})
            assert answer.status_code == 413
            assert f"over this registry's limit of {limit:,} bytes" in answer.json()["error"]["message"]
    finally:
        if server:
            server.__exit__(None, None, None)
        service.close()


def test_the_client_ceiling_holds_below_the_registry_limit(http_env, monkeypatch):
    published = open_registry().publish(http_env.agent())
    monkeypatch.setenv("AGENTPKG_MAX_ARCHIVE_BYTES", "1024")
    with open_registry() as registry:
        refused(lambda: registry.install("reach_test"), InvalidAnswer,
                f"promised an archive of {published.size:,} bytes; the client takes 1 to 1,024 "
                r"\(AGENTPKG_MAX_ARCHIVE_BYTES\), the registry up to 67,108,864")


# Packing: level 6, reproducible ---------------------------------------------------------------------

def test_archives_are_gzip_level_6_and_reproducible():
    files = {"agent.toml": b'name = "x"\n', "policy.onnx": os.urandom(100_000), "README.md": b"# x\n" * 500}
    data = pack_files(files)
    assert data == pack_files(dict(reversed(list(files.items()))))
    assert COMPRESS_LEVEL == 6 and data[8] == 0  # XFL: 2 would be level 9, 4 level 1
    raw = gzip.decompress(data)
    assert gzip.compress(raw, compresslevel=6, mtime=0)[10:] == data[10:]  # the deflate stream of level 6


def test_an_archive_packed_before_level_6_still_matches_its_files():
    files = {"agent.toml": b'name = "x"\n', "README.md": b"# x\n" * 500}
    level_9 = pack_files(files, 9)  # the bytes agentpkg wrote before: published archives keep them
    assert level_9 != pack_files(files)
    assert packs_to(files, sha256_hex(level_9)) and packs_to(files, sha256_hex(pack_files(files)))
    assert not packs_to({**files, "README.md": b"changed"}, sha256_hex(level_9))


# The streaming reader agrees with the in-memory one ------------------------------------------------

def _outcome(read):
    try:
        return "ok", read()
    except AgentpkgError as error:
        return type(error).__name__, None


def _agree(data: bytes) -> None:
    memory = _outcome(lambda: read_archive(data, SMALL).files)
    sinks: dict[str, io.BytesIO] = {}

    def stream():
        read_stream(io.BytesIO(data), SMALL, "archive", sink_for=lambda n: sinks.setdefault(n, _Kept()))
        return {name: sink.data for name, sink in sinks.items()}

    streamed = _outcome(stream)
    assert streamed == memory, (memory[0], streamed[0])


class _Kept(io.BytesIO):
    def close(self) -> None:
        self.data = self.getvalue()
        super().close()


@SETTINGS
@given(mutated_archives())
def test_streaming_reader_agrees_on_mutated_archives(data):
    _agree(data)


@SETTINGS
@given(mutated_tars())
def test_streaming_reader_agrees_on_mutated_tars(data):
    _agree(data)


@SETTINGS
@given(random_tars())
def test_streaming_reader_agrees_on_random_tars(data):
    _agree(data)


def test_streaming_reader_refuses_what_hides_after_the_archive():
    good = pack_files({"README.md": b"# hi\n"})
    for data, message in [(good + b"junk", "bytes follow the end of the gzip stream"),
                          (gzip.compress(gzip.decompress(good) + b"\x01" * 512, mtime=0),
                           "bytes follow the tar end-of-archive marker")]:
        refused(lambda: read_stream(io.BytesIO(data), DEFAULT_LIMITS), AgentpkgError, message)


# Inflating with ISA-L (isal, as shipped) and with zlib (its fallback): the same archives, the same refusals

INFLATERS = {"isal": archive_stream._decompressobj, "zlib": zlib.decompressobj}


@pytest.mark.parametrize("inflater", INFLATERS)
def test_both_inflaters_read_an_archive_alike_and_refuse_a_damaged_gzip(inflater, monkeypatch):
    monkeypatch.setattr(archive_stream, "_decompressobj", INFLATERS[inflater])
    files = {"README.md": b"# hi\n", "policy.onnx": bytes(range(256)) * 4096}
    good = pack_files(files)
    sinks: dict[str, io.BytesIO] = {}
    read_stream(io.BytesIO(good), DEFAULT_LIMITS, sink_for=lambda n: sinks.setdefault(n, _Kept()))
    assert {name: sink.data for name, sink in sinks.items()} == files
    crc, length, body = bytearray(good), bytearray(good), bytearray(good)
    crc[-6] ^= 1  # the gzip trailer's CRC32 ...
    length[-2] ^= 1  # ... and its length: either is refused after the last byte
    body[len(body) // 2] ^= 0xFF  # a damaged deflate block
    for data in (crc, length, body, good[:len(good) // 2]):
        refused(lambda: read_stream(io.BytesIO(bytes(data)), DEFAULT_LIMITS), AgentpkgError,
                "not a readable agent archive")


def test_install_inflates_with_isal_when_it_is_installed():
    # the dependency in pyproject.toml: inflating is most of an install's CPU (docs/registry.md)
    assert archive_stream._decompressobj.__module__.startswith("isal")
