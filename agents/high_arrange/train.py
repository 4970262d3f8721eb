"""Train high_arrange from reward alone, evaluate it on every arrange start, export it, write its manifest and card.

    python -m agentpkg.agents.high_arrange.train                    # the shipped recipe -> agents/high_arrange/
    python -m agentpkg.agents.high_arrange.train --smoke --out /tmp/smoke   # seconds: a tiny run for tests
    python -m agentpkg.agents.high_arrange.train --steps 500000 --seed 1 --out /tmp/run

Training (`agents.high_arrange.learn`) sees only the world's standard starts, its reset/step and its
reward; the planner is imported afterwards, by the evaluation, to report plan lengths against the
optimum. What ships is the network after the last update. Everything the manifest and the card
state is measured here; nothing is typed by hand.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

torch.set_num_threads(1)  # 2 shared cores: a second thread makes every forward pass stall (measured)

import gymnasium  # noqa: E402
import stable_baselines3  # noqa: E402

from agentpkg.agents import grid_package  # noqa: E402
from agentpkg.agents.grid_package import hardware  # noqa: E402
from agentpkg.agents.high_arrange import card  # noqa: E402
from agentpkg.agents.high_arrange.learn import Config, learn, torch_q_function  # noqa: E402
from agentpkg.agents.high_arrange.vecenv import BatchGrid, start_arrays  # noqa: E402
from agentpkg.agents.high_stacking.network import export_onnx  # noqa: E402
from agentpkg.runtime.tasks.stacking import grid  # noqa: E402

HERE = Path(__file__).resolve().parent

CONFIGS = {
    "reward": Config(),
    # Seconds, for tests: a few thousand steps on a sample of the starts.
    "smoke": Config(name="smoke", total_timesteps=3_000, n_envs=16, learning_starts=500, buffer_size=10_000,
                    batch_size=32, gradient_steps=1, eval_every=1_000, net_arch=[64, 64]),
}


def parity_observations(starts: list[dict], n: int = 2048, seed: int = 0) -> np.ndarray:
    """Observations the policy meets: starts plus states of random walks from them (held cubes too)."""
    rng = np.random.default_rng(seed)
    occ, goal, ee = start_arrays(starts)
    pick = rng.choice(len(starts), n)
    world = BatchGrid(n)
    world.set(np.arange(n), occ[pick], goal[pick], ee[pick])
    seen = [world.observation()]
    for _ in range(30):
        world.step(rng.integers(0, grid.N_ACTIONS, n))
        seen.append(world.observation())
    return np.concatenate(seen)[rng.choice(n * 31, n, replace=False)]


def onnx_parity(model, policy: Path, starts: list[dict], tolerance: float = 1e-4) -> dict:
    """Exported ONNX vs the torch Q-network on observations from random walks, and greedy actions."""
    from agentpkg.agents.grid_package import onnx_q_function

    obs = parity_observations(starts)
    onnx_q, torch_q = onnx_q_function(str(policy))(obs), torch_q_function(model)(obs)
    max_dq = float(np.abs(onnx_q - torch_q).max())
    same = bool((onnx_q.argmax(axis=1) == torch_q.argmax(axis=1)).all())
    if max_dq > tolerance or not same:
        raise RuntimeError(f"ONNX export differs from the torch network: max |dq| {max_dq:.2e}, same greedy {same}")
    return {"observations": len(obs), "max_abs_dq": max_dq, "same_greedy": same}


def train(cfg: Config, out: Path, starts: list[dict], time_limit_s: float | None = None,
          claimed: list[dict] | None = None) -> dict:
    """`claimed`: the table starts the registry's evaluator measures, when training saw others too."""
    from agentpkg.agents.grid_package import onnx_q_function
    from agentpkg.agents.high_arrange.evaluate import evaluate, shapes_of

    out.mkdir(parents=True, exist_ok=True)
    model, facts = learn(cfg, starts, shapes_of(starts), time_limit_s)
    # Training is over: from here on the planner may be imported (evaluation reports plan lengths).
    policy = out / "policy.onnx"
    export_onnx(model.q_net, policy)
    parity = onnx_parity(model, policy, starts)
    began = time.perf_counter()
    q_fn = onnx_q_function(str(policy))
    result = evaluate(q_fn, starts)  # what ships is judged through onnxruntime
    # the registry's evaluator (grid_arrange_starts) measures the table starts: claimed on exactly those
    on_arrange = result if claimed is None else evaluate(q_fn, claimed)
    from agentpkg.runtime.tasks.stacking.planner import optimum_summary

    metrics = {"config": asdict(cfg), **facts, "onnx_parity": parity, "evaluation": result,
               "evaluation_arrange": on_arrange, "starts": "arrange" if claimed is None else "any",
               "evaluation_s": time.perf_counter() - began, "optimum": optimum_summary(starts),
               "hardware": hardware()}
    card.write_json(out / "metrics.json", metrics)
    card.plot_curve(out / "training_curve.png", metrics)
    write_manifest(out, cfg, metrics)
    card.write(out / "README.md", metrics)
    return metrics


# The package's version: a new manifest for the same weights is a new version (published versions are
# immutable). 1.0.1: `goal_kinds` declared (every kind).
VERSION = "1.0.1"


