"""The agent card (README.md) and training curve of high_arrange, generated from the run's metrics.

Fixed text about the task and the recipe, the figures filled in from `metrics.json`, so the card
always describes the run that produced the shipped policy. `python -m agentpkg.agents.high_arrange.card`
re-renders README.md and the curve from metrics.json.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from agentpkg.manifests.package_io.files import write_atomic
from agentpkg.runtime.tasks.stacking import grid

# The goal kinds it solves (`goal_kinds` in agent.toml; manifests/goals.py): trained and evaluated on the
# arrange starts of every kind.
GOAL_KINDS = grid.SHAPES


def write_json(path: Path, data: dict) -> None:
    write_atomic(path, (json.dumps(data, indent=2) + "\n").encode("utf-8"))

TEMPLATE = """# high_arrange — the high-level cube-arranging agent, learned from reward alone

**Learned from: reward alone.** No planner, no transition tables, no value iteration, no
demonstrations; the world was a black box with reset (to its standard starts only) and step, and
its reward. Start curriculum: every {eval_every:,} env steps the current greedy policy is run from
all {n_starts:,} standard starts, and resets then draw the starts it failed on {inv_weight:g}× as
often as the ones it solved. No hindsight relabelling.

A DQN (stable-baselines3) that arranges three cubes into any stable three-cell goal on the discrete
3×3×3 grid world: a tower (9 goals), a column of two plus one cube on the table (72) or three cubes on
the table (84). It has `high_stacking`'s ports and rate, so a stack swaps one for the other in one
line; the tower goals are `high_stacking`'s task.

- policy: `policy.onnx`, input `obs` float32 `[B,3,3,3,3]` → output `q` float32 `[B,29]`;
  the action is `argmax(q)` (manifest: `transform = "argmax"`).
- trained by `python -m agentpkg.agents.high_arrange.train` (config `{config}`, seed {seed}); facts in
  `agent.toml`, the full evaluation in `metrics.json`, the curve in `training_curve.png`.
- goal kinds: {goal_kinds} (`goal_kinds` in `agent.toml`), so `runtime run --episodes N` on its
  stacks draws every kind.

## Results (measured by the training run; onnxruntime, greedy, 50-step limit)

{results}

![training curve](training_curve.png)

## The world

`runtime/worlds/grid.py` (rules and rewards documented in `agents/high_stacking/README.md`): the
observation `[channel, r, c, h]` with channels cubes (the held cube left out), end-effector, goal
cells; 29 actions (grasp, release, 27 one-cell moves); reward {step} per step, {place:+} whenever a
cube comes to rest in a goal cell and {neg_place} when one leaves it, {air} for a release in the air,
{success:+} on success (the cubes fill the goal cells, the EE holds none). {starts_text} Shortest plans
(BFS planner, no releases in the air; used for this report only): {opt_min}–{opt_max} steps,
{opt_mean:.2f} on average.

## How it was trained (`agents/high_arrange/learn.py`)

1. **World**: {n_envs} copies of the world stepped together in numpy (`vecenv.py`), an SB3 `VecEnv`;
   a parity test steps it against `grid.transition` on random action sequences from random starts
   (same observation, reward and termination every step).
2. **Network**: an end-effector-centred view built inside the network from fixed ops (`network.py`):
   a 5×5×5 window around the EE of "goal cell filled", "goal cell empty", "cube off the goal" and
   inside-the-grid, plus a holding flag and the filled-goal count, then an MLP {net_arch} → 29.
3. **Algorithm**: SB3 `DQN` subclassed (`dqn.py`) for double-DQN targets and per-env ε-greedy
   exploration; SB3's own {n_steps}-step replay buffer ({buffer:,} transitions), γ = {gamma}, Huber
   loss, Adam lr {lr:g} decaying linearly to {lr_end:g}, batch {batch}, {gsteps} gradient steps per
   batch-world step ({n_envs} transitions), target network copied every {tui:,} env steps, ε {eps0}
   → {eps1} over the first {expfrac:.0%} of the {budget:,}-step budget. Training stops early once
   greedy success on every start reaches {stop:g}. **The shipped weights are the ones after the
   last update** (no checkpoint selection).
