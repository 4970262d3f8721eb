"""The grid world's rules, its observation convention, reset options and the Gymnasium contract."""
from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.grid import GRASP, RELEASE, STAY, GridState, move_index, transition


def state(cubes, ee, held=-1, goal=(2, 2)) -> GridState:
    return GridState(cubes=tuple(cubes), ee=ee, held=held, goal_cells=grid.goal_of(goal))


def test_env_passes_gymnasium_check_env():
    check_env(grid.GridStackEnv(), skip_render_check=True)


def test_action_indices_follow_the_documented_formula():
    labels = grid.action_labels()
    assert len(labels) == 29 and labels[0] == "grasp" and labels[1] == "release"
    assert move_index(0, 0, 0) == STAY == 15 and labels[15] == "move(0,0,0)"
    assert move_index(-1, -1, -1) == 2 and move_index(1, 1, 1) == 28
    assert labels[move_index(1, 0, -1)] == "move(1,0,-1)"


def test_there_are_756_distinct_standard_starts_with_the_ee_at_home():
    starts = grid.standard_starts()
    assert len(starts) == 756
    assert len({str(s) for s in starts}) == 756
    assert all(s["ee"] == [1, 1, 2] for s in starts)


def test_move_outside_the_grid_is_a_noop():
    s = state([(0, 0, 0), (0, 1, 0), (0, 2, 0)], ee=(0, 0, 2))
    nxt, reward, done, info = transition(s, move_index(-1, 0, 0))
    assert nxt == s and info["event"] == "noop" and reward == grid.STEP_COST and not done


def test_empty_ee_moves_freely_into_cube_cells():
    s = state([(0, 0, 0), (0, 1, 0), (0, 2, 0)], ee=(1, 1, 1))
    nxt, _, _, info = transition(s, move_index(-1, -1, -1))
    assert nxt.ee == (0, 0, 0) and info["event"] == "move" and nxt.cubes == s.cubes


def test_held_cube_moves_with_the_ee():
    s = state([(0, 0, 0), (0, 1, 0), (1, 1, 1)], ee=(1, 1, 1), held=2)
    nxt, _, _, _ = transition(s, move_index(1, 1, 0))
    assert nxt.ee == (2, 2, 1) and nxt.cubes[2] == (2, 2, 1) and nxt.held == 2


def test_holding_a_move_into_another_cube_is_blocked():
    s = state([(0, 0, 0), (0, 1, 0), (1, 1, 0)], ee=(1, 1, 0), held=2)
    nxt, _, _, info = transition(s, move_index(-1, 0, 0))
    assert nxt == s and info["event"] == "noop"


def test_grasp_picks_the_top_cube_under_the_ee():
    s = state([(0, 0, 0), (0, 0, 1), (2, 2, 0)], ee=(0, 0, 1))
    nxt, _, _, info = transition(s, GRASP)
    assert nxt.held == 1 and info["event"] == "grasp"


def test_grasp_of_a_cube_with_another_on_top_is_a_noop():
    s = state([(0, 0, 0), (0, 0, 1), (2, 2, 0)], ee=(0, 0, 0))
    assert transition(s, GRASP)[3]["event"] == "noop"


def test_grasp_off_a_cube_or_while_holding_is_a_noop():
    off = state([(0, 0, 0), (0, 1, 0), (2, 2, 0)], ee=(1, 1, 0))
    assert transition(off, GRASP)[0] == off
    holding = state([(0, 0, 0), (0, 1, 0), (1, 1, 0)], ee=(1, 1, 0), held=2)
    assert transition(holding, GRASP)[3]["event"] == "noop"


def test_release_in_the_air_falls_to_the_lowest_free_cell_and_is_penalised():
    s = state([(0, 0, 0), (0, 1, 0), (1, 1, 2)], ee=(1, 1, 2), held=2, goal=(2, 2))
    nxt, reward, _, info = transition(s, RELEASE)
    assert nxt.cubes[2] == (1, 1, 0) and nxt.held == -1 and info["event"] == "air_release"
    assert reward == pytest.approx(grid.STEP_COST + grid.AIR_PENALTY)


def test_release_onto_a_cube_rests_there_without_penalty():
    s = state([(0, 0, 0), (0, 1, 0), (0, 0, 1)], ee=(0, 0, 1), held=2, goal=(1, 1))
    nxt, reward, _, info = transition(s, RELEASE)
    assert nxt.cubes[2] == (0, 0, 1) and info["event"] == "release" and reward == grid.STEP_COST


def test_empty_release_is_a_noop():
    s = state([(0, 0, 0), (0, 1, 0), (0, 2, 0)], ee=(1, 1, 2))
    assert transition(s, RELEASE)[3]["event"] == "noop"


