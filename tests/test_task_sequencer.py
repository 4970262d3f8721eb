"""Goal sequences in the stack: the judge phase by phase, the worlds' `goal_cells`, perception's
`goal_input` and `done`, and the `task_sequencer` node (real PyBullet in DIRECT mode, real nodes)."""
from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.ports import port_differences
from agentpkg.runtime.nodes.base import Episode, EpisodeFailure, NodeContext
from agentpkg.runtime.registry_nodes import NODE_GROUP, make_node
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.grid_node import GridWorld
from agentpkg.runtime.tasks.stacking.judge import JUDGE_DEFAULTS, StackingJudge
from agentpkg.runtime.tasks.stacking.perception import make as make_perception
from agentpkg.runtime.tasks.stacking.planner import canonical, shared_planner
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.worlds.pybullet_world import PyBulletWorld

WS = WorkspaceSpec()
TOWER = ((1, 1, 0), (1, 1, 1), (1, 1, 2))
TABLE = ((0, 0, 0), (0, 2, 0), (2, 0, 0))
SEQUENCE = Trial(cubes=((0, 0), (1, 2), (2, 1)), goal_cells=TOWER, then=(TABLE, TOWER))
PARAMS = {**JUDGE_DEFAULTS, "settle_s": 0.5, "time_limit_s": 10.0}


def centres(goal):
    return [WS.cell_position(*cell) for cell in goal]


def judge_of(trial: Trial, **params) -> StackingJudge:
    return StackingJudge({**PARAMS, **params}, centres(trial.goals[0]), [centres(g) for g in trial.goals[1:]],
                         trial.shapes)


def hold(judge: StackingJudge, goal, start: float, seconds: float, closed=False) -> float:
    """Observes the cubes still in `goal`'s cells at 40 Hz for `seconds`; the time after."""
    t = start
    while t < start + seconds - 1e-9:
        judge.observe(t, centres(goal), 0.0, closed, False, lambda: [0.0] * 3)
        t += 0.025
    return t


def test_the_judge_judges_each_phase_in_order_and_succeeds_after_the_last():
    judge = judge_of(SEQUENCE)
    t = hold(judge, TABLE, 0.0, 1.0)  # a later phase's goal built first counts for nothing
    assert judge.phase == 0 and judge.status is None and not judge.completing(False)
    t = hold(judge, TOWER, t, 0.3)
    assert judge.in_place and not judge.completing(False)  # not the last phase: the stack decides on
    t = hold(judge, TOWER, t, 0.3)
    assert judge.phase == 1 and judge.status is None
    t = hold(judge, TABLE, t, 0.6)
    assert judge.phase == 2
    t = hold(judge, TOWER, t, 0.1)
    assert judge.completing(False) and not judge.completing(True)  # the last phase's settle time runs
    hold(judge, TOWER, t, 0.5)
    assert judge.status == (True, None)


def test_a_sequence_failure_names_the_phase_it_stopped_in():
    judge = judge_of(SEQUENCE, time_limit_s=3.0)
    t = hold(judge, TOWER, 0.0, 0.6)
    hold(judge, TOWER, t, 3.0)
    assert judge.status == (False, "phase 2 of 3 (table) not done: episode time limit 3 s")
    fell = judge_of(SEQUENCE)
    fell.observe(0.0, [(0.5, 0.0, -0.1), *centres(TOWER)[1:]], 0.0, False, False, lambda: [0.0] * 3)
    assert fell.status == (False, "phase 1 of 3 (tower) not done: cube 0 fell off the table")


def test_a_single_goal_judge_says_what_it_always_said():
    judge = StackingJudge({**PARAMS, "time_limit_s": 1.0}, centres(TOWER))
    t = hold(judge, TOWER, 0.0, 0.1)
    assert judge.completing(False)
    hold(judge, TABLE, t, 1.0)
    assert judge.status == (False, "episode time limit 1 s")


def test_the_physics_world_publishes_the_first_goal_and_judges_a_sequence():
    world = PyBulletWorld(NodeContext(name="world", robot="panda", workspace=WS, params={"settle_s": 0.25}))
    try:
        out = world.reset(Episode(0, SEQUENCE, seed=0))
        np.testing.assert_array_equal(out["goal_cells"], grid.goal_grid(TOWER))
        assert port_differences(world.outputs["goal_cells"], make_perception(NodeContext(
            name="perception", workspace=WS, params={"goal_input": True})).inputs["goal_cells"]) == []
        for goal in (TOWER, TABLE):
            for cell, body in zip(goal, world.cubes):
                p.resetBasePositionAndOrientation(body, WS.cell_position(*cell), [0, 0, 0, 1],
                                                  physicsClientId=world.client)
            phase = world.judge.phase
            for k in range(240):
                world.step(k / 240, {}, frozenset())
                if world.judge.phase != phase:
                    break
            assert world.judge.phase == phase + 1 and world.status() is None and not world.completing()
        assert world.status() is None and "goal_cells" not in world.step(0.0, {}, frozenset())
    finally:
        world.close()


