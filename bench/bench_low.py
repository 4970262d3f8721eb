"""Low level, for every shipped arm: training-sim throughput, reach-node action latency, the reach
recipe's training time and the reach agent's success in PyBullet physics.

Batched (1024-env) kinematic sim vs the same FK and dynamics one env at a time, per env step;
ONNX `ReachPolicy` vs SB3 `predict` and vs the IK node for one observation; the reach agent's
within-5-mm rate in physics on random stacking-region goals against the IK node's on the same
goals. Timings are interleaved (`bench.common.in_rounds`, the order reversed every other round)
and printed with their medians and p25-p75. Each agent's training wall and CPU time are printed as
the recipe recorded them (agent.toml, metrics.json): not re-measured here, so without a baseline.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import Result, compare, in_rounds

AGENTS = Path(__file__).resolve().parent.parent / "agents"


def _env_throughput(robot_name: str) -> Result:
    from agentpkg.runtime.robots import get_robot
    from agentpkg.runtime.robots.reach_sim import BatchedReachSim, ReachTask

    robot = get_robot(robot_name)
    batched = BatchedReachSim(robot, 1024, ReachTask())
    single = BatchedReachSim(robot, 1, ReachTask())
    a_batch = np.zeros((1024, robot.dof))
    a_one = np.zeros((1, robot.dof))

    def step_batched():
        batched.step(a_batch)

    def step_one_at_a_time():  # 64 envs' worth of single-env steps, scaled below
        for _ in range(64):
            single.step(a_one)

    samples = in_rounds({"batched": step_batched, "single": step_one_at_a_time}, 10, warmup=1)
    per_step = {"batched": [s / 1024 for s in samples["batched"]], "single": [s / 64 for s in samples["single"]]}
    return compare(f"reach sim {robot_name}: one env step, 1024 envs batched", per_step["batched"], per_step["single"],
                   "one env at a time", scale=1e6, unit="us/step")


def _latency(robot_name: str) -> list[Result]:
    import torch

    from agentpkg.agents.common_reach import PPOConfig, ReachVecEnv, export_onnx, make_model
    from agentpkg.runtime.logic.ik import IKController
    from agentpkg.runtime.robots import get_robot
    from agentpkg.runtime.robots.reach_policy import ReachPolicy
    from agentpkg.runtime.robots.reach_sim import BatchedReachSim, ReachFeatures
    from agentpkg.runtime.robots.sim import RobotSim

    torch.set_num_threads(1)
    robot = get_robot(robot_name)
    cfg = PPOConfig.default()
    cfg.batch_size = 2048  # = 64 envs * n_steps: only the network matters here
    norm = ReachFeatures.fit(robot, cfg.task, n=256, steps=4)
    model = make_model(cfg, ReachVecEnv(robot, 64, cfg.task, norm), seed=0)
    raw = BatchedReachSim(robot, 1, cfg.task).observe()
    features = norm(raw)
    with tempfile.TemporaryDirectory() as tmp:
        export_onnx(model, norm, robot, Path(tmp) / "policy.onnx")
        policy = ReachPolicy(Path(tmp) / "policy.onnx", robot)
        sim = RobotSim(robot, table=False)
        obs = sim.observe()
        obs["goal"] = robot.workspace.cell_position(1, 1, 1).astype(np.float32)
        ik = IKController(robot)

        def ik_new_goal():  # a fresh goal every call: the full IK solve, no warm solution
            ik.reset()
            ik.act(obs)

        fast = in_rounds({"onnx": lambda: policy.act(obs), "sb3": lambda: model.predict(features, deterministic=True),
                          "ik_hold": lambda: ik.act(obs)}, 300, warmup=10)
        # the full IK solve is slower: fewer rounds, beside the ONNX act again
        solve = in_rounds({"onnx": lambda: policy.act(obs), "ik_new": ik_new_goal}, 30, warmup=2)
        sim.close()
    return [
        compare(f"reach node {robot_name}: ONNX act latency", fast["onnx"], fast["sb3"], "SB3 predict", scale=1e6,
                unit="us"),
        compare(f"reach node {robot_name}: IK act, new goal", solve["ik_new"], solve["onnx"], "ONNX act", scale=1e6,
                unit="us"),
        compare(f"reach node {robot_name}: IK act, same goal", fast["ik_hold"], fast["onnx"], "ONNX act", scale=1e6,
                unit="us"),
    ]


def _print_training_facts(robot_name: str) -> None:
    """Wall time from the manifest; process CPU time from metrics.json (the cores are shared, so
    the CPU time says what the run itself cost). Recorded by the recipe, not re-measured here."""
    import json

    from agentpkg.manifests.manifest import load_manifest

    folder = AGENTS / f"low_reach_{robot_name}"
    if not (folder / "agent.toml").is_file():
        return
    training = load_manifest(folder / "agent.toml").training
    cpu = json.loads((folder / "metrics.json").read_text()).get("cpu_time_s")
    print(f"# low_reach_{robot_name} training, as recorded (not measured here, no baseline): "
          f"{training.wall_time_s:.0f} s wall" + (f", {cpu:.0f} s process CPU" if cpu is not None else "")
          + f", {training.steps} steps, {training.hardware}", flush=True)


PHYSICS_GOALS = 20  # per arm: ~1 s of DIRECT physics each for the agent and for the IK baseline


def _physics_success(robot_name: str) -> list[Result]:
    """The shipped agent's within-5-mm rate in PyBullet vs the IK node's on the same goals."""
    from agentpkg.manifests.manifest import load_manifest
    from agentpkg.runtime.logic.ik import IKController
    from agentpkg.runtime.robots import get_robot
    from agentpkg.runtime.robots.reach_eval import evaluate_reach, stacking_goals
    from agentpkg.runtime.robots.reach_policy import ReachPolicy

    folder = AGENTS / f"low_reach_{robot_name}"
    if not (folder / "agent.toml").is_file():
        return []
    robot = get_robot(robot_name)
    goals = stacking_goals(robot, PHYSICS_GOALS, seed=7)
    agent = evaluate_reach(ReachPolicy.from_manifest(folder, load_manifest(folder / "agent.toml"), robot), robot, goals=goals)
    ik = evaluate_reach(IKController(robot), robot, goals=goals)
    return [Result(f"low_reach_{robot_name}: physics within 5 mm", agent["within_5mm"], "fraction", ik["within_5mm"],
                   "IK node, same goals", agent["within_5mm"] / max(ik["within_5mm"], 1e-9), goal=">= 0.99",
                   note=f"{PHYSICS_GOALS} goals, median final {agent['median_final_distance_m'] * 1000:.1f} mm")]


def shipped_arms() -> list[str]:
    """Every arm in the shipped robots folder (a user's robots are not benchmarked)."""
    from agentpkg.runtime.robots.models import SHIPPED_DIR

    return sorted(path.parent.name for path in SHIPPED_DIR.glob("*/robot.toml"))


def run() -> list[Result]:
    start = time.perf_counter()
    results: list[Result] = []
    for robot_name in shipped_arms():
        _print_training_facts(robot_name)
        results.append(_env_throughput(robot_name))
        results.extend(_latency(robot_name))
        results.extend(_physics_success(robot_name))
    print(f"# bench_low took {time.perf_counter() - start:.0f} s", flush=True)
    return results
