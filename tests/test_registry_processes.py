"""The registry as separate processes: `agentpkg serve` for real, and publishes killed with SIGKILL."""
from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import httpx

from agentpkg.client.package import load_package
from agentpkg.client.registry import open_registry
from agentpkg.manifests.package_io.archive_stream import pack_files
from tests.factory import write_agent
from tests.registry_fixtures import free_port

AGENTPKG = [sys.executable, "-c", "from agentpkg.client.cli.app import main; main()"]

SLOW_UPLOAD = """
import sys, time, httpx
url, token, path = sys.argv[1:]
data = open(path, 'rb').read()
def body():
    yield data[: len(data) // 2]
    print('half sent', flush=True)
    time.sleep(60)
    yield data[len(data) // 2:]
httpx.post(url + '/api/v1/agents', content=body(), headers={'Authorization': 'Bearer ' + token,
           'Content-Length': str(len(data))}, timeout=120)
"""


def _start_server(data: Path, port: int, env: dict) -> tuple[subprocess.Popen, list[str]]:
    server = subprocess.Popen([*AGENTPKG, "serve", "--port", str(port), "--data", str(data)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    while not lines or not lines[-1].startswith("serving on"):
        line = server.stdout.readline()
        assert line, f"the server exited: {lines}"
        lines.append(line.strip())
    while server.poll() is None:  # until it answers, however long a busy machine takes
        try:
            httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1)
            return server, lines
        except httpx.TransportError:
            time.sleep(0.05)
    raise RuntimeError(f"the server exited ({server.returncode}) before it answered: {lines}")


def _slow_upload(url: str, token: str, archive: Path, env: dict) -> subprocess.Popen:
    uploader = subprocess.Popen([sys.executable, "-c", SLOW_UPLOAD, url, token, str(archive)], env=env,
                                stdout=subprocess.PIPE, text=True)
    assert uploader.stdout.readline().strip() == "half sent"
    time.sleep(0.2)  # let the server take in the first half
    return uploader


def _kill(process: subprocess.Popen) -> None:
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=10)


def test_publishes_killed_mid_upload_leave_a_consistent_registry(tmp_path, isolated_home, monkeypatch):
    env = {**os.environ, "AGENTPKG_HOME": str(isolated_home), "AGENTPKG_REGISTRY": str(tmp_path / "unused")}
    data, port = tmp_path / "data", free_port()
    url = f"http://127.0.0.1:{port}"
    archive = tmp_path / "reach_test.agent"
    archive.write_bytes(pack_files(load_package(write_agent(tmp_path / "agent")).files))

    server, lines = _start_server(data, port, env)
    token_file = data / "admin-token"
    assert f"created the first admin token: {token_file} (mode 0600)" in lines
    assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
    token = token_file.read_text().strip()

    # 1. the client dies half way: the server stays healthy and shows nothing
    _kill(_slow_upload(url, token, archive, env))
    assert httpx.get(f"{url}/api/v1/agents/reach_test").json()["error"]["code"] == "not_found"
    assert httpx.get(f"{url}/api/v1/health").json() == {"status": "ok", "versions": 0}

    # 2. the server dies half way through a publish; a crash after the blob's rename is planted too
    uploader = _slow_upload(url, token, archive, env)
    _kill(server)
    _kill(uploader)
    orphan, temp = data / "blobs" / ("cd" * 32), data / "blobs" / ".tmp-crashed"
    for path in (orphan, temp):
        path.write_bytes(b"left by a crash")
        os.utime(path, (time.time() - 7200, time.time() - 7200))

    server, lines = _start_server(data, port, env)
    try:
        assert "collected 2 orphaned blob(s) / temp file(s)" in lines
        assert not any(line.startswith("created the first admin token") for line in lines)
        assert not orphan.exists() and not temp.exists()
        assert httpx.get(f"{url}/api/v1/health").json() == {"status": "ok", "versions": 0}
        monkeypatch.setenv("AGENTPKG_REGISTRY", url)
        monkeypatch.setenv("AGENTPKG_TOKEN", token)
        assert open_registry().publish(archive).created
        assert open_registry().install("reach_test").version == "1.0.0"
        run_env = {**env, "AGENTPKG_REGISTRY": url}
        missing = subprocess.run([*AGENTPKG, "install", "reach_tset"], env=run_env, capture_output=True, text=True)
        assert missing.returncode == 1 and "Traceback" not in missing.stderr
        assert "error: no agent named 'reach_tset' in the registry (did you mean 'reach_test'?)" in missing.stderr
    finally:
        server.terminate()
        server.wait(timeout=10)
