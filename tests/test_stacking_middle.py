"""The stacking middle level: waypoints, grid no-ops, the timeout, and full pick-and-place runs in
PyBullet with the IK node as the low level and perception checked against the grid rules."""
from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from agentpkg.manifests.ports import Port, port_differences
from agentpkg.runtime.logic.ik_node import IKNode
from agentpkg.runtime.nodes.base import Episode, EpisodeFailure, NodeContext
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.robots.reach_policy import goal_port
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.middle import StackingMiddle, format_point, make
from agentpkg.runtime.tasks.stacking.perception import Perception
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.worlds.pybullet_world import PyBulletWorld

WS = WorkspaceSpec()
mv = grid.move_index
# Cube 0 from cell (0, 0) onto cube 1 at the goal (2, 2): down, grasp, up, traverse, down, release.
TRIAL = Trial(cubes=((0, 0), (2, 2), (0, 2)), goal=(2, 2))
PICK_AND_PLACE = [mv(-1, -1, -1), mv(0, 0, -1), grid.GRASP, mv(0, 0, 1), mv(1, 1, 1), mv(1, 1, 0), mv(0, 0, -1),
                  grid.RELEASE, mv(0, 0, 1)]


def context(name, robot="panda", workspace=WS, **params):
    return NodeContext(name=name, robot=robot, workspace=workspace, rate_hz=40.0, params=params)


@pytest.fixture(scope="module")
def planner():
    from agentpkg.runtime.tasks.stacking.planner import GridPlanner

    return GridPlanner()


def drive(robot, actions, world_params=None, seconds=40.0, until_status=False, trial=TRIAL, workspace=WS):
    """A minimal in-process scheduler: the world at 240 Hz, middle, perception and IK at 40 Hz.

    Returns the world and, for each finished step, (belief, perception grid, state) at step_done.
    It stops after the last step, or with `until_status` once the world has judged the episode."""
    world = PyBulletWorld(context("world", robot, workspace, **(world_params or {})))
    middle, perception = StackingMiddle(context("middle", robot, workspace)), Perception(context("perception", robot, workspace))
    low = IKNode(context("low", robot, workspace))
    episode = Episode(0, trial, seed=1)
    latest = {**world.reset(episode), **middle.reset(episode)}
    perception.reset(episode)
    low.reset(episode)
    pending, steps, finished = list(actions), [], False
    new_world, new_middle = {"gripper"}, set()
    for tick in range(int(seconds * 240)):
        t = tick / 240
        state = world.step(t, latest, frozenset(new_world))
        new_world = set()
        if state:
            latest.update(state)
            new_middle.add("tcp_position")
        if tick % 6:
            continue
        out = middle.step(t, latest, frozenset(new_middle))
        new_middle = set()
        latest.update(out)
        new_world |= {"gripper"} & set(out)
        if "step_done" in out:
            grid_seen = perception.step(t, latest, frozenset())["occupancy"]
            steps.append((middle.belief, grid_seen, dict(latest)))
            if pending:
                latest["action"] = np.array([pending.pop(0)], dtype=np.int64)
                new_middle.add("action")
            else:
                finished = True
        if (finished and not until_status) or world.status() is not None:
            break
        latest["goal"] = latest["target"]
        latest.update(low.step(t, latest, frozenset()))
        new_world.add("joint_velocity_targets")
    return world, steps


def upright(world, body) -> bool:
    _, orn = p.getBasePositionAndOrientation(body, physicsClientId=world.client)
    z = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
    return z[2] > 0.999


@pytest.mark.parametrize("robot,assist", [("panda", True), ("ur5e", True), ("panda", False)])
def test_pick_and_place_stacks_one_cube_on_another(robot, assist):
    world, steps = drive(robot, PICK_AND_PLACE, {"grasp_assist": assist})
    try:
        assert len(steps) == len(PICK_AND_PLACE) + 1  # the reset's home move, then each action
        for belief, seen, _ in steps:  # perception shows the high level exactly the grid rules' state
            np.testing.assert_array_equal(seen, grid.observation_of(belief))
        # Held through the traverse: after the move onto the goal column the cube hangs at the TCP.
        _, _, carried = steps[6]
        assert np.linalg.norm(carried["cube_positions"][0] - carried["tcp_position"]) < 0.012
        assert carried["cube_positions"][0][2] > 0.12
        # Released: standing on cube 1, upright, the gripper open.
        final = steps[-1][2]
        cube0, cube1 = final["cube_positions"][0], final["cube_positions"][1]
        assert np.hypot(*(cube0[:2] - cube1[:2])) < 0.01
        assert cube0[2] == pytest.approx(cube1[2] + WS.cube_size, abs=0.003)
        assert upright(world, world.cubes[0])
        assert final["gripper_state"][0] < 0.05 and world.holding is None
        assert world.status() is None  # one cube short of the tower
    finally:
        world.close()


