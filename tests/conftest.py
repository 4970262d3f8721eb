"""Shared fixtures: an isolated AGENTPKG_HOME per test, and a ready agent folder."""
from __future__ import annotations

import pytest

from tests.factory import write_agent, write_high_agent

# registry_env (embedded and http), http_env, small_limit_env: real registries for any test module
pytest_plugins = ["tests.registry_fixtures", "tests.ros2_env"]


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


@pytest.fixture
def published_high(tmp_path):
    """high_test 1.0.0 in the embedded registry of this test's AGENTPKG_HOME (for `GRID_STACK`)."""
    from agentpkg.client.registry import open_registry

    with open_registry() as registry:
        registry.publish(write_high_agent(tmp_path / "high_test"))
    return tmp_path
