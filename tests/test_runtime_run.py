"""`runtime lock` and `runtime run` on the grid world: the report format, trials and the lock file."""
from __future__ import annotations

import json

import pytest
import tomli_w
from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import IntegrityError, StackError
from agentpkg.runtime import session
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.lock import lock_path, read_lock
from agentpkg.runtime.trials import random_trials, trials_from_file
from tests.factory import high_manifest_dict, write_high_agent
from tests.test_runtime_checks import stack, write_stack

_register()
runner = CliRunner()

EPISODE_KEYS = {"index", "trial", "success", "high_steps", "sim_time_s", "wall_time_s", "failure"}
SUMMARY_KEYS = {"episodes", "successes", "success_rate", "sim_time_s", "wall_time_s", "real_time_factor"}


def publish_high(tmp_path, version="1.0.0"):
    with open_registry() as registry:
        return registry.publish(write_high_agent(tmp_path / f"high_{version}", high_manifest_dict(version=version)))


def test_planner_stack_solves_its_trials_and_writes_the_report(tmp_path):
    trials = tmp_path / "trials.toml"
    trials.write_text(tomli_w.dumps({"trial": [{"cubes": [[0, 0], [1, 0], [2, 1]], "goal": [1, 1]},
                                               {"cubes": [[0, 2], [2, 2], [2, 0]], "goal": [0, 0]}]}))
    report = tmp_path / "report.json"
    result = runner.invoke(app, ["run", "examples/grid_planner_stack.toml", "--trials", str(trials),
                                 "--report", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert set(data) >= {"stack", "lock", "episodes", "summary"}
    assert set(data["summary"]) == SUMMARY_KEYS and data["summary"]["success_rate"] == 1.0
    first = data["episodes"][0]
    assert set(first) == EPISODE_KEYS
    assert first["trial"] == {"cubes": [[0, 0], [1, 0], [2, 1]], "goal": [1, 1],
                              "goal_cells": [[1, 1, 0], [1, 1, 1], [1, 1, 2]], "shape": "tower"}
    assert first["success"] is True and first["failure"] is None and first["high_steps"] > 0


def test_a_failing_agent_ends_with_a_reason(tmp_path):
    publish_high(tmp_path)
    path = write_stack(tmp_path, stack())
    result = runner.invoke(app, ["run", str(path), "--episodes", "2", "--seed", "3", "--json"])
    data = json.loads(result.stdout)
    failed = sum(not e["success"] for e in data["episodes"])
    assert result.exit_code == (1 if failed else 0), result.output
    assert data["lock"] == {"high_test": {"version": "1.0.0", "sha256": data["lock"]["high_test"]["sha256"]}}
    assert all(e["failure"] == "episode step limit 50 reached without filling the goal cells"
               for e in data["episodes"] if not e["success"])


def test_random_trials_are_reproducible_and_valid():
    assert random_trials(20, seed=5) == random_trials(20, seed=5)
    for trial in random_trials(50, seed=1):
        assert len(set(trial.cubes)) == 3


def test_bad_trials_file_is_explained(tmp_path):
    path = tmp_path / "trials.toml"
    path.write_text(tomli_w.dumps({"trial": [{"cubes": [[0, 0], [0, 0], [3, 1]], "goal": [1, 1]}]}))
    with pytest.raises(StackError) as caught:
        trials_from_file(path)
    assert "trial[0]" in str(caught.value) and "outside the 3x3 table" in str(caught.value)


def test_lock_round_trip_pins_the_version(tmp_path):
    publish_high(tmp_path, "1.0.0")
    path = write_stack(tmp_path, stack())
    result = runner.invoke(app, ["lock", str(path)])
    assert result.exit_code == 0, result.output
    lock = read_lock(lock_path(path))
    assert lock.agents["high"].version == "1.0.0" and lock.agents["high"].requirement == "high_test@^1"
    publish_high(tmp_path, "1.1.0")
    loaded = session.load(path)
    assert loaded.used_lock and loaded.agents["high"].version == "1.0.0"
    # a changed stack makes the lock stale: the newest match is used again
    path.write_text(path.read_text() + "\n# edited\n")
    loaded = session.load(path)
    assert not loaded.used_lock and loaded.agents["high"].version == "1.1.0"


def test_lock_with_a_different_digest_is_refused(tmp_path):
    publish_high(tmp_path)
    path = write_stack(tmp_path, stack())
    runner.invoke(app, ["lock", str(path)])
    text = lock_path(path).read_text()
    sha = read_lock(lock_path(path)).agents["high"].sha256
    lock_path(path).write_text(text.replace(sha, "0" * 64))
    with pytest.raises(IntegrityError, match=r"pins 000000000000"):
        session.load(path)


def test_realtime_paces_simulated_time_to_the_wall_clock(tmp_path):
    """Not a speed test: with --realtime a run can never be faster than the time it simulates."""
    text = open("examples/grid_planner_stack.toml").read().replace("physics_hz = 1.0", "physics_hz = 40.0")
    path = tmp_path / "grid40.toml"
    path.write_text(text)
    result = runner.invoke(app, ["run", str(path), "--episodes", "1", "--realtime", "--json"])
    assert result.exit_code == 0, result.output
    episode = json.loads(result.output)["episodes"][0]
    assert episode["success"] and episode["wall_time_s"] >= episode["sim_time_s"]
