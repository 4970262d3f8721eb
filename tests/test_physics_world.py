"""The PyBullet world on its own: ports, reset, publishing rate, how episodes end, camera, params."""
from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from agentpkg.manifests.errors import ConfigError
from agentpkg.runtime.nodes.base import Episode, NodeContext
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.worlds.pybullet_world import PyBulletWorld, make

WS = WorkspaceSpec()
TRIAL = Trial(cubes=((0, 0), (1, 2), (2, 1)), goal=(1, 1))


def world(robot="panda", **params) -> PyBulletWorld:
    return make(NodeContext(name="world", robot=robot, workspace=WS, params=params))


@pytest.fixture
def panda():
    w = world(time_limit_s=5.0)
    yield w
    w.close()


def run(w: PyBulletWorld, ticks: int, inputs=None, first=frozenset()) -> list[dict]:
    outs = []
    for k in range(ticks):
        outs.append(w.step(k / 240, inputs or {}, first if k == 0 else frozenset()))
    return outs


def test_building_the_world_declares_ports_without_connecting():
    w = world("ur5e")
    assert w.client is None
    assert set(w.outputs) == {"joint_positions", "joint_velocities", "tcp_position", "tcp_z_axis", "dt",
                              "cube_positions", "gripper_state", "goal_cells"}
    assert set(w.inputs) == {"joint_velocity_targets", "gripper"}
    assert w.outputs["joint_positions"].joints == list(get_robot("ur5e").arm_joints)
    assert w.inputs["joint_velocity_targets"].unit == "rad/s"
    assert w.outputs["cube_positions"].shape == [3, 3] and w.outputs["cube_positions"].frame == "base_link"


@pytest.mark.parametrize("robot", ["panda", "ur5e"])
def test_reset_places_cubes_on_the_trial_cells_and_the_tcp_above_home(robot):
    w = world(robot)
    try:
        out = w.reset(Episode(0, TRIAL, seed=0))
        for i, (r, c) in enumerate(TRIAL.cubes):
            np.testing.assert_allclose(out["cube_positions"][i], WS.cell_position(r, c, 0), atol=1e-6)
        x, y, _ = WS.cell_position(1, 1, 2)
        np.testing.assert_allclose(out["tcp_position"], [x, y, WS.travel_height], atol=1e-3)
        np.testing.assert_allclose(out["tcp_z_axis"], [0, 0, -1], atol=1e-3)
        assert out["gripper_state"][0] == pytest.approx(0.0, abs=0.01)
        for name, port in w.outputs.items():
            assert list(out[name].shape) == port.shape, name
            assert out[name].dtype == np.dtype(port.dtype), name
        # Resting cubes stay where they were put.
        state = [o for o in run(w, 240) if o][-1]
        np.testing.assert_allclose(state["cube_positions"], out["cube_positions"], atol=1e-3)
    finally:
        w.close()


def test_state_is_published_every_physics_over_sensor_ticks(panda):
    panda.reset(Episode(0, TRIAL, seed=0))
    outs = run(panda, 60)
    published = [k + 1 for k, o in enumerate(outs) if o]
    assert published == list(range(6, 61, 6))
    assert all(o["dt"][0] == pytest.approx(1 / 40) for o in outs if o)
    fast = world(sensor_hz=80.0)
    try:
        fast.reset(Episode(0, TRIAL, seed=0))
        outs = run(fast, 12)
        assert [k + 1 for k, o in enumerate(outs) if o] == [3, 6, 9, 12]
        assert outs[2]["dt"][0] == pytest.approx(1 / 80)
    finally:
        fast.close()


def test_velocity_targets_move_the_arm(panda):
    first = panda.reset(Episode(0, TRIAL, seed=0))
    v = np.zeros(7, dtype=np.float32)
    v[0] = 0.5
    state = [o for o in run(panda, 48, {"joint_velocity_targets": v}, frozenset({"joint_velocity_targets"})) if o][-1]
    assert state["joint_positions"][0] - first["joint_positions"][0] == pytest.approx(0.5 * 0.2, abs=0.02)
    assert state["joint_velocities"][0] == pytest.approx(0.5, abs=0.05)


def test_a_cube_pushed_off_the_table_ends_the_episode(panda):
    panda.reset(Episode(0, TRIAL, seed=0))
    p.resetBaseVelocity(panda.cubes[2], [4.0, 0.0, 0.0], physicsClientId=panda.client)
    for k in range(480):
        panda.step(k / 240, {}, frozenset())
        if panda.status() is not None:
            break
    assert panda.status() == (False, "cube 2 fell off the table")


