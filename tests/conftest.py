"""Shared fixtures: an isolated AGENTPKG_HOME per test, and a ready agent folder."""
from __future__ import annotations

import pytest

from tests.factory import write_agent

# registry_env (embedded and http), http_env, small_limit_env: real registries for any test module
pytest_plugins = ["tests.registry_fixtures"]


@pytest.fixture(autouse=True)
def isolated_home(tmp_path, monkeypatch):
    """Every test gets its own AGENTPKG_HOME (store, cache, embedded registry)."""
    home = tmp_path / "agentpkg_home"
    monkeypatch.setenv("AGENTPKG_HOME", str(home))
    monkeypatch.delenv("AGENTPKG_REGISTRY", raising=False)
    monkeypatch.delenv("AGENTPKG_TOKEN", raising=False)
    monkeypatch.delenv("AGENTPKG_DEBUG", raising=False)
    return home


@pytest.fixture
def agent_dir(tmp_path):
    return write_agent(tmp_path / "reach_test")
