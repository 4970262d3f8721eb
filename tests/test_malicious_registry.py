"""A registry that lies: `install` refuses every lie cleanly and changes nothing on disk.

The fake server below stands in for an attacker (or a man in the middle), so faking it is the
point: it answers `/resolve` and the archive download however a case says, on a loopback port.
Each case must be refused with one of the project's errors and a message saying what was wrong,
within the liveness bounds of `tests.hostile`, and leave the test's whole tmp folder (store,
cache, AGENTPKG_HOME and everything around it) exactly as before: no temp files left behind.
"""
from __future__ import annotations

import http.server
import json
import threading
import time
from pathlib import Path

import pytest

from agentpkg.client.package import load_package
from agentpkg.client.registry import open_registry
from agentpkg.client.store import MARKER, installed_path
from agentpkg.manifests.errors import AgentpkgError, ArchiveError, IntegrityError
from agentpkg.manifests.package_io.archive import read_archive, sha256_hex
from agentpkg.manifests.package_io.archive_stream import pack_files
from tests.factory import manifest_dict, write_agent
from tests.hostile import assert_unchanged, refused, snapshot

# the two client limits the slow cases meet, each set alone for its own case: with both short, which
# fired first (and every honest answer's reading) depended on how busy the machine was
READ_TIMEOUT_S = 0.5
DEADLINE_S = 1.5


def _archive(tmp: Path, name: str, version: str) -> bytes:
    folder = write_agent(tmp / "src" / f"{name}-{version}", manifest_dict(name=name, version=version))
    return pack_files(load_package(folder).files)


class LyingRegistry:
    """Serves `resolve` (status, body bytes) and `archive` (a function writing the response)."""

    def __init__(self):
        self.resolve = (200, b"{}")
        self.archive = None
        self.client_env: dict[str, str] = {}  # settings a case gives the client (a short timeout)
        self.stop = threading.Event()
        lying = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *_args):
                pass

            def do_GET(self):
                try:
                    if self.path.startswith("/api/v1/resolve") and callable(lying.resolve):
                        lying.resolve(self)
                    elif self.path.startswith("/api/v1/resolve"):
                        status, body = lying.resolve
                        self.send_response(status)
                        self.send_header("Content-Type", "application/json")
                        self.send_header("Content-Length", str(len(body)))
                        self.end_headers()
                        self.wfile.write(body)
                    elif self.path.endswith("/archive") and lying.archive:
                        lying.archive(self)
                    else:
                        self.send_error(404)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client hung up: what a refusal looks like from here

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}"

    def answer(self, status: int = 200, **fields) -> None:
        self.resolve = (status, json.dumps(fields).encode())

    def __enter__(self) -> "LyingRegistry":
        self.thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self.stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()


def send_bytes(data: bytes, length: int | None = None):
    def write(handler) -> None:
        handler.send_response(200)
        handler.send_header("Content-Type", "application/octet-stream")
        handler.send_header("Content-Length", str(len(data) if length is None else length))
        handler.send_header("Connection", "close")
        handler.end_headers()
        handler.wfile.write(data)
        handler.close_connection = True
    return write


def send_forever(server: LyingRegistry, piece: bytes, pause_s: float = 0.0, length: int | None = None):
    """Writes `piece` again and again (an endless body, or with a pause a slow drip) until hung up."""
    def write(handler) -> None:
        handler.send_response(200)
        handler.send_header("Content-Type", "application/octet-stream")
        if length is not None:
            handler.send_header("Content-Length", str(length))
        handler.send_header("Connection", "close")
        handler.end_headers()
        handler.close_connection = True
        until = time.monotonic() + 30  # the server side gives up too, so no thread outlives the test
        while not server.stop.is_set() and time.monotonic() < until:
            handler.wfile.write(piece)
            handler.wfile.flush()
            if pause_s:
                time.sleep(pause_s)
    return write


