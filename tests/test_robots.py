"""Robot models: FK from the URDFs (batched numpy and PyBullet) against the makers' published poses, the UR DH model,
the registry's errors, and a real grasp of a 5 cm cube in PyBullet."""
from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from agentpkg.manifests.errors import NotFound
from agentpkg.runtime.logic.ik import IKController
from agentpkg.runtime.robots import get_robot
from agentpkg.runtime.robots.kinematics import KinematicChain, ur_dh_forward
from agentpkg.runtime.robots.sim import RobotSim

UR5E_VECTORS = [  # q, flange position in base_link, tool z axis (Universal Robots' DH parameters)
    ([0, -1.5708, 1.5708, -1.5708, -1.5708, 0], (0.4919, 0.1333, 0.4879), (0, 0, -1)),
    ([0, 0, 0, 0, 0, 0], (0.8172, 0.2329, 0.0628), (0, 1, 0)),
    ([0, -1.5708, 0, -1.5708, 0, 0], (0.0000, 0.2329, 1.0794), (0, 1, 0)),
    ([0.5, -1.0, 1.2, -1.8, -1.571, 0.3], (0.5650, 0.4605, 0.3456), (0.0257, 0.0138, -0.9996)),
    ([-1.0, -2.0, -1.5, 0.7, 1.2, -2.0], (-0.1807, 0.5949, 0.5364), (-0.1696, 0.9348, 0.3122)),
]
PANDA_READY_TCP = (0.3070, 0.0000, 0.4853)
UR_DH = dict(a=[0, -0.425, -0.3922, 0, 0, 0], d=[0.1625, 0, 0, 0.1333, 0.0997, 0.0996],
             alpha=[np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0])


@pytest.fixture(scope="module")
def ur5e():
    return get_robot("ur5e")


@pytest.fixture(scope="module")
def panda():
    return get_robot("panda")


def ur_tool0_chain(model):
    return KinematicChain(model.urdf, "tool0", list(model.arm_joints))


@pytest.mark.parametrize("q, flange, z_axis", UR5E_VECTORS)
def test_ur5e_batched_fk_matches_published_vectors(ur5e, q, flange, z_axis):
    pos, rot = ur_tool0_chain(ur5e).forward(np.array(q))
    assert np.abs(pos - flange).max() < 1e-3
    assert np.abs(rot[:, 2] - z_axis).max() < 1e-3


def test_ur5e_pybullet_fk_matches_published_vectors(ur5e):
    sim = RobotSim(ur5e, table=False)
    try:
        for q, flange, z_axis in UR5E_VECTORS:
            sim.reset(np.array(q))
            pos, rot = sim.link_pose("tool0")
            assert np.abs(pos - flange).max() < 1e-3, q
            assert np.abs(rot[:, 2] - z_axis).max() < 1e-3, q
    finally:
        sim.close()


def test_ur5e_urdf_equals_dh_model_on_random_configurations(ur5e):
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (500, 6))
    pos, rot = ur_tool0_chain(ur5e).forward(q)
    dh_pos, dh_rot = ur_dh_forward(q, **UR_DH)
    flip = np.diag([-1.0, -1.0, 1.0])  # ROS base_link is Rz(pi) of the DH base
    assert np.abs(pos - dh_pos @ flip).max() < 1e-6
    assert np.abs(rot - flip @ dh_rot).max() < 1e-6


def test_panda_fk_matches_ready_pose_in_numpy_and_pybullet(panda):
    pos, rot = panda.fk(panda.ready)
    assert np.abs(pos - PANDA_READY_TCP).max() < 1e-3
    assert rot[2, 2] < -0.999  # hand pointing down
    sim = RobotSim(panda, table=False)
    try:
        bullet_pos, _ = sim.tcp_pose()
        assert np.abs(bullet_pos - PANDA_READY_TCP).max() < 1e-3
        for q in np.random.default_rng(1).uniform(panda.lower, panda.upper, (20, 7)):
            sim.reset(q)
            assert np.abs(sim.tcp_pose()[0] - panda.fk(q)[0]).max() < 1e-6
    finally:
        sim.close()


def test_ur5e_tcp_sits_015_m_beyond_tool0_and_points_down_at_ready(ur5e):
    pos, rot = ur5e.fk(ur5e.ready)
    assert np.allclose(pos, np.array([0.4919, 0.1333, 0.4879 - 0.15]), atol=1e-3)
    assert np.allclose(rot[:, 2], [0, 0, -1], atol=1e-3)


def test_workspace_cells_are_reachable_with_the_gripper_down(panda, ur5e):
    from agentpkg.runtime.robots.ik_solver import solve_ik

    for model in (panda, ur5e):
        ws = model.workspace
        cells = np.array([ws.cell_position(i, j, k) for i in range(3) for j in range(3) for k in range(3)])
        top = cells.copy()
        top[:, 2] = ws.z_max
        _, err, axis_err = solve_ik(model, np.concatenate([cells, top]))
        assert err.max() < 1e-4 and axis_err.max() < 1e-4, model.name


def test_unknown_robot_names_the_known_ones():
    with pytest.raises(NotFound) as info:
        get_robot("ur5")
    message = str(info.value)
    assert "Unknown robot 'ur5'" in message and "did you mean 'ur5e'" in message and "panda" in message


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_gripper_closes_on_and_lifts_a_5cm_cube(name):
    model = get_robot(name)
    sim = RobotSim(model)
    try:
        cube_pos = model.workspace.cell_position(1, 1, 0)
        half = model.workspace.cube_size / 2
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=sim.client)
        cube = p.createMultiBody(0.1, col, basePosition=cube_pos.tolist(), physicsClientId=sim.client)
        p.changeDynamics(cube, -1, lateralFriction=1.0, physicsClientId=sim.client)
        ik = IKController(model)

        def move_to(goal, seconds):
            for _ in range(int(seconds * 40)):
                obs = sim.observe()
                obs["goal"] = np.asarray(goal, dtype=np.float32)
                sim.set_joint_velocity_targets(ik.act(obs))
                sim.step(6)

        move_to(cube_pos + [0, 0, 0.12], 1.5)
        move_to(cube_pos, 1.5)
        sim.close_gripper()
        sim.step(120)
        width = sim.gripper_width()
        assert 0.04 < width < 0.06, width  # stopped by the cube, not closed
        move_to(cube_pos + [0, 0, 0.15], 1.5)
        lifted = p.getBasePositionAndOrientation(cube, physicsClientId=sim.client)[0]
        assert lifted[2] > cube_pos[2] + 0.12
    finally:
        sim.close()
