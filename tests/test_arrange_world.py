"""The arrange task's rules: the 165 goals, the 13,776 starts, every goal shape, falls, no-ops,
success, and tower rewards bit-identical to the tower task's old potential (cubes in the column)."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.grid import GRASP, RELEASE, STAY, GridState, move_index, transition

COLUMN = ((0, 0, 0), (0, 0, 1), (2, 2, 0))  # two stacked on (0, 0), one on (2, 2)
TABLE_GOAL = ((0, 0, 0), (1, 1, 0), (2, 2, 0))


def state(cubes, ee, held=-1, goal=COLUMN) -> GridState:
    return GridState(cubes=tuple(cubes), ee=ee, held=held, goal_cells=grid.goal_of(goal))


def test_there_are_165_stable_goals_in_the_documented_order():
    goals = grid.arrange_goals()
    shapes = [grid.goal_shape(g) for g in goals]
    assert len(goals) == len(set(goals)) == 165
    assert shapes == ["tower"] * 9 + ["column"] * 72 + ["table"] * 84
    assert goals[:9] == [grid.tower_cells(t) for t in grid.TABLE]
    assert all(g == tuple(sorted(g)) for g in goals)
    # exactly the stable three-cell sets of the grid, found independently by brute force
    cells = list(itertools.product(range(3), repeat=3))
    stable = {t for t in itertools.combinations(sorted(cells), 3)
              if all(h == 0 or (r, c, h - 1) in t for r, c, h in t)}
    assert stable == set(goals)


def test_there_are_13776_arrange_starts_none_solved():
    starts = grid.arrange_starts()
    assert len(starts) == 84 * 165 - 84 == 13_776
    assert len({str(s) for s in starts}) == 13_776
    states = [grid.state_from_options(s) for s in starts[::97]]
    assert all(s.ee == grid.HOME and all(h == 0 for _, _, h in s.cubes) for s in states)
    assert not any(grid.is_success(s) for s in map(grid.state_from_options, starts))
    assert {grid.goal_shape(s.goal_cells) for s in states} == {"tower", "column", "table"}


def _old_tower_reward(s: GridState, nxt: GridState, event: str, column: tuple[int, int]) -> float:
    """The tower task's reward before goal cells: the potential was resting cubes in the goal column."""
    def in_column(x):
        return sum(1 for cell in x.resting() if cell[:2] == column)
    reward = grid.STEP_COST + (grid.AIR_PENALTY if event == "air_release" else 0.0)
    reward += grid.PLACE_BONUS * (in_column(nxt) - in_column(s))
    full = nxt.held == -1 and sorted(nxt.cubes) == [(*column, h) for h in range(3)]
    return reward + (grid.SUCCESS_BONUS if full else 0.0)


def test_tower_rewards_equal_the_old_column_potential_on_all_756_starts():
    rng = np.random.default_rng(0)
    steps = 0
    for start in grid.standard_starts():
        s = grid.state_from_options(start)
        # random play biased to grasps and releases, so cubes get placed, lifted and dropped
        for a in rng.choice(grid.N_ACTIONS, size=40, p=_biased()):
            nxt, reward, done, info = transition(s, int(a))
            assert reward == _old_tower_reward(s, nxt, info["event"], tuple(start["goal"]))
            steps += 1
            s = nxt
            if done:
                break
    assert steps > 20_000


def _biased() -> np.ndarray:
    p = np.ones(grid.N_ACTIONS)
    p[[GRASP, RELEASE]] = 6.0
    return p / p.sum()


def test_column_goal_is_solved_by_stacking_one_cube_and_leaving_one():
    s = state([(0, 0, 0), (2, 2, 0), (0, 0, 1)], ee=(0, 0, 1), held=2)
    nxt, reward, done, info = transition(s, RELEASE)
    assert done and grid.is_success(nxt) and info["event"] == "release" and info["placed"] == 1
    assert reward == pytest.approx(grid.STEP_COST + grid.PLACE_BONUS + grid.SUCCESS_BONUS)