@pytest.fixture
def lying(tmp_path, monkeypatch):
    """A lying registry, with reach_test 1.0.0 already installed honestly through it."""
    with LyingRegistry() as server:
        monkeypatch.setenv("AGENTPKG_REGISTRY", server.url)
        old = _archive(tmp_path, "reach_test", "1.0.0")
        server.answer(name="reach_test", version="1.0.0", sha256=sha256_hex(old), size=len(old), yanked=False)
        server.archive = send_bytes(old)
        with open_registry() as registry:
            registry.install("reach_test@1.0.0")
        server.new = _archive(tmp_path, "reach_test", "1.1.0")
        server.archive = send_bytes(server.new)
        yield server


def honest(server: LyingRegistry, **lies) -> dict:
    """The true answer for reach_test 1.1.0, with some fields replaced."""
    return {"name": "reach_test", "version": "1.1.0", "sha256": sha256_hex(server.new), "size": len(server.new),
            "yanked": False, "yank_reason": None, **lies}


def other_archive(tmp: Path, name: str, version: str) -> bytes:
    return _archive(tmp, name, version)


LIES = {
    # name
    "name traversal": (lambda s, t: s.answer(**honest(s, name="../../etc")), "^1", "name.*not a valid agent name"),
    "name with slash": (lambda s, t: s.answer(**honest(s, name="x/../../y")), "^1", "not a valid agent name"),
    "name with newline": (lambda s, t: s.answer(**honest(s, name="reach_test\n")), "^1", "name"),
    "another agent": (lambda s, t: s.answer(**honest(s, name="other_agent")), "^1",
                      "asked for reach_test@\\^1, but it offered the agent 'other_agent'"),
    # version
    "version traversal": (lambda s, t: s.answer(**honest(s, version="../../../etc")), "^1",
                          "not a semantic version"),
    "version with a path": (lambda s, t: s.answer(**honest(s, version="1.1.0/../../x")), "^1",
                            "not a semantic version"),
    "huge version": (lambda s, t: s.answer(**honest(s, version="1.1." + "9" * 100_000)), "^1",
                     "is longer than 64 characters"),
    "version outside the range": (lambda s, t: s.answer(**honest(s, version="2.0.0")), "^1",
                                  "offered version 2.0.0, which does not match '\\^1'"),
    "other version for an exact pin": (lambda s, t: s.answer(**honest(s, version="1.1.1")), "1.1.0",
                                       "offered version 1.1.1 for the exact pin"),
    "version with build metadata": (lambda s, t: s.answer(**honest(s, version="1.1.0+evil")), "^1",
                                    "carries build metadata"),
    "version as a number": (lambda s, t: s.answer(**honest(s, version=1.1)), "^1", "version.*string"),
    # size
    "size smaller than the archive": (lambda s, t: s.answer(**honest(s, size=100)), "^1",
                                      "Content-Length is .* but the registry promised 100"),
    "size larger than the archive": (lambda s, t: s.answer(**honest(s, size=len(s.new) + 1000)), "^1",
                                     "Content-Length is"),
    "size over the client's limit": (lambda s, t: s.answer(**honest(s, size=65 * 1024 * 1024)), "^1",
                                     "promised an archive of 68,157,440 bytes"),
    "negative size": (lambda s, t: s.answer(**honest(s, size=-1)), "^1", "size: .*greater than or equal to 0"),
    "size as a string": (lambda s, t: s.answer(**honest(s, size=str(len(s.new)))), "^1", "size: .*integer"),
    "size as a boolean": (lambda s, t: s.answer(**honest(s, size=True)), "^1", "size: .*integer"),
    # digest
    "wrong digest": (lambda s, t: s.answer(**honest(s, sha256="ab" * 32)), "^1",
                     "refused to install after 3 failed downloads(.|\n)*does not match the registry's"),
    "uppercase digest": (lambda s, t: s.answer(**honest(s, sha256=sha256_hex(s.new).upper())), "^1",
                         "sha256: .*64 lowercase hex"),
    "digest traversal": (lambda s, t: s.answer(**honest(s, sha256="../../../../etc/passwd")), "^1",
                         "sha256: .*64 lowercase hex"),
    # yank state
    "yanked as a string": (lambda s, t: s.answer(**honest(s, yanked="false")), "^1", "yanked: .*boolean"),
    "yanked for a range": (lambda s, t: s.answer(**honest(s, yanked=True, yank_reason="bad")), "^1",
                           "offered 1.1.0, which is yanked, for a version range"),
    # shape
    "not JSON": (lambda s, t: setattr(s, "resolve", (200, b"<html>hello</html>")), "^1", "is not JSON"),
    "a JSON list": (lambda s, t: setattr(s, "resolve", (200, b"[1, 2, 3]")), "^1", "something agentpkg does not"),
    "missing fields": (lambda s, t: s.answer(name="reach_test", version="1.1.0"), "^1", "sha256: Field required"),
    "deeply nested JSON": (lambda s, t: setattr(s, "resolve", (200, b"[" * 100_000 + b"]" * 100_000)), "^1",
                           "is not JSON|does not accept"),
    "huge JSON": (lambda s, t: s.answer(**honest(s, pad="x" * (8 * 1024 * 1024))), "^1",
                  "announced 8,388,[0-9]+ bytes.*at most 4,194,304 bytes of JSON"),
    "endless JSON": (lambda s, t: setattr(s, "resolve", send_forever(s, b'{"name": "reach_test", "pad": "' + b"x" * 65536)),
                     "^1", "sent more than 4,194,304 bytes.*at most 4,194,304 bytes of JSON"),
    "a 200 with an error body": (lambda s, t: s.answer(error={"code": "not_found", "message": "nothing"}), "^1",
                                 "name: Field required"),
    # the archive
    "endless body": (lambda s, t: (s.answer(**honest(s)), setattr(s, "archive", send_forever(s, b"x" * 65536))),
                     "^1", "sent more than the [0-9,]+ bytes promised"),
    "slow drip": (lambda s, t: (s.answer(**honest(s)), setattr(s, "archive", send_forever(
        s, b"x", pause_s=0.05, length=len(s.new))), s.client_env.update(AGENTPKG_DOWNLOAD_DEADLINE_S=str(DEADLINE_S))),
        "^1", "took longer than 1.5 s .*stopped after [1-9][0-9]* of"),
    "stalled body": (lambda s, t: (s.answer(**honest(s)), setattr(s, "archive", send_forever(
        s, b"x", pause_s=5, length=len(s.new))), s.client_env.update(AGENTPKG_READ_TIMEOUT_S=str(READ_TIMEOUT_S))),
        "^1", "stalled: no data for 0.5 s .*stopped after 1 of"),
    "archive of another agent": (lambda s, t: _serve(s, other_archive(t, "other_agent", "1.1.0")), "^1",
                                 "the archive for reach_test 1.1.0 holds other_agent 1.1.0; refused"),
    "archive that is not an archive": (lambda s, t: _serve(s, b"\x1f\x8b not really gzip" * 100), "^1",
                                       "reach_test-1.1.0.agent"),
    "archive whose manifest nests 5000 deep": (lambda s, t: _serve(s, nested_manifest_archive(s.new)), "^1",
                                               "agent.toml.*nests arrays or tables more than 32 deep"),
}


