"""The `agent.toml` of a reach agent, built from a training run's facts (never typed by hand)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from agentpkg.runtime.robots.models import RobotModel
from agentpkg.runtime.robots.reach_policy import ACTION_PORT, INPUT_PORTS, RATE_HZ, reach_ports

SIM_WHERE = "training simulation, random goals"


def _time_note(facts: dict) -> str:
    """CPU vs wall time (and the threads and load), so a reader can tell a slow run from a busy machine."""
    if "cpu_time_s" not in facts:
        return ""
    cpu, wall, threads = facts["cpu_time_s"], facts["wall_time_s"], facts.get("threads", 1)
    load = [v for v in (facts.get("load_average") or {}).values() if v is not None]
    if load:  # more runnable work than this run's threads: others shared the cores
        busy = max(load) > threads + 0.5
    else:  # older runs, one thread: less CPU than wall time
        busy = cpu < 0.9 * wall
    note = f"process CPU time {cpu} s over {wall} s wall{' (the cores were shared with other jobs)' if busy else ''}"
    if threads > 1:
        note += f"; PPO's update on {threads} gradient-shard threads (agents/sharded_ppo.py)"
    if load:
        note += f"; 1-minute load average {facts['load_average']['start']} at the start, {facts['load_average']['end']} at the end"
    return note


def _tcp_text(robot: RobotModel) -> str:
    """The TCP as a reader finds it in the robot file: a link, or an offset from one."""
    offset = float(np.linalg.norm(getattr(robot, "tcp_offset", (0.0, 0.0, 0.0))))
    return f"{offset:g} m from {robot.tcp_link}" if offset else robot.tcp_link


# The version a reach agent trained with today's recipe gets. A retrained policy is a new package, and
# published versions are immutable: bump this whenever the recipe (and so the weights) or the manifest
# it writes changes (each version's recipe: docs/robots.md).
RECIPE_VERSION = "1.1.1"
DESCRIPTION_FILE = "robot_description.json"  # the canonical form of the robot description trained on


# Where the reach recipe's package identity comes from unless the run's `--name`, `--version`,
# `--author`, `--license` (kept in metrics.json as facts["package"]) say otherwise.
DEFAULT_AUTHORS = ("agentpkg",)
DEFAULT_LICENSE = "Apache-2.0"
METHOD_DETAIL = "PPO on the reach reward in the batched kinematic simulation (distance, holding, orientation terms)"


def default_name(robot: RobotModel) -> str:
    """`low_reach_<robot>`: robot names may hold '-', agent names may not."""
    return f"low_reach_{robot.name.replace('-', '_')}"


def reach_manifest_dict(robot: RobotModel, facts: dict, evaluation: list[dict] | None = None,
                        version: str | None = None) -> dict:
    """`version`: None takes the run's `--version` (facts["package"]), else `RECIPE_VERSION`."""
    from agentpkg.runtime.robots.pin import description_digest

    package = facts.get("package") or {}
    name = package.get("name") or default_name(robot)
    version = version or package.get("version") or RECIPE_VERSION
    sim = facts["sim_eval"]
    evals = [
        {"metric": "within_5mm", "value": sim["within_5mm"], "episodes": sim["episodes"], "where": SIM_WHERE},
        {"metric": "within_10mm", "value": sim["within_10mm"], "episodes": sim["episodes"], "where": SIM_WHERE},
    ]
    evals += [e for e in (evaluation or []) if e["where"] != SIM_WHERE]
    return {
        "name": name,
        "version": version,
        "level": "low",
        "description": (
            f"PPO reach agent for the {robot.name}: joint velocity targets that bring the TCP "
            f"({_tcp_text(robot)}) to a 3D goal in base_link with the gripper pointing down, and hold it there."
        ),
        "license": package.get("license") or DEFAULT_LICENSE,
        "authors": list(package.get("authors") or DEFAULT_AUTHORS),
        "tags": ["reach", "ppo", robot.name],
        "files": ["README.md", "metrics.json", DESCRIPTION_FILE, "training_curve.png"],
        "rate": {"hz": RATE_HZ, "tolerance": 0.05, "mode": "periodic"},
        "embodiment": {"robot": robot.name, "joints": list(robot.arm_joints), "dof": robot.dof,
                       "description_sha256": description_digest(robot), "description_file": DESCRIPTION_FILE},
        "policy": {
            "file": "policy.onnx", "format": "onnx", "output": "action", "action": ACTION_PORT,
            "transform": "identity", "inputs": [{"name": "obs", "ports": list(INPUT_PORTS)}],
        },
        "ports": reach_ports(robot),
        "training": {
            "algorithm": "PPO", "library": "stable-baselines3",
            "library_version": facts["versions"]["stable-baselines3"],
            "method": "reward", "method_detail": METHOD_DETAIL,  # manifests.manifest.TRAINING_METHODS
            "config": facts["config"],
            "steps": facts["steps"], "wall_time_s": facts["wall_time_s"], "cpu_time_s": facts.get("cpu_time_s"),
            "hardware": facts["hardware"],
            "seed": facts["seed"], "versions": facts["versions"], "hyperparameters": facts["hyperparameters"],
            "notes": _time_note(facts),
        },
        "evaluation": evals,
    }


def write_reach_manifest(folder: Path, robot: RobotModel, facts: dict, version: str | None = None) -> None:
    """Writes `folder/agent.toml` and the robot description's canonical form beside it, keeping
    physics evaluations already recorded there."""
    from agentpkg.manifests.manifest import AgentManifest, dump_manifest, load_manifest
    from agentpkg.manifests.package_io.files import write_atomic
    from agentpkg.runtime.robots.pin import canonical_description, canonical_json

    path = Path(folder) / "agent.toml"
    previous = []
    if path.exists():
        previous = [e.model_dump(mode="json") for e in load_manifest(path).evaluation]
    data = reach_manifest_dict(robot, facts, previous, version)
    write_atomic(Path(folder) / DESCRIPTION_FILE, (canonical_json(canonical_description(robot)) + "\n").encode())
    dump_manifest(AgentManifest.model_validate(data), path)


def rewrite_reach_manifest(folder: Path, robot: RobotModel, version: str | None) -> None:
    """A trained agent's manifest and card written again from its `metrics.json` (no retraining), under
    a new `version` (None: the run's own `--version`, else the recipe's): what changes a package without
    changing its weights (published versions are immutable)."""
    import json

    from agentpkg.agents.low_reach.card import write_card

    facts = json.loads((Path(folder) / "metrics.json").read_text())
    write_reach_manifest(folder, robot, facts, version)
    write_card(folder)


def main(argv: list[str] | None = None) -> None:
    """`python -m agentpkg.agents.low_reach.manifest FOLDER --robot NAME --version X.Y.Z`: `rewrite_reach_manifest`."""
    import argparse

    from agentpkg.runtime.robots.lookup import get_robot

    args = argparse.ArgumentParser(description=rewrite_reach_manifest.__doc__)
    args.add_argument("folder", type=Path)
    args.add_argument("--robot", required=True, help="the robot the agent was trained on (name or robot.toml)")
    args.add_argument("--version", default=RECIPE_VERSION)
    parsed = args.parse_args(argv)
    rewrite_reach_manifest(parsed.folder, get_robot(parsed.robot), parsed.version)
    print(f"wrote {parsed.folder / 'agent.toml'} ({parsed.version}) and {parsed.folder / DESCRIPTION_FILE}")


if __name__ == "__main__":
    main()
