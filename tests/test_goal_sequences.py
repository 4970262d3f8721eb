"""Goal sequences in the stacking trial: `then` in trials files (validated, bounded), `Trial.goals`,
the report round trip, and `--shapes 'tower>table>back'` drawing a goal of each shape in turn."""
from __future__ import annotations

import pytest
import tomli_w

from agentpkg.manifests.errors import ConfigError, StackError
from agentpkg.runtime.goal_kinds import Declared, check_shapes
from agentpkg.runtime.tasks import get_task
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.tasks.stacking.trials import parse_shapes, random_trials, trials_from_file, trials_from_report

CUBES = [[0, 0], [1, 1], [2, 2]]
TOWER = [[1, 1, 0], [1, 1, 1], [1, 1, 2]]
TABLE = [[0, 0, 0], [0, 2, 0], [2, 0, 0]]


def write_trials(folder, **trial) -> str:
    path = folder / "trials.toml"
    path.write_text(tomli_w.dumps({"trial": [{"cubes": CUBES, **trial}]}))
    return str(path)


def test_a_trials_file_sequence_gives_every_phases_goal_in_order(tmp_path):
    trial, = trials_from_file(write_trials(tmp_path, goal_cells=TOWER, then=[TABLE, TOWER]))
    assert trial.goals == (((1, 1, 0), (1, 1, 1), (1, 1, 2)), ((0, 0, 0), (0, 2, 0), (2, 0, 0)),
                           ((1, 1, 0), (1, 1, 1), (1, 1, 2)))
    assert trial.shapes == ("tower", "table", "tower") and trial.shape == "tower" and trial.goal == (1, 1)
    shorthand, = trials_from_file(write_trials(tmp_path, goal=[1, 1], then=[TABLE]))
    assert shorthand.goals == trial.goals[:2]


def test_a_single_goal_trial_is_as_before():
    trial = Trial(cubes=((0, 0), (1, 1), (2, 2)), goal=(0, 1))
    assert trial.then == () and trial.goals == (trial.goal_cells,) and trial.shapes == ("tower",)
    assert trial.to_dict() == {"cubes": [[0, 0], [1, 1], [2, 2]], "goal": [0, 1],
                               "goal_cells": [[0, 1, 0], [0, 1, 1], [0, 1, 2]], "shape": "tower"}


@pytest.mark.parametrize("then, message", [
    ([[[0, 0, 0], [0, 1, 1], [0, 2, 0]]], r"then\[0\]: goal cell \[0, 1, 1\] floats: a goal cell above the table"),
    ([TABLE, [[0, 0, 0], [0, 0, 0], [0, 2, 0]]], r"then\[1\] \[\[0, 0, 0\], \[0, 0, 0\], \[0, 2, 0\]\] must be three "
                                                 "distinct cells"),
    ([[[0, 0, 0], [0, 3, 0], [0, 2, 0]]], r"then\[0\]: goal cell \[0, 3, 0\] is outside the 3x3x3 grid"),
    ([[[1, 1, 2], [1, 1, 0], [1, 1, 1]]], r"then\[0\] \[\[1, 1, 0\], \[1, 1, 1\], \[1, 1, 2\]\] is the goal before "
                                          "it: each phase's goal must differ from the one before"),
    ([TABLE, TABLE], r"then\[1\] .* is the goal before it"),
    ([TABLE, TOWER] * 4, r"trial\[0\]\.then: 8 goals in `then`, over the limit of 7 a trial may hold \(at most 8 "
                         r"phases in all\)"),
    ([[[0, 0, 0], [1, 1, 0]]], r"trial\[0\]\.then\[0\]: List should have at least 3 items"),
])
def test_bad_sequences_in_a_trials_file_are_explained(tmp_path, then, message):
    path = write_trials(tmp_path, goal_cells=TOWER, then=then)
    with pytest.raises(StackError, match=message) as caught:
        trials_from_file(path)
    assert path in str(caught.value) and "trial[0]" in str(caught.value)