def nested_manifest_archive(honest_archive: bytes) -> bytes:
    """The honest archive's files with an agent.toml that would blow a recursive parser's stack."""
    files = dict(read_archive(honest_archive).files)
    files["agent.toml"] = b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n"
    return pack_files(files)


def _serve(server: LyingRegistry, data: bytes) -> None:
    """Honest about the digest of bytes that are themselves the lie."""
    server.answer(**honest(server, sha256=sha256_hex(data), size=len(data)))
    server.archive = send_bytes(data)


@pytest.mark.parametrize("case", list(LIES))
def test_install_refuses_a_lying_registry_and_changes_nothing(case, lying, tmp_path, monkeypatch):
    lie, spec, message = LIES[case]
    lie(lying, tmp_path / "lies")
    for variable, value in lying.client_env.items():
        monkeypatch.setenv(variable, value)
    before = snapshot(tmp_path)
    with open_registry() as registry:
        refused(lambda: registry.install(f"reach_test@{spec}"), AgentpkgError, message)
    assert_unchanged(before, tmp_path)
    assert installed_path("reach_test", "1.0.0") is not None  # the honest install is untouched


def test_truncated_download_counts_the_bytes_that_arrived(lying, tmp_path):
    half = len(lying.new) // 2
    lying.answer(**honest(lying))
    lying.archive = send_bytes(lying.new[:half], length=len(lying.new))
    before = snapshot(tmp_path)
    with open_registry() as registry:
        error = refused(lambda: registry.install("reach_test@^1"), IntegrityError)
    assert len(error.problems) == 3
    assert all(p.startswith(f"the download of reach_test 1.1.0 was cut short after {half:,} of "
                            f"{len(lying.new):,} bytes") for p in error.problems), error.problems
    assert_unchanged(before, tmp_path)