def package_fields() -> dict:
    """The manifest's package fields (everything but the training and evaluation facts)."""
    return {
        "name": "high_arrange", "version": VERSION, "level": "high",
        "description": "High-level cube arranging on the 3x3x3 grid world, learned from reward alone: picks "
                       "grasp, release or one of 27 end-effector moves to fill any three stable goal cells "
                       "(a tower, a column of two plus one, three on the table).",
        "tags": ["arranging", "stacking", "dqn", "grid"],
        **grid_package.interface("the three goal cells", card.GOAL_KINDS),
    }


def write_manifest(out: Path, cfg: Config, metrics: dict) -> None:
    from agentpkg.manifests.manifest import AgentManifest, dump_manifest

    result = metrics.get("evaluation_arrange", metrics["evaluation"])
    where = (f"grid world (runtime.worlds.grid), {result['episodes']} arrange starts (every goal shape), "
             "greedy argmax via onnxruntime, 50-step limit")
    evaluation = [{"metric": "success_rate", "value": result["success_rate"], "episodes": result["episodes"],
                   "where": where, "evaluator": "grid_arrange_starts",
                   "details": {s: r["success_rate"] for s, r in result["by_shape"].items()}}]
    if "plan_length_ratio" in result:
        evaluation.append({
            "metric": "plan_length_ratio", "value": result["plan_length_ratio"], "episodes": result["solved"],
            "evaluator": "grid_arrange_starts",
            "where": where + "; summed episode lengths over summed shortest-plan lengths "
                             "(runtime.logic.planner, no releases in the air), solved starts only",
            "details": {k: result[k] for k in ("mean_ratio", "worst_ratio", "optimal_plans", "mean_length",
                                               "mean_optimal_length")},
        })
    if metrics.get("starts") == "any":  # also measured from every stable placement (stacked cubes too)
        every = metrics["evaluation"]
        evaluation.append({
            "metric": "success_rate", "value": every["success_rate"], "episodes": every["episodes"],
            "where": f"grid world, {every['episodes']} starts from every stable placement (stacked cubes "
                     "included) to every other goal, greedy argmax via onnxruntime, 50-step limit",
            "details": {s: r["success_rate"] for s, r in every["by_shape"].items()}})
    hyper = {k: v for k, v in asdict(cfg).items() if k not in ("name", "seed")}
    training = {
        "algorithm": "DQN", "library": "stable-baselines3", "library_version": stable_baselines3.__version__,
        "method": "reward", "method_detail": "the world's reward alone; start curriculum over standard starts "
                                            "(failed ones drawn more often); no planner, demonstrations or HER",
        "config": cfg.name, "steps": metrics["steps"], "wall_time_s": round(metrics["wall_time_s"], 2),
        "hardware": metrics["hardware"], "seed": cfg.seed, "hyperparameters": hyper,
        "versions": {"torch": torch.__version__, "gymnasium": gymnasium.__version__,
                     "numpy": np.__version__, "python": platform.python_version()},
        "notes": (f"from reward alone: SB3 DQN subclass (double-DQN targets, {cfg.n_steps}-step returns) on "
                  f"{cfg.n_envs} batched grid worlds; start curriculum: after each greedy evaluation on every "
                  f"standard start, solved starts drawn with weight {cfg.solved_weight} vs 1 for failed ones; "
                  f"{metrics['gradient_steps']} gradient steps, {metrics['cpu_s']:.1f} CPU s, stopped by "
                  f"{metrics['stopped']}; no planner, demonstrations or computed values"),
    }
    data = {
        **package_fields(),
        "training": training,
        "evaluation": evaluation,
    }
    dump_manifest(AgentManifest.model_validate(data), out / "agent.toml")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="a seconds-long run on every 50th start (tests)")
    parser.add_argument("--steps", type=int, help="env steps (overrides the config)")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--time-limit-s", type=float, help="stop training after this much wall time")
    parser.add_argument("--out", type=Path, default=None, help="folder for policy, manifest, card, curve")
    parser.add_argument("--starts", choices=("arrange", "any"), default="arrange",
                        help="arrange: the 13,776 table starts; any: the 27,060 starts from every stable placement, "
                             "stacked cubes too (what a goal sequence's later phases start from)")
    parser.add_argument("--repackage", action="store_true", help="no training: write the manifest (in --out, else "
                        "the shipped folder) again with this script's package fields, keeping its training facts")
    args = parser.parse_args(argv)
    if args.repackage:
        print(f"wrote {grid_package.repackage(args.out or HERE, package_fields())} ({VERSION})")
        return 0
    if args.smoke and args.out is None:
        parser.error("--smoke writes a throw-away agent: give --out DIR (not the shipped folder)")
    cfg = CONFIGS["smoke" if args.smoke else "reward"]
    if args.steps is not None:
        cfg = replace(cfg, total_timesteps=args.steps)
    if args.seed is not None:
        cfg = replace(cfg, seed=args.seed)
    starts = grid.arrange_starts() if args.starts == "arrange" else grid.any_starts()
    claimed = None if args.starts == "arrange" else grid.arrange_starts()
    if args.smoke:
        starts, claimed = starts[::50], None if claimed is None else claimed[::50]
    out = args.out or HERE
    metrics = train(cfg, out, starts, args.time_limit_s, claimed)
    result = metrics["evaluation"]
    print(f"[done] {metrics['steps']} steps, {metrics['gradient_steps']} gradient steps in "
          f"{metrics['wall_time_s']:.1f} s; success {result['success_rate']:.4f}, plan length ratio "
          f"{result.get('plan_length_ratio')}; wrote {out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
