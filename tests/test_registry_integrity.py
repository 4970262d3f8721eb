"""Nothing half-done is ever visible: size limits, short downloads, races, killed publishes, gc."""
from __future__ import annotations

import json
import secrets
import threading

import httpx
import pytest

from agentpkg.client.registry import open_registry
from agentpkg.client.store import installed_path
from agentpkg.manifests.errors import Conflict, IntegrityError, PayloadTooLarge
from agentpkg.registry_server.service import RegistryService
from tests.registry_fixtures import TruncatingProxy


def test_upload_over_the_size_limit_is_refused(small_limit_env):
    env = small_limit_env
    big = env.agent(readme=secrets.token_hex(8192))
    with pytest.raises(PayloadTooLarge) as caught:
        open_registry().publish(big)
    # the client reads the registry's limit (/limits) and refuses before uploading, naming both numbers
    assert caught.value.message.startswith("reach_test 1.0.0: the archive is ")
    assert caught.value.message.endswith(f"bytes, over the package limit of 4,096 bytes of the registry at "
                                         f"{env.location}; nothing was uploaded")
    assert caught.value.status == 413
    assert env.service.health().versions == 0


@pytest.mark.parametrize("small_limit_env", ["http"], indirect=True)
def test_streamed_upload_without_a_length_is_cut_at_the_limit(small_limit_env):
    env = small_limit_env

    def chunks():
        for _ in range(8):
            yield b"x" * 1024

    response = httpx.post(f"{env.url}/api/v1/agents", content=chunks(),
                          headers={"Authorization": f"Bearer {env.admin_token}"})
    assert response.status_code == 413
    assert response.json()["error"]["code"] == "payload_too_large"
    assert "over this registry's limit of 4,096 bytes" in response.json()["error"]["message"]


def test_short_download_is_retried_then_installed(http_env, monkeypatch):
    open_registry().publish(http_env.agent())
    with TruncatingProxy(http_env.url, cut_times=1) as proxy:
        monkeypatch.setenv("AGENTPKG_REGISTRY", proxy.url)
        installed = open_registry().install("reach_test")
    assert (installed.path / "policy.onnx").is_file()


def test_download_that_stays_short_is_refused(http_env, monkeypatch):
    open_registry().publish(http_env.agent())
    with TruncatingProxy(http_env.url, cut_times=10) as proxy:
        monkeypatch.setenv("AGENTPKG_REGISTRY", proxy.url)
        with pytest.raises(IntegrityError) as caught:
            open_registry().install("reach_test")
    assert caught.value.message == "reach_test 1.0.0: refused to install after 3 failed downloads:"
    assert all("the download of reach_test 1.0.0 was cut short after" in p for p in caught.value.problems)
    assert installed_path("reach_test", "1.0.0") is None


def _race(count: int, publish, monkeypatch) -> list:
    """Runs `publish(i)` in `count` threads at once; every one passes the "already published?"
    check before any commits, so the unique constraint (not the check) must settle the race. A publish
    that fails before the check breaks the barrier, so the others stop waiting for it (rather than a
    timeout, which a busy machine could outlast)."""
    checked = threading.Barrier(count)
    original = RegistryService._check_semver

    def check_then_wait(self, session, manifest):
        original(self, session, manifest)
        checked.wait()

    monkeypatch.setattr(RegistryService, "_check_semver", check_then_wait)
    barrier = threading.Barrier(count)
    outcomes: list = [None] * count

    def one(i: int) -> None:
        barrier.wait()
        try:
            outcomes[i] = publish(i)
        except Exception as error:  # collected and checked below
            outcomes[i] = error
            checked.abort()  # if it never reached the check, the others must not wait for it

    threads = [threading.Thread(target=one, args=(i,)) for i in range(count)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return outcomes


def test_concurrent_publishes_of_one_version_store_exactly_one(registry_env, monkeypatch):
    env = registry_env
    folders = [env.agent(readme=f"# variant {i}\n") for i in range(6)]
    outcomes = _race(6, lambda i: open_registry().publish(folders[i]), monkeypatch)
    winners = [o for o in outcomes if not isinstance(o, Exception)]
    assert len(winners) == 1 and winners[0].created, outcomes
    losers = [o for o in outcomes if isinstance(o, Exception)]
    assert all(isinstance(o, Conflict) and "already published with other content" in o.message for o in losers)
    rows = env.service.agent("reach_test").versions
    assert [r.sha256 for r in rows] == [winners[0].sha256]


def test_concurrent_identical_publishes_all_succeed_once(registry_env, monkeypatch):
    folder = registry_env.agent()
    outcomes = _race(6, lambda i: open_registry().publish(folder), monkeypatch)
    assert not [o for o in outcomes if isinstance(o, Exception)], outcomes
    assert sum(o.created for o in outcomes) == 1
    assert len(registry_env.service.agent("reach_test").versions) == 1


def test_gc_collects_orphaned_blobs_and_temp_files(registry_env):
    env = registry_env
    kept = open_registry().publish(env.agent()).sha256
    orphan = env.data_dir / "blobs" / ("ab" * 32)
    temp = env.data_dir / "blobs" / ".tmp-killed-upload"
    orphan.write_bytes(b"left by a publish killed before its commit")
    temp.write_bytes(b"half an upload")
    result = env.cli("gc", "--grace", "0", "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["registry"] == sorted([orphan.name, temp.name])
    assert not orphan.exists() and not temp.exists() and (env.data_dir / "blobs" / kept).is_file()