def test_placing_in_the_goal_tower_earns_the_bonus_and_lifting_it_out_gives_it_back():
    s = state([(2, 2, 0), (0, 1, 0), (0, 0, 0)], ee=(2, 2, 1), held=1, goal=(2, 2))
    placed, reward, _, info = transition(s, RELEASE)
    assert info["placed"] == 1 and reward == pytest.approx(grid.STEP_COST + grid.PLACE_BONUS)
    lifted, reward, _, info = transition(placed, GRASP)
    assert info["placed"] == -1 and reward == pytest.approx(grid.STEP_COST - grid.PLACE_BONUS)


def test_success_needs_the_full_tower_and_an_empty_ee():
    s = state([(2, 2, 0), (2, 2, 1), (2, 2, 2)], ee=(2, 2, 2), held=2, goal=(2, 2))
    assert not grid.is_success(s)
    nxt, reward, done, _ = transition(s, RELEASE)
    assert done and grid.is_success(nxt)
    assert reward == pytest.approx(grid.STEP_COST + grid.PLACE_BONUS + grid.SUCCESS_BONUS)


def test_observation_leaves_the_held_cube_out_of_the_cubes_grid():
    holding = grid.build_observation([(0, 0, 0), (0, 1, 0), (1, 1, 1)], (1, 1, 1), 2, (2, 2))
    released = grid.build_observation([(0, 0, 0), (0, 1, 0), (1, 1, 1)], (1, 1, 1), -1, (2, 2))
    assert holding.shape == (3, 3, 3, 3) and holding.dtype == np.float32
    assert holding[0].sum() == 2 and released[0].sum() == 3
    assert holding[1, 1, 1, 1] == 1 and holding[1].sum() == 1
    assert holding[2, 2, 2].tolist() == [1, 1, 1] and holding[2].sum() == 3


def test_reset_replays_an_explicit_start():
    env = grid.GridStackEnv()
    obs, info = env.reset(options={"cubes": [[0, 0], [0, 0, 1], [2, 1]], "goal": [1, 2], "ee": [2, 2, 0]})
    assert info["state"].cubes == ((0, 0, 0), (0, 0, 1), (2, 1, 0))
    assert obs[1, 2, 2, 0] == 1 and obs[2, 1, 2].sum() == 3


@pytest.mark.parametrize(
    "options, message",
    [
        ({"cubes": [[0, 0], [0, 0], [1, 1]], "goal": [0, 0]}, "distinct cells"),
        ({"cubes": [[0, 0], [1, 1, 1], [2, 2]], "goal": [0, 0]}, "floats"),
        ({"cubes": [[0, 0], [1, 1], [3, 2]], "goal": [0, 0]}, "not a cell"),
        ({"cubes": [[0, 0], [1, 1], [2, 2]], "goal": [0, 5]}, "not a table cell"),
        ({"goal": [0, 0]}, "needs 'cubes'"),
        ({"cubes": [[0, 0], [1, 1], [2, 2]], "goal": [0, 0], "goal_cells": [[0, 0, 0], [0, 1, 0], [0, 2, 0]]},
         "disagree"),
        ({"cubes": [[0, 0], [1, 1], [2, 2]], "goal_cells": [[0, 0, 0], [0, 0, 0], [0, 2, 0]]}, "repeat a cell"),
        ({"cubes": [[0, 0], [1, 1], [2, 2]], "goal_cells": [[0, 0, 0], [0, 1, 1], [0, 2, 0]]},
         r"goal cell \[0, 1, 1\] floats"),
        ({"cubes": [[0, 0], [1, 1], [2, 2]], "goal_cells": [[0, 0, 0], [0, 3, 0], [0, 2, 0]]},
         r"goal cell \[0, 3, 0\] is not a cell"),
        ({"cubes": [[0, 0], [1, 1], [2, 2]], "goal_cells": [[0, 0, 0], [0, 2, 0]]}, "must be three"),
        ({"cubes": [[0, 0], [1, 1], [2, 2]], "goal_cells": "abc"}, "must be three"),
    ],
)
def test_reset_rejects_invalid_starts_with_a_clear_message(options, message):
    with pytest.raises(ValueError, match=message):
        grid.GridStackEnv().reset(options=options)


def test_episode_truncates_after_50_steps():
    env = grid.GridStackEnv()
    env.reset(seed=0)
    for i in range(50):
        _, _, terminated, truncated, _ = env.step(STAY)
        assert not terminated and truncated == (i == 49)


def test_transition_rejects_an_action_outside_0_to_28():
    s = state([(0, 0, 0), (0, 1, 0), (0, 2, 0)], ee=(1, 1, 2))
    with pytest.raises(ValueError, match="outside 0..28"):
        transition(s, 29)
