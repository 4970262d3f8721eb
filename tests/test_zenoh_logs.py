"""Zenoh runs leave no `agentpkg-<stack>-*` log folder behind, unless a node failed (then it is named)."""
from __future__ import annotations

import os
import signal
import tempfile
from pathlib import Path

import pytest

from agentpkg.manifests.errors import RuntimeFailure
from agentpkg.runtime import session
from agentpkg.runtime.cli.run import run_loaded
from agentpkg.runtime.transport.coordinator import zenoh_coordinator
from agentpkg.runtime.trials import episodes, random_trials

GRID = Path(__file__).resolve().parent.parent / "examples" / "grid_planner_stack.toml"


@pytest.fixture
def temp_root(tmp_path, monkeypatch):
    """mkdtemp's folder for this test only, so other runs on the machine do not count."""
    root = tmp_path / "tmp"
    root.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(root))
    return root


def test_a_clean_zenoh_run_removes_its_log_folder(temp_root):
    report = run_loaded(session.load(GRID), random_trials(1, seed=4), seed=0, show_progress=False, transport="zenoh")
    assert report["summary"]["episodes"] == 1
    assert list(temp_root.glob("agentpkg-*")) == []


def test_an_interrupted_zenoh_run_removes_its_log_folder(temp_root):
    with pytest.raises(KeyboardInterrupt):
        with zenoh_coordinator(session.load(GRID)) as coordinator:
            assert coordinator.logdir is not None and coordinator.logdir.parent == temp_root
            raise KeyboardInterrupt
    assert list(temp_root.glob("agentpkg-*")) == []


def test_a_failed_node_keeps_the_log_folder_and_the_error_names_it(temp_root):
    with pytest.raises(RuntimeFailure) as caught:
        with zenoh_coordinator(session.load(GRID)) as coordinator:
            high = coordinator.children["high"].pid

            def strike(tick: int) -> None:
                if tick == 2:
                    os.kill(high, signal.SIGKILL)

            coordinator.run_episode(episodes(random_trials(1, seed=1), seed=0)[0], on_tick=strike)
    kept = list(temp_root.glob("agentpkg-grid_planner_stack-*"))
    assert len(kept) == 1 and (kept[0] / "high.log").is_file()
    assert caught.value.hint == f"Node logs: {kept[0]}"
