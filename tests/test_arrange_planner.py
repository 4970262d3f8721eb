"""The planner on the arrange task: optimal against an independent BFS, PlannerPolicy from any
arrange observation, the optimum figures the docs and cards quote."""
from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.planner import GOALS, PlannerPolicy, optimum_summary, shared_planner


def plain_bfs(start: grid.GridState) -> int:
    """Shortest plan length by forward BFS over `transition` alone (no tables, no air releases).

    States are compared up to cube identity (sorted resting cells, EE, holding or not); the held cube
    is put last, so the successor of a state never depends on which cube is which.
    """
    def key(s: grid.GridState):
        return tuple(sorted(s.resting())), s.ee, s.held != -1

    def rebuilt(k) -> grid.GridState:
        resting, ee, holding = k
        return grid.GridState(cubes=(*resting, *((ee,) if holding else ())), ee=ee,
                              held=len(resting) if holding else -1, goal_cells=start.goal_cells)

    seen, queue = {key(start)}, deque([(key(start), 0)])
    while queue:
        k, depth = queue.popleft()
        for action in range(grid.N_ACTIONS):
            nxt, _, done, info = grid.transition(rebuilt(k), action)
            if info["event"] == "air_release":
                continue
            if done:
                return depth + 1
            nk = key(nxt)
            if nk not in seen:
                seen.add(nk)
                queue.append((nk, depth + 1))
    raise AssertionError("no plan found")


@pytest.fixture(scope="module")
def planner():
    return shared_planner()


def sample_starts(per_shape: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    starts = grid.arrange_starts()
    chosen = []
    for shape in grid.SHAPES:
        of_shape = [s for s in starts if grid.goal_shape(grid.goal_from_cells(s["goal_cells"])) == shape]
        chosen += [of_shape[int(i)] for i in rng.choice(len(of_shape), size=per_shape, replace=False)]
    return chosen


def test_planner_distances_equal_an_independent_bfs_on_sampled_arrange_starts(planner):
    for start in sample_starts(per_shape=3, seed=0):
        state = grid.state_from_options(start)
        assert planner.distance(state) == plain_bfs(state), start


def test_planner_policy_solves_arrange_starts_of_every_shape_from_observations_alone(planner):
    policy, env = PlannerPolicy(), grid.GridArrangeEnv()
    for start in sample_starts(per_shape=20, seed=1):
        obs, info = env.reset(options=start)
        optimum, steps = planner.distance(info["state"]), 0
        for steps in range(1, 51):
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            assert info["event"] != "air_release"
            if terminated or truncated:
                break
        assert terminated and steps == optimum, start


def test_there_are_165_searches_and_every_state_reaches_every_goal(planner):
    assert planner.dist.shape == (165, len(planner.keys)) and GOALS == grid.arrange_goals()
    assert (planner.dist >= 0).all()


def test_optimum_summary_over_the_standard_starts(planner):
    arrange = optimum_summary(grid.arrange_starts())
    assert (arrange["starts"], arrange["min"], arrange["max"]) == (13_776, 5, 18)
    assert {shape: s["starts"] for shape, s in arrange["by_shape"].items()} == {"tower": 756, "column": 6048,
                                                                                 "table": 6972}
    towers = optimum_summary(grid.standard_starts())
    assert towers["by_shape"]["tower"] == arrange["by_shape"]["tower"]
    assert (towers["starts"], towers["min"], towers["max"]) == (756, 10, 18)
    assert arrange["mean"] == pytest.approx(arrange["total"] / 13_776, abs=1e-3)


def test_decoding_refuses_goal_cells_that_are_no_stable_arrangement():
    obs = grid.observation_of(grid.state_from_options(grid.arrange_starts()[0]))
    obs[2] = 0
    obs[2, 0, 0, 2] = obs[2, 1, 1, 0] = obs[2, 2, 2, 0] = 1  # (0, 0, 2) floats
    with pytest.raises(ValueError, match=r"goal cells \[\[0, 0, 2\], \[1, 1, 0\], \[2, 2, 0\]\] .*stable arrangement"):
        PlannerPolicy().act(obs)