@pytest.mark.parametrize("robot,pitch,cubes,goal", [
    ("panda", 0.1, ((0, 0), (2, 2), (0, 2)), (1, 1)),
    ("ur5e", 0.1, ((0, 0), (2, 2), (0, 2)), (1, 1)),
    # Level-0 work beside a two-cube tower along the fingers' axis: the Panda hand (21 cm across)
    # hits the tower at a 10 cm pitch; 14 cm clears it (docs/physics.md).
    ("panda", 0.14, ((0, 0), (0, 1), (0, 2)), (0, 2)),
])
def test_the_planners_plan_builds_the_tower_and_the_world_calls_it_success(robot, pitch, cubes, goal, planner):
    trial = Trial(cubes=cubes, goal=goal)
    plan = planner.plan(grid.state_from_options(trial.to_dict()))
    world, steps = drive(robot, plan, seconds=80.0, until_status=True, trial=trial,
                         workspace=WorkspaceSpec(pitch=pitch))
    try:
        assert world.status() == (True, None), world.status()
        assert len(steps) == len(plan) + 1
        for belief, seen, _ in steps:
            np.testing.assert_array_equal(seen, grid.observation_of(belief))
    finally:
        world.close()


def test_a_low_level_that_does_nothing_times_out_with_the_target_in_the_message():
    middle = make(context("middle", reach_timeout_s=4.0))
    middle.reset(Episode(0, TRIAL, seed=0))
    far = {"tcp_position": np.array([0.3, 0.0, 0.5], dtype=np.float32)}
    for k in range(160):
        middle.step(k / 40, far, frozenset())
    with pytest.raises(EpisodeFailure) as error:
        middle.step(4.025, far, frozenset())
    assert error.value.reason == "low level did not reach (0.50, 0.00, 0.125) within 4.0 s"
    assert format_point((0.52, 0.1, 0.125)) == "(0.52, 0.10, 0.125)"


def follow(middle, actions):
    """Runs the middle with a TCP that lands on each target at once: the waypoints and commands."""
    middle.reset(Episode(0, TRIAL, seed=0))
    tcp, log, t = middle.last_target, [], 0.0
    inputs = {"tcp_position": tcp}
    for action in [None, *actions]:
        new = frozenset()
        if action is not None:
            inputs["action"], new = np.array([action]), frozenset({"action"})
        events = []
        for _ in range(400):
            out = middle.step(t, inputs, new)
            new, t = frozenset(), t + 0.025
            if "target" in out:
                inputs["tcp_position"] = out["target"]
                events.append(tuple(np.round(out["target"], 3)))
            if "gripper" in out:
                events.append(("gripper", float(out["gripper"][0])))
            if "step_done" in out:
                break
        else:
            raise AssertionError("no step_done")
        log.append(events)
    return log


def test_moves_lift_traverse_and_descend_and_vertical_moves_go_straight():
    log = follow(StackingMiddle(context("middle")), [mv(-1, -1, -1), mv(0, 0, -1)])
    assert log[0] == [(0.5, 0.0, 0.125)]  # the reset's move to the home cell
    travel = WS.travel_height
    # Lift, traverse, stop one cube above the destination, descend.
    assert log[1] == [(0.5, 0.0, travel), (0.4, -0.1, travel), (0.4, -0.1, 0.125), (0.4, -0.1, 0.075)]
    assert log[2] == [(0.4, -0.1, 0.025)]


def test_grasp_closes_at_the_cube_and_release_opens_and_lifts_a_little():
    log = follow(StackingMiddle(context("middle")), [mv(-1, -1, -1), mv(0, 0, -1), grid.GRASP, grid.RELEASE])
    # the command is sent again every resend_s while the fingers act (a lost message costs no grasp)
    assert log[3] == [(0.4, -0.1, 0.025), ("gripper", 1.0), ("gripper", 1.0), ("gripper", 1.0)]
    assert log[4] == [(0.4, -0.1, 0.03), ("gripper", 0.0), ("gripper", 0.0), (0.4, -0.1, 0.045)]


def test_actions_that_are_no_ops_in_the_grid_rules_finish_at_once():
    # From home (1, 1, 2): up leaves the grid; nothing is held to release; no cube to grasp at home.
    log = follow(StackingMiddle(context("middle")), [mv(0, 0, 1), grid.RELEASE, grid.GRASP])
    assert log[1:] == [[], [], []]


@pytest.mark.parametrize("robot", ["panda", "ur5e"])
def test_target_range_lies_inside_the_reach_goal_range(robot):
    middle = StackingMiddle(context("middle", robot))
    assert port_differences(Port(**goal_port(get_robot(robot))), middle.outputs["target"]) == []
    assert set(middle.inputs) == {"action", "tcp_position", "cube_positions"}
    assert set(middle.outputs) == {"target", "gripper", "step_done"}
