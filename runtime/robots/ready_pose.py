"""A ready pose for a robot description (`runtime robot ready`): the tool pointing straight down over
the workspace centre, above the lift height, with the joints as far from their limits as gripper-down
IK from many random starts finds.

The pose is what robot.toml's `[arm] ready` needs: the robot check wants the tool down there, the
reach recipe starts episodes around it and the IK seeds from it. Every restart that reaches the
target (within `REACHED_M` and `REACHED_AXIS`) is a candidate; the one whose tightest joint is
furthest from a limit, as a fraction of that joint's half-range, wins, and is refined and rounded to
`DECIMALS` places as it will be pasted (its TCP error and tool angle are those of the rounded values).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.identifiers import show

CLEARANCE = 0.05  # m above the lift height (workspace.z_max): the TCP's height at the ready pose
RESTARTS = 64
REACHED_M = 1e-4  # a restart within this of the target, ...
REACHED_AXIS = 1e-5  # ... and this close to gripper-down (1 - cos: about 0.26 degrees), reached it
DECIMALS = 4


@dataclass(frozen=True)
class ReadyPose:
    q: np.ndarray  # rounded to DECIMALS, as printed
    target: np.ndarray  # m, in base_link
    tcp_error_m: float  # of the rounded pose
    axis_degrees: float  # the tool axis from straight down, at the rounded pose
    margins: np.ndarray  # to the nearer limit, per joint (rad, or m for a prismatic joint)
    margin_fraction: float  # the smallest margin as a fraction of its joint's half-range
    tightest: str  # that joint
    reached: int  # restarts that reached the target
    restarts: int

    def line(self) -> str:
        """The robot.toml line: `ready = [...]`."""
        return "ready = [" + ", ".join(f"{round(float(v), DECIMALS) + 0.0:g}" for v in self.q) + "]"


def ready_target(model, height: float | None = None) -> np.ndarray:
    """Over the workspace centre, `CLEARANCE` above the lift height (or at `height` m)."""
    ws = model.workspace
    return np.array([ws.center[0], ws.center[1], ws.z_max + CLEARANCE if height is None else height])


def margin_fractions(model, q: np.ndarray) -> np.ndarray:
    """[..., dof]: each joint's distance to its nearer limit over its half-range (1 at the middle, 0 at a limit)."""
    half = (model.upper - model.lower) / 2
    return np.minimum(q - model.lower, model.upper - q) / half


def _axis_degrees(rot: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, -float(rot[2, 2])))))


def find_ready_pose(model, height: float | None = None, restarts: int = RESTARTS, seed: int = 0) -> ReadyPose:
    """The ready pose with the largest limit margin among the restarts that reach `ready_target`;
    a `ManifestError` saying by how much the best restart missed when none does."""
    from agentpkg.runtime.robots.ik_solver import solve_ik, solve_ik_restarts

    target = ready_target(model, height)
    q, err, axis = solve_ik_restarts(model, target, restarts, seed=seed)
    q, err, axis = q[0], err[0], axis[0]
    q_ready, err_ready, axis_ready = solve_ik(model, target[None], model.ready[None], iterations=300)
    q, err, axis = np.vstack([q, q_ready]), np.append(err, err_ready), np.append(axis, axis_ready)
    reached = (err < REACHED_M) & (axis < REACHED_AXIS)
    if not reached.any():
        best = int(np.argmin(err + (axis > REACHED_AXIS)))
        x, y, z = target
        raise ManifestError(
            f"{show(model.source or model.name, 120)}: no ready pose found for '{show(model.name)}': gripper-down "
            f"IK from {len(err)} starts reaches ({x:.3f}, {y:.3f}, {z:.3f}) m (over the workspace centre) at best "
            f"{err[best] * 1000:.1f} mm away, {math.degrees(math.acos(max(-1.0, min(1.0, 1 - axis[best])))):.1f} "
            "degrees from straight down",
            hint="Move workspace.center within the arm's reach, or give another --height; check that tcp.link's "
                 "z axis leaves the tool (docs/robots.md).")
    candidates = np.flatnonzero(reached)
    fractions = margin_fractions(model, q[candidates]).min(axis=1)
    chosen = q[candidates[int(np.argmax(fractions))]]
    chosen, _, _ = solve_ik(model, target[None], chosen[None], iterations=200, tol=1e-8)
    rounded = np.clip(np.round(chosen[0], DECIMALS), model.lower, model.upper)
    pos, rot = model.fk(rounded)
    margins = np.minimum(rounded - model.lower, model.upper - rounded)
    fraction = margin_fractions(model, rounded)
    return ReadyPose(q=rounded, target=target, tcp_error_m=float(np.linalg.norm(pos - target)),
                     axis_degrees=_axis_degrees(rot), margins=margins, margin_fraction=float(fraction.min()),
                     tightest=model.arm_joints[int(np.argmin(fraction))], reached=int(reached.sum()),
                     restarts=len(err))