def test_table_goal_is_solved_by_moving_a_cube_off_a_stack():
    s = state([(0, 0, 0), (2, 2, 0), (1, 1, 0)], ee=(1, 1, 0), held=2, goal=TABLE_GOAL)
    assert not grid.is_success(s)  # all three cells filled, but the EE still holds one
    nxt, reward, done, _ = transition(s, RELEASE)
    assert done and reward == pytest.approx(grid.STEP_COST + grid.PLACE_BONUS + grid.SUCCESS_BONUS)


def test_lifting_a_cube_out_of_a_goal_cell_gives_the_bonus_back():
    s = state([(0, 0, 0), (2, 2, 0), (1, 0, 0)], ee=(0, 0, 0))
    lifted, reward, done, info = transition(s, GRASP)
    assert info["event"] == "grasp" and info["placed"] == -1 and not done
    assert reward == pytest.approx(grid.STEP_COST - grid.PLACE_BONUS)


def test_a_cube_stacked_on_a_table_goal_cell_is_not_in_the_goal():
    s = state([(0, 0, 0), (1, 1, 0), (2, 1, 0)], ee=(0, 0, 1), held=2, goal=TABLE_GOAL)
    nxt, reward, done, info = transition(s, RELEASE)
    assert nxt.cubes[2] == (0, 0, 1) and info["placed"] == 0 and not done
    assert reward == pytest.approx(grid.STEP_COST)


def test_air_release_falls_into_a_goal_cell_with_bonus_and_penalty():
    s = state([(0, 0, 0), (1, 1, 0), (2, 2, 2)], ee=(2, 2, 2), held=2, goal=TABLE_GOAL)
    nxt, reward, done, info = transition(s, RELEASE)
    assert nxt.cubes[2] == (2, 2, 0) and info["event"] == "air_release" and done
    assert reward == pytest.approx(grid.STEP_COST + grid.AIR_PENALTY + grid.PLACE_BONUS + grid.SUCCESS_BONUS)


def test_air_release_onto_a_cube_lands_on_top_of_it():
    s = state([(0, 0, 0), (1, 1, 0), (0, 0, 2)], ee=(0, 0, 2), held=2)
    nxt, reward, done, info = transition(s, RELEASE)
    assert nxt.cubes[2] == (0, 0, 1) and info["event"] == "air_release" and info["placed"] == 1 and not done


@pytest.mark.parametrize("action", [GRASP, RELEASE, move_index(-1, 0, 0), move_index(0, 1, 0), move_index(0, 0, 1)])
def test_noops_keep_the_state_and_pay_the_step_cost(action):
    # EE at the top of the grid above an empty cell, holding nothing: none of these changes anything
    s = state([(0, 0, 0), (1, 1, 0), (2, 1, 0)], ee=(0, 2, 2), goal=TABLE_GOAL)
    nxt, reward, done, info = transition(s, action)
    assert nxt == s and info["event"] == "noop" and reward == grid.STEP_COST and not done


def test_observation_marks_the_goal_cells():
    obs = grid.observation_of(state([(0, 1, 0), (1, 1, 0), (2, 1, 0)], ee=grid.HOME))
    assert sorted(tuple(int(x) for x in c) for c in np.argwhere(obs[2] > 0.5)) == list(COLUMN)
    assert obs[2].sum() == 3


def test_arrange_env_passes_check_env_draws_every_shape_and_truncates_at_50():
    check_env(grid.GridArrangeEnv(), skip_render_check=True)
    env = grid.GridStackEnv(starts="arrange")
    shapes = {grid.goal_shape(env.reset(seed=i)[1]["state"].goal_cells) for i in range(60)}
    assert shapes == {"tower", "column", "table"}
    for i in range(50):
        _, _, terminated, truncated, _ = env.step(STAY)
        assert not terminated and truncated == (i == 49)


def test_reset_replays_an_arrange_start():
    start = grid.arrange_starts()[1234]
    obs, info = grid.GridArrangeEnv().reset(options=start)
    assert info["state"] == grid.state_from_options(start)
    assert obs[2].sum() == 3 and obs[0].sum() == 3


def test_env_refuses_an_unknown_start_set():
    with pytest.raises(ValueError, match="starts 'random' is not 'tower' or 'arrange'"):
        grid.GridStackEnv(starts="random")