@pytest.mark.parametrize("then, message", [
    ([((0, 0, 0), (0, 1, 1), (0, 2, 0))], r"then\[0\]: goal cell \[0, 1, 1\] floats"),
    ([((1, 1, 0), (1, 1, 1), (1, 1, 2))], r"then\[0\]: goal \[\[1, 1, 0\], \[1, 1, 1\], \[1, 1, 2\]\] is the goal "
                                          "before it"),
    ([tuple(map(tuple, TABLE)), tuple(map(tuple, TOWER))] * 4, "a trial has at most 8 goals"),
])
def test_a_trial_object_refuses_the_same_sequences(then, message):
    with pytest.raises(ValueError, match=message):
        Trial(cubes=((0, 0), (1, 1), (2, 2)), goal=(1, 1), then=tuple(then))


def test_a_sequence_round_trips_through_the_report():
    trial = Trial(cubes=((0, 0), (1, 1), (2, 2)), goal=(1, 1),
                  then=(tuple(map(tuple, TABLE)), tuple(map(tuple, TOWER))))  # type: ignore[arg-type]
    data = trial.to_dict()
    assert data["then"] == [TABLE, TOWER] and data["shapes"] == "tower>table>tower"
    assert get_task("stacking").trial_from_dict(data) == trial
    assert trials_from_report({"episodes": [{"trial": data, "success": True}]}, "report.json") == [trial]


def test_shape_sequences_draw_a_goal_of_each_shape_each_unlike_the_one_before():
    shapes = parse_shapes("tower>table>back, table>tower>table>back,column")
    assert shapes == ("tower>table>back", "table>tower>table>back", "column")
    trials = random_trials(300, seed=5, shapes=shapes)
    assert random_trials(300, seed=5, shapes=shapes) == trials
    seen = set()
    for t in trials:
        seen.add(">".join(t.shapes))
        assert grid.state_from_options({"cubes": [list(c) for c in t.cubes], "goal_cells": t.goal_cells}) \
            and tuple((*c, 0) for c in t.cubes) != t.goal_cells
        assert all(a != b for a, b in zip(t.goals, t.goals[1:]))
        if len(t.goals) > 1:
            assert t.goals[-1] == t.goals[0]  # back
    assert seen == {"tower>table>tower", "table>tower>table>table", "column"}


def test_plain_shapes_draw_the_same_trials_as_ever():
    trials = random_trials(40, seed=3, shapes=parse_shapes("tower,column"))
    assert {t.shape for t in trials} == {"tower", "column"} and all(t.then == () for t in trials)


@pytest.mark.parametrize("text, message", [
    ("tower>tabel>back", r"--shapes: unknown goal shape 'tabel' \(did you mean 'table'\?\); known: tower, column, "
                         r"table, back \(in 'tower>tabel>back'\)"),
    ("tower>", "--shapes: unknown goal shape ''"),
    ("back>tower", "`back` repeats the sequence's first goal, so it comes third or later"),
    ("tower>back", "`back` repeats the sequence's first goal, so it comes third or later"),
    (">".join(["tower", "table"] * 5), "--shapes: 'tower>table>tower>table>tower>table>tower>table>tower>table' "
                                       "has 10 phases; a sequence has at most 8"),
    (" , ", "--shapes: name at least one goal shape"),
])
def test_bad_shape_sequences_are_explained(text, message):
    with pytest.raises(ConfigError, match=message):
        parse_shapes(text)


def test_a_sequence_names_every_phases_kind_to_the_stacks_declarations():
    towers_only = [Declared("high", "high_stacking", "1.0.0", ("tower",))]
    check_shapes(("tower>tower>back",), towers_only)
    with pytest.raises(ConfigError) as caught:
        check_shapes(("tower>table>back",), towers_only)
    assert "--shapes table: high (high_stacking 1.0.0) solves tower goals only" in str(caught.value.problems)
