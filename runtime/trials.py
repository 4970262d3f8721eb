"""Episode starts: from a trials file, or drawn reproducibly from a seed.

A trial puts the three cubes on distinct table cells [r, c] and names the goal column [r, c];
r runs along the robot's +x (away from its base), c along +y (see `manifests.stack.WorkspaceSpec`).
"""
from __future__ import annotations

import numpy as np

from manifests.stack import load_trials
from runtime.nodes.base import Episode, Trial

TABLE = [(r, c) for r in range(3) for c in range(3)]


def random_trials(n: int, seed: int) -> list[Trial]:
    rng = np.random.default_rng(seed)
    trials = []
    for _ in range(n):
        cells = rng.choice(len(TABLE), size=3, replace=False)
        goal = TABLE[int(rng.integers(len(TABLE)))]
        trials.append(Trial(cubes=tuple(TABLE[int(i)] for i in cells), goal=goal))
    return trials


def trials_from_file(path) -> list[Trial]:
    return [Trial(cubes=tuple(tuple(c) for c in t.cubes), goal=tuple(t.goal)) for t in load_trials(path)]


def episodes(trials: list[Trial], seed: int) -> list[Episode]:
    # each episode's own seed (noise in perception, physics jitter) follows from the run's seed
    return [Episode(index=i, trial=t, seed=seed * 100_003 + i) for i, t in enumerate(trials)]
