"""Physics evaluation of a reach node (PPO agent or IK): the stand-in for sim-to-real.

The node drives the arm in PyBullet (DIRECT, velocity-controlled joints, 240 Hz physics) at its
40 Hz rate, from observations read off the simulator's state, with the time since the last
observation measured on the simulated clock and one physics step of compute latency before a new
command takes effect. Goals are drawn uniformly in the robot's stacking region; each episode
starts where the previous one ended (the runtime reaches from its previous target), or from the
ready pose after a failure. An episode lasts `episode_s`; it counts as reached within 5 / 10 mm
when the TCP is that close at its end (so the node must hold the goal), and the time to reach is
the first time it came within 5 mm.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from agentpkg.runtime.robots.models import RobotModel
from agentpkg.runtime.robots.reach_policy import RATE_HZ
from agentpkg.runtime.robots.sim import PHYSICS_HZ, RobotSim

PHYSICS_WHERE = "pybullet 240 Hz physics, random goals in the stacking region"

class ReachNode(Protocol):
    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray: ...


def stacking_goals(model: RobotModel, episodes: int, seed: int) -> np.ndarray:
    low, high = model.workspace.task_box()
    return np.random.default_rng(seed).uniform(low, high, (episodes, 3))


def evaluate_reach(node: ReachNode, model: RobotModel, episodes: int = 200, seed: int = 0,
                   goals: np.ndarray | None = None, episode_s: float = 3.0, latency_substeps: int = 1) -> dict:
    """Runs `node` on `episodes` goals; returns the report dict (fractions in [0, 1])."""
    goals = stacking_goals(model, episodes, seed) if goals is None else np.asarray(goals, dtype=np.float64)
    substeps = int(round(PHYSICS_HZ / RATE_HZ))
    ticks = int(round(episode_s * RATE_HZ))
    sim = RobotSim(model)
    final, times, tilts, failures = [], [], [], []
    try:
        for k, goal in enumerate(goals):
            if hasattr(node, "reset"):
                node.reset()
            reached_at = None
            for tick in range(ticks):
                obs = sim.observe()
                obs["goal"] = goal.astype(np.float32)
                if reached_at is None and np.linalg.norm(obs["tcp_position"] - goal) < 0.005:
                    reached_at = tick / RATE_HZ
                command = node.act(obs)
                sim.step(latency_substeps)
                sim.set_joint_velocity_targets(command)
                sim.step(substeps - latency_substeps)
            pos, rot = sim.tcp_pose()
            d = float(np.linalg.norm(pos - goal))
            final.append(d)
            tilts.append(float(np.degrees(np.arccos(np.clip(-rot[2, 2], -1, 1)))))
            if reached_at is not None and d < 0.005:
                times.append(reached_at)
            if d >= 0.005:
                failures.append({"episode": k, "goal": [round(float(v), 4) for v in goal], "final_distance_m": round(d, 5)})
                sim.reset(model.ready)
    finally:
        sim.close()
    return reach_summary(model.name, final, times, tilts, failures)


def reach_summary(robot: str, final: list[float], times: list[float], tilts: list[float], failures: list[dict]) -> dict:
    """The report's figures from each episode's final distance (m) and tilt (deg), the times to reach
    of the goals reached, and the failures: the same fields however the episodes were run."""
    final_a = np.array(final)
    return {
        "robot": robot,
        "episodes": len(final),
        "within_5mm": float(np.mean(final_a < 0.005)),
        "within_10mm": float(np.mean(final_a < 0.010)),
        "median_time_s": float(np.median(times)) if times else None,
        "median_final_distance_m": float(np.median(final_a)),
        "max_tilt_deg": float(np.max(tilts)),
        "failures": failures,
    }


def physics_evaluation_entries(report: dict) -> list[dict]:
    """The manifest `[[evaluation]]` entries of a physics report."""
    EVALUATOR = "reach_pybullet"  # the registry can re-run this evaluation and certify it (docs/certificates.md)

    details = {"episode_s": 3.0, "median_final_distance_m": report["median_final_distance_m"],
               "max_tilt_deg": report["max_tilt_deg"]}
    entries = [
        {"metric": "within_5mm", "value": report["within_5mm"], "episodes": report["episodes"], "where": PHYSICS_WHERE, "evaluator": EVALUATOR, "details": details},
        {"metric": "within_10mm", "value": report["within_10mm"], "episodes": report["episodes"], "where": PHYSICS_WHERE, "evaluator": EVALUATOR},
    ]
    if report["median_time_s"] is not None:
        entries.append({"metric": "median_time_s", "value": report["median_time_s"], "episodes": report["episodes"], "where": PHYSICS_WHERE,
                        "evaluator": EVALUATOR})
    return entries


def evaluate_agent_folder(folder, episodes: int = 200, seed: int = 0, log=print, model: RobotModel | None = None) -> dict:
    """Evaluates the agent in `folder` in physics and records the result in its manifest. `model`:
    the robot it was trained for, when that came from a file (default: looked up by the
    manifest's `[embodiment].robot`)."""
    from agentpkg.manifests.manifest import load_manifest
    from agentpkg.runtime.robots.lookup import get_robot
    from agentpkg.runtime.robots.reach_policy import ReachPolicy

    folder = Path(folder)
    manifest = load_manifest(folder / "agent.toml")
    model = model or get_robot(manifest.embodiment.robot)
    report = evaluate_reach(ReachPolicy.from_manifest(folder, manifest, model), model, episodes, seed)
    record_evaluation(folder, physics_evaluation_entries(report))
    log(f"{model.name}: physics, {episodes} goals: within 5 mm {report['within_5mm']:.3f}, "
        f"10 mm {report['within_10mm']:.3f}, median time {report['median_time_s']} s")
    return report


def record_evaluation(folder: Path, entries: list[dict]) -> None:
    """Replaces the manifest's evaluation entries that share a `where` and metric with `entries`."""
    from agentpkg.manifests.manifest import Evaluation, dump_manifest, load_manifest

    path = Path(folder) / "agent.toml"
    manifest = load_manifest(path)
    keys = {(e["metric"], e["where"]) for e in entries}
    kept = [e for e in manifest.evaluation if (e.metric, e.where) not in keys]
    manifest.evaluation = kept + [Evaluation.model_validate(e) for e in entries]
    dump_manifest(manifest, path)
