"""Perception: the occupancy grid equals the grid world's observation, held cube included."""
from __future__ import annotations

import numpy as np
import pytest

from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.ports import port_differences
from agentpkg.runtime.nodes.base import Episode, NodeContext
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.high_ports import OCCUPANCY
from agentpkg.runtime.tasks.stacking.perception import Perception, make, nearest_cell
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.worlds.pybullet_world import PyBulletWorld

WS = WorkspaceSpec()
TRIAL = Trial(cubes=((0, 0), (1, 2), (2, 1)), goal=(2, 2))
CLOSED_ON_A_CUBE = 0.24  # what the Panda's fingers read when pinching a 5 cm cube


def perception(**params) -> Perception:
    return make(NodeContext(name="perception", robot="panda", workspace=WS, rate_hz=40.0, params=params))


def physical(state: grid.GridState, rng) -> dict[str, np.ndarray]:
    """What the world would publish for a grid state: cube centres a few mm off their cells, the
    held cube hanging at the TCP, the gripper closed on it."""
    tcp = np.array(WS.cell_position(*state.ee)) + [0, 0, 0.005]
    cubes = np.array([WS.cell_position(*cell) for cell in state.cubes]) + rng.uniform(-0.006, 0.006, (3, 3))
    closure = 0.0
    if state.held != -1:
        cubes[state.held] = tcp + rng.uniform(-0.004, 0.004, 3)
        closure = CLOSED_ON_A_CUBE
    return {"cube_positions": cubes.astype(np.float32), "tcp_position": tcp.astype(np.float32),
            "gripper_state": np.array([closure], dtype=np.float32)}


def test_the_grid_equals_the_grid_worlds_observation_along_random_play():
    node, env, rng = perception(noise_m=0.002), grid.GridStackEnv(), np.random.default_rng(0)
    held_seen = 0
    for episode in range(6):
        obs, info = env.reset(seed=episode)
        node.reset(Episode(episode, Trial(cubes=(), goal_cells=info["state"].goal_cells), seed=episode))
        for _ in range(60):
            seen = node.step(0.0, physical(info["state"], rng), frozenset())["occupancy"]
            np.testing.assert_array_equal(seen, obs)
            held_seen += info["state"].held != -1
            # Bias play towards grasps so held states are common.
            action = grid.GRASP if rng.random() < 0.2 else int(rng.integers(grid.N_ACTIONS))
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    assert held_seen > 20  # the held-cube convention was exercised


def test_a_held_cube_shows_only_as_the_end_effector():
    node = perception(noise_m=0.0)
    node.reset(Episode(0, TRIAL, seed=0))
    tcp = np.array(WS.cell_position(1, 1, 2))
    cubes = np.array([tcp, WS.cell_position(1, 2, 0), WS.cell_position(2, 1, 0)])
    inputs = {"cube_positions": cubes, "tcp_position": tcp}
    closed = node.step(0.0, {**inputs, "gripper_state": np.array([CLOSED_ON_A_CUBE])}, frozenset())["occupancy"]
    assert closed[0, 1, 1, 2] == 0 and closed[1, 1, 1, 2] == 1
    np.testing.assert_array_equal(closed, grid.build_observation([(1, 1, 2), (1, 2, 0), (2, 1, 0)], (1, 1, 2), 0, (2, 2)))
    # The same poses with the gripper open: the cube is there, not held (just released, or about to be grasped).
    opened = node.step(0.0, {**inputs, "gripper_state": np.array([0.0])}, frozenset())["occupancy"]
    assert opened[0, 1, 1, 2] == 1 and opened[1, 1, 1, 2] == 1


def test_a_closed_gripper_far_from_every_cube_holds_nothing():
    node = perception(noise_m=0.0)
    node.reset(Episode(0, TRIAL, seed=0))
    cubes = np.array([WS.cell_position(r, c, 0) for r, c in TRIAL.cubes])
    out = node.step(0.0, {"cube_positions": cubes, "tcp_position": np.array(WS.cell_position(1, 1, 2)),
                          "gripper_state": np.array([1.0])}, frozenset())["occupancy"]
    assert out[0].sum() == 3


@pytest.mark.parametrize("robot", ["panda", "ur5e"])
def test_perception_of_the_physics_world_after_reset(robot):
    world = PyBulletWorld(NodeContext(name="world", robot=robot, workspace=WS))
    try:
        state = world.reset(Episode(0, TRIAL, seed=0))
        node = make(NodeContext(name="perception", robot=robot, workspace=WS, rate_hz=40.0))
        node.reset(Episode(0, TRIAL, seed=0))
        for port in ("cube_positions", "tcp_position", "gripper_state"):
            assert port_differences(node.inputs[port], world.outputs[port]) == []
        seen = node.step(0.0, state, frozenset())["occupancy"]
        expected = grid.build_observation([(r, c, 0) for r, c in TRIAL.cubes], grid.HOME, -1, TRIAL.goal)
        np.testing.assert_array_equal(seen, expected)
    finally:
        world.close()


def test_noise_is_seeded_per_episode():
    node = perception(noise_m=0.03)  # large enough to move cubes across cell borders now and then
    cubes = np.array([WS.cell_position(r, c, 0) for r, c in TRIAL.cubes])
    inputs = {"cube_positions": cubes, "tcp_position": np.array(WS.cell_position(1, 1, 2)), "gripper_state": [0.0]}

    def seen(seed):
        node.reset(Episode(0, TRIAL, seed=seed))
        return np.stack([node.step(0.0, inputs, frozenset())["occupancy"] for _ in range(30)])

    np.testing.assert_array_equal(seen(5), seen(5))
    assert not np.array_equal(seen(5), seen(6))


def test_nearest_cell_rounds_and_clips_into_the_grid():
    assert nearest_cell((0.52, 0.08, 0.07), WS) == (1, 2, 1)
    assert nearest_cell((0.9, -0.4, 0.3), WS) == (2, 0, 2)  # travel height reads as the top level


def test_ports_match_the_high_levels_and_bad_params_are_named():
    node = perception()
    assert port_differences(OCCUPANCY, node.outputs["occupancy"]) == []
    with pytest.raises(ConfigError) as error:
        perception(noise=0.1)
    assert "perception.params.noise: unknown parameter (did you mean 'noise_m'?)" in str(error.value)


def test_with_a_camera_no_grid_is_published_while_a_cube_is_unconfirmed():
    """Fed by camera_aruco (max_age_s > 0), perception takes cube_ages and shows the high level nothing
    while any cube's position has not been confirmed lately: it decides on no remembered place."""
    node = perception(max_age_s=0.5, noise_m=0.0)
    assert "cube_ages" in node.inputs and "cube_ages" not in perception().inputs
    node.reset(Episode(index=0, trial=TRIAL, seed=1))
    state = grid.GridState(cubes=((0, 0, 0), (1, 2, 0), (2, 1, 0)), ee=(1, 1, 2), held=-1, goal_cells=TRIAL.goal_cells)
    seen = physical(state, np.random.default_rng(0))
    fresh, stale = np.zeros(3, np.float32), np.array([0.0, 0.8, 0.0], np.float32)
    assert "occupancy" in node.step(0.1, {**seen, "cube_ages": fresh}, frozenset({"cube_positions"}))
    assert node.step(0.2, {**seen, "cube_ages": stale}, frozenset({"cube_positions"})) == {}
    assert node.step(0.3, seen, frozenset({"cube_positions"})) == {}  # no ages yet: nothing is confirmed