def test_the_grid_world_plays_a_sequence_phase_by_phase():
    world = GridWorld(NodeContext(name="world"))
    trial = Trial(cubes=((0, 0), (0, 1), (0, 2)), goal_cells=TOWER, then=(TABLE,))
    out = world.reset(Episode(0, trial, seed=0))
    np.testing.assert_array_equal(out["goal_cells"], grid.goal_grid(TOWER))
    planner, seen_goals = shared_planner(), []
    for _ in range(80):
        goal = grid.goal_of_grid(out["occupancy"][2])
        seen_goals.append(goal)
        state = grid.GridState(world.state.cubes, world.state.ee, world.state.held, goal)
        out = world.step(0.0, {"action": np.array([planner.best_action(canonical(state), goal)])},
                         frozenset({"action"}))
        if world.status() is not None:
            break
    assert world.status() == (True, None) and seen_goals[0] == TOWER and seen_goals[-1] == TABLE
    stuck = GridWorld(NodeContext(name="world", params={"max_steps": 3}))
    stuck.reset(Episode(0, trial, seed=0))
    for _ in range(3):
        stuck.step(0.0, {"action": np.array([grid.RELEASE])}, frozenset({"action"}))
    assert stuck.status() == (False, "phase 1 of 2 (tower) not done: episode step limit 3 reached without "
                                     "filling the goal cells")


def seen_by_perception(goal, cubes, closure=0.0):
    node = make_perception(NodeContext(name="perception", workspace=WS, params={"goal_input": True, "noise_m": 0.0}))
    node.reset(Episode(0, SEQUENCE, seed=0))
    inputs = {"cube_positions": np.array(centres(cubes), dtype=np.float32),
              "tcp_position": np.array(WS.cell_position(1, 1, 2), dtype=np.float32) + [0, 0, 0.1],
              "gripper_state": np.array([closure], dtype=np.float32)}
    if goal is not None:
        inputs["goal_cells"] = grid.goal_grid(goal)
    return node.step(0.0, inputs, frozenset(inputs))


def test_perception_with_goal_input_sees_the_wired_goal_and_says_done():
    out = seen_by_perception(TABLE, TOWER)
    np.testing.assert_array_equal(out["occupancy"][2], grid.goal_grid(TABLE))  # the wired goal, not the trial's
    assert out["done"].tolist() == [0.0]
    # while its goal stands it says done and shows the high level nothing new: no decision is taken on it
    standing = seen_by_perception(TABLE, TABLE)
    assert set(standing) == {"done"} and standing["done"].tolist() == [1.0]
    assert seen_by_perception(TABLE, TABLE, closure=0.5)["done"].tolist() == [0.0]  # gripper not open
    assert seen_by_perception(None, TABLE) == {}  # no goal yet: nothing to say


def test_perception_without_goal_input_keeps_its_ports():
    plain = make_perception(NodeContext(name="perception", workspace=WS))
    assert set(plain.inputs) == {"cube_positions", "tcp_position", "gripper_state"} and set(plain.outputs) == {"occupancy"}
    wired = make_perception(NodeContext(name="perception", workspace=WS, params={"goal_input": True}))
    assert set(wired.inputs) == {*plain.inputs, "goal_cells"} and set(wired.outputs) == {"occupancy", "done"}
    with pytest.raises(ConfigError, match="perception.params.goal_input must be true or false, not 1"):
        make_perception(NodeContext(name="perception", workspace=WS, params={"goal_input": 1}))


def test_perception_refuses_a_wired_grid_that_is_no_goal():
    node = make_perception(NodeContext(name="perception", workspace=WS, params={"goal_input": True}))
    node.reset(Episode(0, SEQUENCE, seed=0))
    floating = np.zeros((3, 3, 3), dtype=np.float32)
    floating[0, 0, 0] = floating[0, 1, 1] = floating[2, 2, 0] = 1.0
    inputs = {"cube_positions": np.array(centres(TOWER)), "tcp_position": np.zeros(3), "goal_cells": floating}
    with pytest.raises(EpisodeFailure, match=r"perception.goal_cells is no goal: goal cell \[0, 1, 1\] floats"):
        node.step(0.0, inputs, frozenset(inputs))
    with pytest.raises(EpisodeFailure, match="perception.goal_cells is no goal: a goal grid marks three cells, not 0"):
        node.step(0.0, {**inputs, "goal_cells": np.zeros((3, 3, 3))}, frozenset(inputs))


def sequencer(**params):
    return make_node(NODE_GROUP, "task_sequencer", NodeContext(name="tasks", rate_hz=10.0, params=params), "nodes.tasks")


def test_the_sequencer_moves_on_after_done_held_for_settle_s_and_a_zero_seen():
    node = sequencer(settle_s=0.5)
    out = node.reset(Episode(0, SEQUENCE, seed=0))
    assert grid.goal_of_grid(out["goal_cells"]) == TOWER and out["phase"].tolist() == [0]
    assert port_differences(make_perception(NodeContext(name="p", workspace=WS, params={"goal_input": True}))
                            .inputs["goal_cells"], node.outputs["goal_cells"]) == []
    done, not_done = {"done": np.ones(1, np.float32)}, {"done": np.zeros(1, np.float32)}
    phases = []
    script = [not_done] * 3 + [done] * 3 + [not_done] + [done] * 6 + [done] * 10 + [not_done] + [done] * 20
    for k, inputs in enumerate(script):
        out = node.step(k / 10, inputs, frozenset(inputs))
        phases.append(int(out["phase"][0]))
    # a break in `done` restarts the settle time; after a switch the old goal's `done` counts only
    # once a 0 came; the last phase is held
    assert phases[:12] == [0] * 12 and phases[12] == 1
    assert phases[13:23] == [1] * 10 and phases[23] == 1 and phases[29] == 2 and phases[-1] == 2
    assert grid.goal_of_grid(out["goal_cells"]) == TOWER


def test_the_sequencer_refuses_unknown_params_by_name():
    with pytest.raises(ConfigError) as caught:
        sequencer(settle=1.0)
    assert "tasks.params.settle: unknown parameter (did you mean 'settle_s'?)" in str(caught.value)
