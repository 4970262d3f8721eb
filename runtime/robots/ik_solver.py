"""Damped-least-squares IK on the batched URDF kinematics: TCP position plus gripper pointing down.

Used by the IK logic node (`runtime.logic.ik`) and by the training simulation to build start
configurations across the workspace. The orientation task constrains only the tool's z axis
(rotation about it is free), so the 6-DOF UR5e keeps one redundant direction and the Panda two.
"""
from __future__ import annotations

import numpy as np

from agentpkg.runtime.robots.models import RobotModel

DOWN = np.array([0.0, 0.0, -1.0])


def task_error(pos: np.ndarray, rot: np.ndarray, goal: np.ndarray, rot_weight: float) -> tuple[np.ndarray, np.ndarray]:
    """[..., 6] error (position, weighted axis error) and the projector that frees the tool yaw."""
    z = rot[..., :, 2]
    ang = np.cross(z, DOWN)  # rotation that turns z onto DOWN (|.| = sin of the angle)
    # z and DOWN anti-parallel: cross is zero; push about x so the solver leaves the saddle.
    flipped = (z @ DOWN) < -0.999
    ang = np.where(flipped[..., None], np.array([1.0, 0.0, 0.0]), ang)
    P = np.eye(3) - z[..., :, None] * z[..., None, :]
    return np.concatenate([goal - pos, rot_weight * ang], -1), P


def dls_step(model: RobotModel, q: np.ndarray, goal: np.ndarray, damping: float = 0.02,
             rot_weight: float = 0.3, max_step: float = 0.3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One damped-least-squares update for a batch: (new q, position error norm, axis error 1-cos)."""
    J, pos, rot = model.chain.jacobian(q)
    e, P = task_error(pos, rot, goal, rot_weight)
    Jw = rot_weight * (P @ J[..., 3:, :])
    Jt = np.concatenate([J[..., :3, :], Jw], -2)
    JJt = Jt @ np.swapaxes(Jt, -1, -2) + (damping ** 2) * np.eye(6)
    dq = (np.swapaxes(Jt, -1, -2) @ np.linalg.solve(JJt, e[..., None]))[..., 0]
    scale = np.minimum(1.0, max_step / (np.abs(dq).max(-1, keepdims=True) + 1e-12))
    q_new = np.clip(q + dq * scale, model.lower, model.upper)
    return q_new, np.linalg.norm(goal - pos, axis=-1), 1.0 + rot[..., 2, 2]


def solve_ik(model: RobotModel, goal: np.ndarray, q0: np.ndarray | None = None, iterations: int = 100,
             tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched gripper-down IK from q0 (ready pose by default): (q, position error m, 1-cos axis error)."""
    goal = np.asarray(goal, dtype=np.float64)
    q = np.broadcast_to(model.ready if q0 is None else q0, goal.shape[:-1] + (model.dof,)).astype(np.float64)
    for _ in range(iterations):
        q, err, _ = dls_step(model, q, goal)
        if err.size and err.max() < tol:
            break
    pos, rot = model.fk(q)
    return q, np.linalg.norm(goal - pos, axis=-1), 1.0 + rot[..., 2, 2]


def random_configurations(model: RobotModel, n: int, rng: np.random.Generator) -> np.ndarray:
    """n configurations drawn uniformly within the limits (a joint wider than a full turn within ±π)."""
    low, high = np.maximum(model.lower, -np.pi), np.minimum(model.upper, np.pi)
    return rng.uniform(low, high, (n, model.dof))


def solve_ik_restarts(model: RobotModel, goal: np.ndarray, restarts: int, seed: int = 0,
                      iterations: int = 300) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gripper-down IK from `restarts` random configurations per goal, for goals [G, 3]: every solution,
    (q [G, restarts, dof], position error [G, restarts] m, axis error 1-cos [G, restarts])."""
    goal = np.asarray(goal, dtype=np.float64).reshape(-1, 3)
    seeds = random_configurations(model, len(goal) * restarts, np.random.default_rng(seed))
    q, err, axis = solve_ik(model, np.repeat(goal, restarts, axis=0), seeds, iterations=iterations)
    return (q.reshape(len(goal), restarts, model.dof), err.reshape(len(goal), restarts),
            axis.reshape(len(goal), restarts))