"""


def _results(m: dict) -> str:
    r = m["evaluation"]
    lines = ["| figure | value |", "|---|---|",
             f"| greedy success, all shapes | {r['success_rate']:.4f} ({r['solved']:,}/{r['episodes']:,}) |"]
    for shape, s in r["by_shape"].items():
        lines.append(f"| greedy success, {shape} goals | {s['success_rate']:.4f} ({s['solved']:,}/{s['episodes']:,}) |")
    if "plan_length_ratio" in r:
        lines += [
            f"| plan-length ratio, summed length / summed optimum (solved starts) | {r['plan_length_ratio']:.4f} |",
            f"| plan-length ratio, mean of per-start ratios | {r['mean_ratio']:.4f} (worst {r['worst_ratio']:.2f}) |",
            f"| starts solved with a shortest plan | {r['optimal_plans']:,} |",
            f"| mean episode length (mean optimum, all starts) | {r['mean_length']:.2f} ({r['mean_optimal_length']:.2f}) |",
        ]
        for shape, s in r["by_shape"].items():
            if "plan_length_ratio" in s:
                lines.append(f"| plan-length ratio, {shape} goals | {s['plan_length_ratio']:.4f} |")
    first = m.get("first_99")
    lines += [
        f"| training wall time | {m['wall_time_s']:.1f} s ({m['cpu_s']:.1f} CPU s; {m['eval_s']:.1f} s of it "
        f"the curriculum's greedy evaluations), stopped by {m['stopped']}"
        + (f"; 1-min load average {m['load_average_1min_at_end']:.1f} on {m['cpu_count']} cores at the end"
           if "load_average_1min_at_end" in m else "") + " |",
        f"| env steps; gradient steps; episodes | {m['steps']:,}; {m['gradient_steps']:,}; {m['episodes']:,} |",
        "| first evaluation at ≥ 99% success | " + (f"{first['wall_s']:.1f} s, {first['steps']:,} env steps"
                                                    if first else "not reached") + " |",
        f"| hardware | {m['hardware']} |",
    ]
    parity = m.get("onnx_parity")
    if parity:
        lines.append(f"| ONNX vs torch, max abs Δq over {parity['observations']:,} observations | "
                     f"{parity['max_abs_dq']:.1e} (same greedy action: {parity['same_greedy']}) |")
    curve = m.get("curve") or []
    if curve:
        lines += ["", "Greedy success during training (env steps: success): "
                  + ", ".join(f"{p['steps']:,}: {p['success_rate']:.3f}" for p in curve) + "."]
    failed = r.get("failed_starts") or []
    if failed:
        lines += ["", f"Unsolved starts (first {len(failed)}): "
                  + "; ".join(f"cubes {s['cubes']} → goal {s['goal_cells']}" for s in failed) + "."]
    return "\n".join(lines)


def plot_curve(path: Path, m: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = m.get("curve") or []
    fig, ax = plt.subplots(figsize=(6, 3.6))
    steps = [p["steps"] for p in curve]
    ax.plot(steps, [p["success_rate"] for p in curve], marker="o", label="all starts")
    for shape in grid.SHAPES:
        if curve and shape in curve[0]["by_shape"]:
            ax.plot(steps, [p["by_shape"][shape] for p in curve], linestyle="--", label=f"{shape} goals")
    ax.axhline(0.99, color="grey", linewidth=0.8, linestyle=":")
    ax.set(xlabel="env steps", ylabel="greedy success", ylim=(-0.05, 1.05),
           title=f"high_arrange from reward ({m['config']['name']}, {m['wall_time_s']:.0f} s)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


TABLE_STARTS = ("Standard starts (`grid.arrange_starts()`): the 84 placements of three cubes on distinct table "
                "cells × 165 goals, less the 84 already solved = {n:,}, the EE at home.")
ANY_STARTS = ("Standard starts (`grid.any_starts()`, `train.py --starts any`): every one of the 165 stable "
              "placements of the three cubes, stacked ones included (where a goal sequence's later phases "
              "start), × the 164 other goals = {n:,}, the EE at home; the registry's evaluator "
              "(`grid_arrange_starts`) measures the {table:,} table starts among them: {claimed:.4f} solved.")


def _starts_text(m: dict) -> str:
    if m.get("starts") == "any":
        claimed = m["evaluation_arrange"]
        return ANY_STARTS.format(n=m["evaluation"]["episodes"], table=claimed["episodes"],
                                 claimed=claimed["success_rate"])
    return TABLE_STARTS.format(n=m["evaluation"]["episodes"])


def write(path: Path, m: dict) -> None:
    cfg, opt = m["config"], m["optimum"]
    text = TEMPLATE.format(
        eval_every=cfg["eval_every"], n_starts=m["evaluation"]["episodes"], inv_weight=1 / cfg["solved_weight"],
        config=cfg["name"], seed=cfg["seed"], results=_results(m), step=grid.STEP_COST, place=grid.PLACE_BONUS,
        neg_place=-grid.PLACE_BONUS, air=grid.AIR_PENALTY, success=grid.SUCCESS_BONUS,
        opt_min=opt["min"], opt_max=opt["max"], opt_mean=opt["mean"], n_envs=cfg["n_envs"],
        net_arch=cfg["net_arch"], n_steps=cfg["n_steps"], buffer=cfg["buffer_size"], gamma=cfg["gamma"],
        lr=cfg["learning_rate"], lr_end=cfg["learning_rate"] * cfg["lr_final_fraction"], batch=cfg["batch_size"],
        gsteps=cfg["gradient_steps"], tui=cfg["target_update_interval"], eps0=cfg["exploration_initial_eps"],
        eps1=cfg["exploration_final_eps"], expfrac=cfg["exploration_fraction"], budget=cfg["total_timesteps"],
        stop=cfg["stop_at_success"], goal_kinds=", ".join(GOAL_KINDS), starts_text=_starts_text(m),
    )
    write_atomic(path, text.encode("utf-8"))


def main(argv: list[str] | None = None) -> int:
    """`python -m agentpkg.agents.high_arrange.card [--agent DIR]`: re-render README.md and the curve from metrics.json."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--agent", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args(argv)
    metrics = json.loads((args.agent / "metrics.json").read_text(encoding="utf-8"))
    plot_curve(args.agent / "training_curve.png", metrics)
    write(args.agent / "README.md", metrics)
    return 0


if __name__ == "__main__":
    sys.exit(main())
