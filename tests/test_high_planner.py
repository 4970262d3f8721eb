"""The BFS planner: agreement with the env's rules, optimal lengths on hand-checked starts, PlannerPolicy."""
from __future__ import annotations

import numpy as np
import pytest

from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.planner import (
    PlannerPolicy,
    canonical,
    decode_observation,
    shared_planner,
    state_of,
)


@pytest.fixture(scope="module")
def planner():
    return shared_planner()


def test_planner_tables_agree_with_the_env_on_random_transitions(planner):
    rng = np.random.default_rng(0)
    env = grid.GridStackEnv()
    checked = 0
    for episode in range(40):
        env.reset(seed=episode)
        for _ in range(50):
            before = env.state
            action = int(rng.integers(grid.N_ACTIONS))
            obs, _, terminated, _, info = env.step(action)
            i = planner.index[canonical(before)]
            assert planner.keys[planner.next[i, action]] == canonical(env.state)
            assert planner.air[i, action] == (info["event"] == "air_release")
            assert decode_observation(obs)[0] == canonical(env.state)
            checked += 1
            if terminated:
                break
    assert checked > 1000


def test_canonical_states_round_trip(planner):
    for key in planner.keys[::97]:
        assert canonical(state_of(key, (1, 1))) == key


@pytest.mark.parametrize(
    "cubes, goal, length",
    [
        # Cube (0,0) already in place; each of the other two: reach 1-2 moves, grasp, carry, release.
        # Home (1,1,2) -> (0,1,0) is 2 moves (Chebyshev distance), grasp, 1 move to (0,0,1), release;
        # then (0,0,1) -> (0,2,0) 2 moves, grasp, 2 moves to (0,0,2), release: 2+1+1+1+2+1+2+1 = 11.
        ([[0, 0], [0, 1], [0, 2]], [0, 0], 11),
        # Tower at the middle: (1,1,2) -> (0,0,0) 2 moves, grasp, 1 move to (1,1,0), release; 1 move to
        # (0,2,0), grasp, 1 move to (1,1,1), release; 1 move to (2,0,0), grasp, 2 moves to (1,1,2),
        # release: 5 + 4 + 5 = 14.
        ([[0, 0], [0, 2], [2, 0]], [1, 1], 14),
    ],
)
def test_planner_finds_the_hand_checked_optimal_length(planner, cubes, goal, length):
    start = grid.state_from_options({"cubes": cubes, "goal": goal})
    plan = planner.plan(start)
    assert len(plan) == planner.distance(start) == length
    state = start
    for action in plan:
        state, _, done, info = grid.transition(state, action)
        assert info["event"] != "air_release"
    assert done


def test_every_standard_start_has_a_plan_of_10_to_18_steps(planner):
    lengths = [planner.distance(grid.state_from_options(s)) for s in grid.standard_starts()]
    assert min(lengths) == 10 and max(lengths) == 18


def test_air_releases_never_shorten_a_standard_start(planner):
    free = shared_planner(allow_air_release=True)
    for s in grid.standard_starts()[::7]:
        state = grid.state_from_options(s)
        assert free.distance(state) == planner.distance(state)


def test_planner_policy_solves_starts_from_observations_alone():
    policy = PlannerPolicy()
    env = grid.GridStackEnv()
    for start in grid.standard_starts()[::50]:
        obs, _ = env.reset(options=start)
        for _ in range(50):
            obs, _, terminated, truncated, _ = env.step(policy.act(obs))
            if terminated or truncated:
                break
        assert terminated


def test_planner_policy_rejects_an_observation_that_is_no_grid_state():
    with pytest.raises(ValueError, match="not a grid-world state"):
        PlannerPolicy().act(np.zeros((3, 3, 3, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        PlannerPolicy().act(np.zeros((3, 27), dtype=np.float32))
