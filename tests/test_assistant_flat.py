"""The flat assistant stack in PyBullet: a task sequencer drives the arrange stack through a goal
sequence (`tower>table>back`), and the world's `goal_cells` feeds perception in a stack without one.

Real physics (DIRECT), the shipped reach agents from the embedded registry, the planner as the high
level (tests/data/assistant_flat_panda.toml says why not the arrange DQN).
"""
from __future__ import annotations

import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.runtime import session
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.trials import episodes, parse_shapes, random_trials

ROOT = Path(__file__).resolve().parent.parent
FLAT = ROOT / "tests" / "data" / "assistant_flat_panda.toml"
_register()


@pytest.fixture
def reach_agent():
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "low_reach_panda")


def test_the_flat_assistant_builds_every_phase_of_tower_table_back_in_order(reach_agent):
    loaded = session.load(FLAT)
    session.check(loaded)
    trials = random_trials(2, seed=0, shapes=parse_shapes("tower>table>back"))
    try:
        for episode in episodes(trials, seed=0):
            result = Scheduler(loaded.built).run_episode(episode)
            assert result.success, (result.trial, result.failure)
            assert result.trial["shapes"] == "tower>table>tower"
            # every phase took decisions: the tower (>= 8 actions), then moving its top two, then back
            assert result.high_steps >= 20
    finally:
        loaded.built.close()


def test_the_worlds_goal_feeds_perception_alone_and_the_judge_waits_for_every_phase(reach_agent, tmp_path):
    text = FLAT.read_text().replace("time_limit_s = 120.0", "time_limit_s = 40.0")
    text = text.replace('from = "sequencer.goal_cells"', 'from = "world.goal_cells"')
    head, _, tail = text.partition("[nodes.sequencer]")
    # no sequencer: its node and the wire that read perception.done go
    text = head + "[nodes.high]" + tail.partition("[nodes.high]")[2]
    text = text.replace('[[wires]]\nfrom = "perception.done"\nto = "sequencer.done"\n', "")
    path = tmp_path / "wired_goal.toml"
    path.write_text(text)
    loaded = session.load(path)
    session.check(loaded)
    tower = ((0, 1, 0), (0, 1, 1), (0, 1, 2))
    column = ((0, 0, 0), (0, 0, 1), (0, 2, 0))
    cubes = ((0, 0), (0, 1), (0, 2))
    try:
        alone, sequence = (Scheduler(loaded.built).run_episode(e) for e in episodes(
            [Trial(cubes=cubes, goal_cells=column), Trial(cubes=cubes, goal_cells=column, then=(tower,))], seed=0))
    finally:
        loaded.built.close()
    assert alone.success, alone.failure
    # perception keeps the first goal, so the second phase never comes: the judge says which
    assert not sequence.success and sequence.failure == "phase 2 of 2 (tower) not done: episode time limit 40 s"


def test_the_command_docs_tasks_md_shows_for_the_flat_assistant_runs(reach_agent, monkeypatch):
    text = (ROOT / "docs" / "tasks.md").read_text()
    section = text[text.index("## Goal sequences"):text.index("## Reuse")]
    commands = [line.strip().removeprefix("$ ") for line in section.splitlines() if line.strip().startswith("$ ")]
    assert commands == ["runtime run tests/data/assistant_flat_panda.toml --episodes 1 --shapes 'tower>table>back'"]
    monkeypatch.chdir(ROOT)
    result = CliRunner().invoke(app, shlex.split(commands[0])[1:])
    assert result.exit_code == 0, result.output  # a failed episode exits 1
    assert "assistant_flat_panda: 1/1 succeeded" in " ".join(result.output.split())  # the table wraps at 80
