"""Installing without a registry: `--offline` / AGENTPKG_OFFLINE=1, or the registry unreachable.

Offline, install resolves from the store and the cache only; a range never picks a version that
was yanked when it was installed or fetched, an exact pin whose verified archive is cached installs
from the cache, and stderr says what happened. An exact pin of a yanked version warns with the reason.
"""
from __future__ import annotations

import json
import shutil

import pytest

from agentpkg.client.registry import open_registry
from agentpkg.client.store import installed_path
from agentpkg.manifests.errors import IntegrityError, NotFound, RegistryUnavailable
from tests.registry_fixtures import free_port


@pytest.fixture
def published(registry_env):
    """reach_test 1.0.0 and 1.1.0, with 1.1.0 yanked."""
    with registry_env.open() as registry:
        registry.publish(registry_env.agent(version="1.0.0"))
        registry.publish(registry_env.agent(version="1.1.0"))
        registry.yank("reach_test", "1.1.0", "wrong joint limits")
    return registry_env


def stop_registry(env) -> str:
    """Points the client at a loopback port where nothing listens: the registry is unreachable."""
    url = f"http://127.0.0.1:{free_port()}"
    env.monkeypatch.setenv("AGENTPKG_REGISTRY", url)
    return url


def test_exact_pin_of_a_yanked_version_warns_with_the_reason(published):
    result = published.cli("install", "reach_test@1.1.0")
    assert result.exit_code == 0, result.output
    assert "warning: reach_test 1.1.0 is yanked: wrong joint limits (installed because it is pinned exactly)" \
        in result.stderr
    assert "installed reach_test 1.1.0" in result.stdout and "warning" not in result.stdout


def test_unreachable_registry_range_never_picks_an_installed_yanked_version(published):
    for pin in ("reach_test@1.0.0", "reach_test@1.1.0"):
        assert published.cli("install", pin).exit_code == 0
    stop_registry(published)
    result = published.cli("install", "reach_test@^1")
    assert result.exit_code == 0, result.output
    assert "registry unreachable: using the installed reach_test 1.0.0" in result.stderr
    assert "installed reach_test 1.0.0" in result.stdout


def test_unreachable_registry_and_only_a_yanked_install_is_refused(published):
    with published.open() as registry:
        registry.install("reach_test@1.1.0")
    url = stop_registry(published)
    with pytest.raises(RegistryUnavailable) as caught, open_registry() as registry:
        registry.install("reach_test@^1")
    assert f"cannot reach the registry at {url}" in caught.value.message
    assert "No installed or cached version of reach_test matches '^1' to use instead" in caught.value.hint


def test_exact_pin_installs_from_the_cache_when_the_registry_is_unreachable(published, isolated_home):
    with published.open() as registry:
        first = registry.install("reach_test@1.0.0")
    shutil.rmtree(isolated_home / "agents")  # only the cache has it now
    stop_registry(published)
    result = published.cli("install", "reach_test@1.0.0")
    assert result.exit_code == 0, result.output
    assert "registry unreachable: installed reach_test 1.0.0 from the cache" in result.stderr
    assert (first.path / "policy.onnx").is_file()
    assert installed_path("reach_test", "1.0.0").samefile(first.path)


@pytest.mark.parametrize("how", ["flag", "environment"])
def test_offline_never_opens_a_registry(published, isolated_home, how, monkeypatch):
    with published.open() as registry:
        registry.install("reach_test@1.0.0")
        registry.install("reach_test@1.1.0")
    shutil.rmtree(isolated_home / "agents")
    monkeypatch.setenv("AGENTPKG_REGISTRY", str(published.tmp / "no_such_registry"))
    args = ["install", "reach_test@^1", "reach_test@1.1.0"]
    if how == "flag":
        args.append("--offline")
    else:
        monkeypatch.setenv("AGENTPKG_OFFLINE", "1")
    result = published.cli(*args)
    assert result.exit_code == 0, result.output
    # the cached 1.1.0 was yanked when fetched: the range takes 1.0.0, the exact pin takes 1.1.0 and warns
    assert "offline: installed reach_test 1.0.0 from the cache" in result.stderr
    assert "offline: installed reach_test 1.1.0 from the cache" in result.stderr
    assert "warning: reach_test 1.1.0 is yanked: wrong joint limits" in result.stderr
    assert "registry: the store and the cache (offline)" in result.stdout
    assert not (published.tmp / "no_such_registry").exists()


def test_offline_with_nothing_local_is_not_found(registry_env):
    result = registry_env.cli("install", "reach_test@^1", "--offline")
    assert isinstance(result.exception, NotFound)
    assert str(result.exception).startswith("offline: no installed or cached version of reach_test matches '^1'; "
                                            "ranges never pick yanked versions")


def test_offline_commands_other_than_install_say_they_need_the_registry(registry_env, monkeypatch):
    monkeypatch.setenv("AGENTPKG_OFFLINE", "1")
    result = registry_env.cli("search")
    assert str(result.exception).startswith("search needs the registry, and agentpkg is offline "
                                            "(--offline / AGENTPKG_OFFLINE)")


def test_a_cache_record_is_validated_before_it_is_trusted(published, isolated_home):
    with published.open() as registry:
        installed = registry.install("reach_test@1.0.0")
    shutil.rmtree(isolated_home / "agents")
    record = isolated_home / "cache" / f"{installed.sha256}.json"
    lie = {**json.loads(record.read_text()), "version": "1.2.0"}
    record.write_text(json.dumps(lie))
    with pytest.raises(IntegrityError) as caught, open_registry(offline=True) as registry:
        registry.install("reach_test@1.2.0")  # the record lies about what the archive holds
    assert caught.value.message == "the archive for reach_test 1.2.0 holds reach_test 1.0.0; refused"
    assert installed_path("reach_test", "1.2.0") is None

    for bad in ("{not json", json.dumps({**lie, "name": "../../etc"}), json.dumps({**lie, "sha256": "0" * 64})):
        record.write_text(bad)
        with pytest.raises(NotFound), open_registry(offline=True) as registry:
            registry.install("reach_test@1.2.0")
    assert not (isolated_home / "agents").exists()


def test_a_yank_seen_after_install_is_remembered_offline(registry_env, isolated_home):
    env = registry_env
    with env.open() as registry:
        registry.publish(env.agent(version="1.0.0"))
        registry.install("reach_test@^1")
        registry.yank("reach_test", "1.0.0", "bad gains")
        registry.install("reach_test@1.0.0")  # already installed: the registry's yank is noted in store and cache
    with pytest.raises(NotFound), open_registry(offline=True) as registry:
        registry.install("reach_test@^1")  # the store's marker says yanked
    shutil.rmtree(isolated_home / "agents")
    with pytest.raises(NotFound) as caught, open_registry(offline=True) as registry:
        registry.install("reach_test@^1")  # and so does the cache's record
    assert "ranges never pick yanked versions" in caught.value.message
