"""Arrange trials: `goal_cells` in trials files (validated, `goal` the tower shorthand), random
trials of every shape, and the grid-world arrange stack through `runtime run` (report and table)."""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
import tomli_w
from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import ConfigError, StackError
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.trials import random_trials, trials_from_file
from tests.hostile import refused

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
ARRANGE_SHIPPED = (ROOT / "agents" / "high_arrange" / "policy.onnx").is_file()
_register()
runner = CliRunner()
CUBES = [[0, 0], [1, 1], [2, 2]]


def test_the_example_trials_file_has_goals_of_every_shape():
    trials = trials_from_file(EXAMPLES / "arrange_trials.toml")
    assert Counter(t.shape for t in trials) == {"tower": 2, "column": 2, "table": 2}
    shorthand, spelt = trials[0], Trial(cubes=trials[0].cubes, goal_cells=((1, 1, 0), (1, 1, 1), (1, 1, 2)))
    assert shorthand == spelt and shorthand.goal == (1, 1)
    assert trials[2].goal_cells == ((0, 1, 0), (2, 2, 0), (2, 2, 1)) and trials[2].goal is None


@pytest.mark.parametrize("trial, message", [
    ({"goal": [0, 0], "goal_cells": [[0, 0, 0], [0, 0, 1], [0, 0, 2]]}, "a trial needs exactly one of goal_cells"),
    ({}, "a trial needs exactly one of goal_cells"),
    ({"goal_cells": [[0, 0, 0], [0, 1, 1], [0, 2, 0]]}, r"goal cell \[0, 1, 1\] floats: a goal cell above the table"),
    ({"goal_cells": [[0, 0, 0], [0, 0, 0], [0, 2, 0]]}, "must be three distinct cells"),
    ({"goal_cells": [[0, 0, 0], [0, 3, 0], [0, 2, 0]]}, r"goal cell \[0, 3, 0\] is outside the 3x3x3 grid"),
    ({"goal_cells": [[0, 0, 0], [1, 1, 0], [2, 2, 0]]}, "are where the cubes start: the trial would be solved"),
    ({"goal_cells": [[0, 0, 0], [1, 1, 0]]}, r"trial\[0\]\.goal_cells: List should have at least 3 items"),
])
def test_bad_goal_cells_are_explained(tmp_path, trial, message):
    path = tmp_path / "trials.toml"
    path.write_text(tomli_w.dumps({"trial": [{"cubes": CUBES, **trial}]}))
    with pytest.raises(StackError, match=message) as caught:
        trials_from_file(path)
    assert str(path) in str(caught.value) and "trial[0]" in str(caught.value)


@pytest.mark.parametrize("goal_cells, message", [
    ([[0, 0, 0]] * 20_000, r"trial\[0\]\.goal_cells: List should have at most 3 items"),
    ([[0, 0, 10**30], [0, 1, 0], [0, 2, 0]], r"trial\[0\]\.goal_cells\[0\]\[2\]"),
    ([[0, 0, float("nan")], [0, 1, 0], [0, 2, 0]], r"trial\[0\]\.goal_cells\[0\]\[2\]"),
])
def test_hostile_goal_cells_are_refused_cleanly(tmp_path, goal_cells, message):
    path = tmp_path / "trials.toml"
    path.write_text(tomli_w.dumps({"trial": [{"cubes": CUBES, "goal_cells": goal_cells}]}))
    refused(lambda: trials_from_file(path), StackError, message)


def test_random_trials_draw_every_shape_about_equally_and_never_a_solved_start():
    trials = random_trials(600, seed=3)
    assert random_trials(600, seed=3) == trials
    shapes = Counter(t.shape for t in trials)
    assert set(shapes) == {"tower", "column", "table"} and min(shapes.values()) > 150
    for t in trials:
        state = grid.state_from_options(t.to_dict())
        assert len(set(t.cubes)) == 3 and not grid.is_success(state)
    assert {t.shape for t in random_trials(20, seed=1, shapes=("tower",))} == {"tower"}


def grid_arrange_stack(folder: Path) -> Path:
    text = (EXAMPLES / "grid_arrange_stack.toml").read_text()
    if ARRANGE_SHIPPED:
        with open_registry() as registry:
            registry.publish(ROOT / "agents" / "high_arrange")
    else:  # the planner in the learned agent's place, same ports, until high_arrange ships
        text = text.replace('agent = "high_arrange@^1"', 'logic = "planner"')
    path = folder / "grid_arrange_stack.toml"
    path.write_text(text)
    return path


def test_grid_arrange_stack_solves_the_example_trials_and_reports_goal_cells_and_shape(tmp_path):
    report = tmp_path / "report.json"
    result = runner.invoke(app, ["run", str(grid_arrange_stack(tmp_path)), "--trials",
                                 str(EXAMPLES / "arrange_trials.toml"), "--report", str(report)])
    assert result.exit_code == 0, result.output
    assert "goal cells" in result.output and "column" in result.output
    data = json.loads(report.read_text())
    assert data["summary"]["success_rate"] == 1.0
    third = data["episodes"][2]["trial"]
    assert third == {"cubes": [[0, 0], [1, 1], [2, 2]], "goal_cells": [[0, 1, 0], [2, 2, 0], [2, 2, 1]],
                     "shape": "column"}


def test_run_episodes_draws_goals_of_every_shape(tmp_path):
    result = runner.invoke(app, ["run", str(grid_arrange_stack(tmp_path)), "--episodes", "9", "--seed", "2", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert {e["trial"]["shape"] for e in data["episodes"]} == {"tower", "column", "table"}
    assert data["summary"]["success_rate"] == 1.0


def test_run_shapes_narrows_the_drawn_goals_and_refuses_an_unknown_shape(tmp_path):
    stack = grid_arrange_stack(tmp_path)
    result = runner.invoke(app, ["run", str(stack), "--episodes", "6", "--shapes", "tower", "--json"])
    assert result.exit_code == 0, result.output
    assert {e["trial"]["shape"] for e in json.loads(result.stdout)["episodes"]} == {"tower"}
    refused = runner.invoke(app, ["run", str(stack), "--episodes", "2", "--shapes", "tower,colum"])
    assert refused.exit_code == 1 and isinstance(refused.exception, ConfigError)
    assert str(refused.exception) == ("--shapes: unknown goal shape 'colum' (did you mean 'column'?); "
                                      "known: tower, column, table")