def test_the_time_limit_ends_the_episode():
    w = world(time_limit_s=0.5)
    try:
        w.reset(Episode(0, TRIAL, seed=0))
        run(w, 119)
        assert w.status() is None
        run(w, 1)
        assert w.status() == (False, "episode time limit 0.5 s")
    finally:
        w.close()


def test_a_still_tower_in_the_goal_column_with_the_gripper_open_is_success():
    w = world(settle_s=0.5)
    try:
        w.reset(Episode(0, TRIAL, seed=0))
        for h, body in enumerate(w.cubes):
            p.resetBasePositionAndOrientation(body, WS.cell_position(1, 1, h), [0, 0, 0, 1], physicsClientId=w.client)
        run(w, 6)
        assert w.status() is None  # standing, but not yet for settle_s
        run(w, 120)
        assert w.status() == (True, None)
    finally:
        w.close()


def test_a_tower_in_the_wrong_column_is_not_success():
    w = world(settle_s=0.2, time_limit_s=1.0)
    try:
        w.reset(Episode(0, TRIAL, seed=0))
        for h, body in enumerate(w.cubes):
            p.resetBasePositionAndOrientation(body, WS.cell_position(0, 1, h), [0, 0, 0, 1], physicsClientId=w.client)
        run(w, 240)
        assert w.status() == (False, "episode time limit 1 s")
    finally:
        w.close()


def test_reset_is_deterministic_for_an_episode():
    w = world(cube_jitter_m=0.004, state_noise=0.001)
    try:
        v = np.full(7, 0.3, dtype=np.float32)
        runs = []
        for _ in range(2):
            first = w.reset(Episode(3, TRIAL, seed=11))
            last = [o for o in run(w, 120, {"joint_velocity_targets": v}, frozenset({"joint_velocity_targets"})) if o][-1]
            runs.append((first, last))
        for a, b in zip(*runs):
            for key in a:
                np.testing.assert_array_equal(a[key], b[key])
        other = w.reset(Episode(3, TRIAL, seed=12))
        assert not np.array_equal(other["cube_positions"], runs[0][0]["cube_positions"])
    finally:
        w.close()


def test_frame_is_an_rgb_image_of_the_scene(panda):
    assert panda.frame() is None  # nothing to show before the first reset
    panda.reset(Episode(0, TRIAL, seed=0))
    image = panda.frame()
    assert image.shape == (150, 200, 3) and image.dtype == np.uint8  # the default frame_width x frame_height
    assert image.std() > 10  # not a blank image


def test_an_unknown_parameter_is_a_clear_error():
    with pytest.raises(ConfigError) as error:
        world(sensor_hx=40)
    assert "world.params.sensor_hx: unknown parameter" in str(error.value)
    assert "sensor_hz" in str(error.value)


def test_grasp_assist_holds_only_a_cube_pinched_by_both_fingers_and_lets_go_on_open(panda):
    panda.reset(Episode(0, TRIAL, seed=0))
    close, open_ = {"gripper": np.array([1.0], dtype=np.float32)}, {"gripper": np.array([0.0], dtype=np.float32)}
    run(panda, 120, close, frozenset({"gripper"}))
    assert panda.holding is None  # closed on nothing
    assert [o for o in run(panda, 6) if o][-1]["gripper_state"][0] > 0.9
    run(panda, 120, open_, frozenset({"gripper"}))
    tcp, _ = panda.sim.tcp_pose()
    p.resetBasePositionAndOrientation(panda.cubes[1], tcp.tolist(), [0, 0, 0, 1], physicsClientId=panda.client)
    state = [o for o in run(panda, 120, close, frozenset({"gripper"})) if o][-1]
    assert panda.holding == 1
    assert 0.2 < state["gripper_state"][0] < 0.5  # stopped by the 5 cm cube
    np.testing.assert_allclose(state["cube_positions"][1], state["tcp_position"], atol=0.005)  # held in the air
    state = [o for o in run(panda, 120, open_, frozenset({"gripper"})) if o][-1]
    assert panda.holding is None and p.getNumConstraints(physicsClientId=panda.client) == 1  # only the finger gear
    assert state["cube_positions"][1][2] < 0.2  # dropped


def test_a_world_without_a_robot_or_with_a_zero_sensor_rate_is_refused():
    with pytest.raises(ConfigError, match="needs a robot"):
        PyBulletWorld(NodeContext(name="world"))
    with pytest.raises(ConfigError, match=r"world.params.sensor_hz must be in \(0, physics_hz = 240\], not 0"):
        world(sensor_hz=0)
