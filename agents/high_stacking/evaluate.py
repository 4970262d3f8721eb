"""Greedy evaluation of a Q-function over grid-world starts, all episodes stepped in lockstep.

A Q-function here is any `q_fn(obs[B,3,3,3,3]) -> q[B,29]` (torch network, onnxruntime session), so
training, the ONNX parity test and the bench share one evaluator and compare like with like.
"""
from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from agentpkg.agents.grid_package import QFunction
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.planner import shared_planner


def evaluate(q_fn: QFunction, starts: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Greedy rollouts (50-step limit) from `starts` (default: all 756 standard starts).

    plan_length_ratio is the summed episode length over the summed shortest-plan length, over the
    solved starts; worst_ratio is the largest per-start ratio.
    """
    starts = grid.standard_starts() if starts is None else starts
    planner = shared_planner()
    states = [grid.state_from_options(s) for s in starts]
    optimum = np.array([planner.distance(s) for s in states])
    lengths = np.zeros(len(states), dtype=np.int64)
    solved = np.zeros(len(states), dtype=bool)
    active = list(range(len(states)))
    actions: Counter[str] = Counter()
    events: Counter[str] = Counter()
    labels = grid.action_labels()
    for _ in range(grid.MAX_STEPS):
        if not active:
            break
        obs = np.stack([grid.observation_of(states[i]) for i in active])
        chosen = np.argmax(q_fn(obs), axis=1)
        still = []
        for i, a in zip(active, chosen):
            states[i], _, done, info = grid.transition(states[i], int(a))
            lengths[i] += 1
            actions[labels[int(a)]] += 1
            events[info["event"]] += 1
            if done:
                solved[i] = True
            else:
                still.append(i)
        active = still
    result: dict[str, Any] = {
        "episodes": len(states),
        "success_rate": float(solved.mean()),
        "solved": int(solved.sum()),
        "mean_length": float(lengths[solved].mean()) if solved.any() else None,
        "mean_optimal_length": float(optimum.mean()),
        "actions": dict(sorted(actions.items())),
        "events": dict(sorted(events.items())),
    }
    if solved.any():
        result["plan_length_ratio"] = float(lengths[solved].sum() / optimum[solved].sum())
        result["worst_ratio"] = float((lengths[solved] / optimum[solved]).max())
        result["optimal_plans"] = int((lengths[solved] == optimum[solved]).sum())
    return result
