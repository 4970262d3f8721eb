"""The checks of a robot description that need its kinematics: the workspace reached by IK, and
PyBullet agreeing with our FK. `runtime.robots.description` runs the first on every load;
`runtime robot check` and the tests run both.
"""
from __future__ import annotations

import math

import numpy as np

from agentpkg.manifests.problems import Problem, Where
from agentpkg.runtime.robots.urdf_tree import URDF

DOWN_TOLERANCE = 1e-3  # 1 - cos(angle) between the tool axis and straight down: about 2.6 degrees
IK_TOLERANCE = 1e-3  # m: a workspace goal the gripper-down IK misses by more is unreachable
WORKSPACE = Where(field=("workspace",), label="workspace")


def training_region(model) -> tuple[np.ndarray, np.ndarray]:
    """The box the reach recipe draws its goals from (`reach_sim.ReachTask`'s margins around the task's
    region), which the reach agents also declare their goal port valid over."""
    from agentpkg.runtime.robots.reach_sim import ReachTask

    task = ReachTask()
    return model.workspace.goal_box(task.goal_margin, task.goal_z_margin)


def workspace_goals(model) -> list[tuple[str, np.ndarray]]:
    """The points the arm's task needs reached (its workspace's `goals()`: for stacking, every cube centre
    of every cell and level and the lift height above each cell), and the eight corners of the region
    the reach agents are trained on."""
    goals = list(model.workspace.goals())
    low, high = training_region(model)
    for x, near in ((low[0], "near"), (high[0], "far")):
        for y, side in ((low[1], "right"), (high[1], "left")):
            for z, level in ((low[2], "bottom"), (high[2], "top")):
                goals.append((f"training region corner ({near}, {side}, {level})", np.array([x, y, z])))
    return goals


def workspace_problems(model, seeds: int = 4, restarts: int = 48) -> list[Problem]:
    """Gripper-down IK at every goal of `workspace_goals`, re-seeded near the ready pose where its seed
    fails, then from `restarts` random configurations where those fail too: a goal is unreachable only
    when none of them reaches it."""
    from agentpkg.runtime.robots.ik_solver import solve_ik, solve_ik_restarts

    labels, points = zip(*workspace_goals(model))
    points = np.array(points)
    q, err, axis = solve_ik(model, points, iterations=200)
    rng = np.random.default_rng(0)
    for _ in range(seeds):
        bad = (err > IK_TOLERANCE) | (axis > DOWN_TOLERANCE)
        if not bad.any():
            break
        seed = model.ready + rng.uniform(-0.5, 0.5, (int(bad.sum()), model.dof))
        q2, err2, axis2 = solve_ik(model, points[bad], np.clip(seed, model.lower, model.upper), iterations=300)
        better = err2 + axis2 < err[bad] + axis[bad]
        idx = np.flatnonzero(bad)[better]
        err[idx], axis[idx] = err2[better], axis2[better]
    bad = np.flatnonzero((err > IK_TOLERANCE) | (axis > DOWN_TOLERANCE))
    if bad.size:
        _, err2, axis2 = solve_ik_restarts(model, points[bad], restarts)
        # the best restart: one that points down if any does, then the nearest
        best = np.argmin(err2 + (axis2 > DOWN_TOLERANCE), axis=1)
        err3, axis3 = err2[np.arange(bad.size), best], axis2[np.arange(bad.size), best]
        better = err3 + (axis3 > DOWN_TOLERANCE) < err[bad] + (axis[bad] > DOWN_TOLERANCE)
        err[bad[better]], axis[bad[better]] = err3[better], axis3[better]
    problems = []
    for label, point, e, a in zip(labels, points, err, axis):
        if e > IK_TOLERANCE or a > DOWN_TOLERANCE:
            x, y, z = point
            why = f"misses it by {e * 1000:.1f} mm" if e > IK_TOLERANCE else \
                f"reaches it only {math.degrees(math.acos(max(-1.0, min(1.0, 1 - a)))):.1f} degrees from gripper-down"
            problems.append(Problem(WORKSPACE, f"{label} at ({x:.3f}, {y:.3f}, {z:.3f}) m is out of reach: "
                                    f"gripper-down IK {why}"))
    if problems:
        problems.append(Problem(WORKSPACE, f"{len(problems)} of {len(labels)} goals unreachable: move workspace.center "
                        "(towards the base for far cells, away from it for near ones), shrink workspace.pitch or "
                        "lower workspace.lift_clearance (the training region's corners lie 5 cm beyond the outer "
                        "cells and 10 cm above the lift height); a ready pose nearer the workspace helps the IK too"))
    return problems


def pybullet_fk_error(model, samples: int = 20, seed: int = 0) -> tuple[list[Problem], float, int]:
    """What PyBullet says: (problems, the largest TCP difference from our FK in m, configurations).

    PyBullet must load the URDF, have every named joint and link, and its link state must equal
    our FK (within 1e-6 m) at the ready pose and on `samples` random configurations."""
    from agentpkg.runtime.robots.sim import RobotSim, p

    try:
        sim = RobotSim(model, table=False)
    except (p.error, KeyError) as error:
        return [Problem(URDF, f"PyBullet cannot load {model.urdf.name} with these joints and links ({error})")], \
            math.nan, 0
    try:
        worst = 0.0
        configs = [model.ready] + list(np.random.default_rng(seed).uniform(model.lower, model.upper, (samples, model.dof)))
        for q in configs:
            sim.reset(np.asarray(q))
            worst = max(worst, float(np.abs(sim.tcp_pose()[0] - model.fk(np.asarray(q))[0]).max()))
    finally:
        sim.close()
    if worst > 1e-6:
        return [Problem(URDF, f"PyBullet's TCP differs from the URDF's FK by {worst:.2e} m on {len(configs)} "
                "configurations: the URDF holds something our FK reads differently (report it, with the URDF)")], \
            worst, len(configs)
    return [], worst, len(configs)


