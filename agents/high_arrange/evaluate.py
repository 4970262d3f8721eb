"""Greedy evaluation of a Q-function on grid-world starts, per goal shape, with plan lengths vs the optimum.

`q_fn(obs[B,3,3,3,3]) -> q[B,29]` (torch network or onnxruntime session). The episodes run in the
batch world (agents/high_arrange/vecenv.py, proven equal to `grid.transition` by its parity test),
in lockstep, 50-step limit. The plan-length ratio compares with the BFS planner's shortest plans
(`runtime.tasks.stacking.planner`): evaluation and reporting only, imported here and never by training.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from agentpkg.agents.grid_package import QFunction
from agentpkg.agents.high_arrange.vecenv import greedy_rollout, start_arrays
from agentpkg.runtime.tasks.stacking import grid


def shapes_of(starts: list[dict[str, Any]]) -> list[str]:
    return [grid.goal_shape(grid.state_from_options(s).goal_cells) for s in starts]


def _figures(solved: np.ndarray, lengths: np.ndarray, optimum: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {"episodes": int(len(solved)), "solved": int(solved.sum()),
                           "success_rate": float(solved.mean())}
    if solved.any():
        ratio = lengths[solved] / optimum[solved]
        out.update({
            "plan_length_ratio": float(lengths[solved].sum() / optimum[solved].sum()),  # summed / summed
            "mean_ratio": float(ratio.mean()), "worst_ratio": float(ratio.max()),
            "optimal_plans": int((ratio == 1).sum()),
            "mean_length": float(lengths[solved].mean()), "mean_optimal_length": float(optimum.mean()),
        })
    return out


def evaluate(q_fn: QFunction, starts: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Greedy rollouts from `starts` (default: all 13,776 arrange starts), overall and per goal shape.

    plan_length_ratio is summed episode length over summed shortest-plan length (planner, no
    releases in the air) over the solved starts; mean_ratio the mean of the per-start ratios.
    """
    from agentpkg.runtime.tasks.stacking.planner import shared_planner  # evaluation only: the yardstick, not a teacher

    starts = grid.arrange_starts() if starts is None else starts
    occ, goal, ee = start_arrays(starts)
    solved, lengths = greedy_rollout(q_fn, occ, goal, ee)
    planner = shared_planner()
    optimum = np.array([planner.distance(grid.state_from_options(s)) for s in starts])
    shapes = np.array(shapes_of(starts))
    result = _figures(solved, lengths, optimum)
    result["by_shape"] = {shape: _figures(solved[shapes == shape], lengths[shapes == shape], optimum[shapes == shape])
                          for shape in grid.SHAPES if (shapes == shape).any()}
    result["failed_starts"] = [starts[i] for i in np.flatnonzero(~solved)[:20]]  # the first few, for the card
    return result