def test_install_never_replaces_a_folder_that_is_not_that_install(lying, tmp_path, isolated_home):
    lying.answer(**honest(lying))
    mine = isolated_home / "agents" / "reach_test" / "1.1.0"
    mine.mkdir(parents=True)
    (mine / "notes.txt").write_text("my own files")
    before = snapshot(tmp_path)
    with open_registry() as registry:
        refused(lambda: registry.install("reach_test@^1"), ArchiveError,
                "refusing to replace .*reach_test/1.1.0: it exists and is not an install")
    assert_unchanged(before, tmp_path, ignore=lambda p: Path(p).parent.name == "cache")


def test_install_refuses_a_store_folder_that_leads_outside_the_store(lying, tmp_path, isolated_home):
    data = other_archive(tmp_path / "lies", "other_agent", "1.1.0")
    lying.answer(**honest(lying, name="other_agent", sha256=sha256_hex(data), size=len(data)))
    lying.archive = send_bytes(data)
    outside = tmp_path / "outside"
    outside.mkdir()
    (isolated_home / "agents" / "other_agent").symlink_to(outside)
    before = snapshot(tmp_path)
    with open_registry() as registry:
        refused(lambda: registry.install("other_agent@^1"), ArchiveError, "outside the store")
    assert list(outside.iterdir()) == []
    assert_unchanged(before, tmp_path, ignore=lambda p: Path(p).parent.name == "cache")


def test_cli_reports_a_lying_registry_in_one_paragraph(lying, tmp_path):
    from agentpkg.client.cli import app as cli_app
    from tests.registry_fixtures import RUNNER

    lying.answer(**honest(lying, name="../../etc"))
    result = RUNNER.invoke(cli_app.app, ["install", "reach_test@^1"])
    assert result.exit_code != 0
    assert "answered /resolve reach_test@^1 with something agentpkg does not accept" in str(result.exception)
    assert (tmp_path / "agentpkg_home" / "agents" / "reach_test" / "1.0.0" / MARKER).is_file()


def test_the_archive_limit_is_a_setting(lying, tmp_path, monkeypatch):
    monkeypatch.setenv("AGENTPKG_MAX_ARCHIVE_BYTES", "1024")
    lying.answer(**honest(lying))
    before = snapshot(tmp_path)
    with open_registry() as registry:
        refused(lambda: registry.install("reach_test@^1"), AgentpkgError,
                f"promised an archive of {len(lying.new):,} bytes; the client takes 1 to 1,024 "
                r"\(AGENTPKG_MAX_ARCHIVE_BYTES\)")
    assert_unchanged(before, tmp_path)
