"""What the two grid-world high-level agents (`high_stacking`, `high_arrange`) share as packages.

Both take the raw occupancy observation and answer 29 Q-values, so their manifests declare the same
interface (rate, policy, ports) and their scripts judge the shipped ONNX the same way. The goal
wording of the observation port and the goal kinds each solves (`goal_kinds`: high_stacking towers,
high_arrange every kind) differ. `repackage` writes a shipped agent's manifest again from its
script's package fields, keeping the training and evaluation facts it records (a new version
without retraining). Imports no planner: `high_arrange` trains without one.
"""
from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Callable

import numpy as np

from agentpkg.runtime.tasks.stacking import grid

QFunction = Callable[[np.ndarray], np.ndarray]


def interface(goal_text: str, goal_kinds: tuple[str, ...]) -> dict:
    """The manifest keys both agents share; `goal_text` says what the goal channel marks, `goal_kinds`
    which goal kinds (`manifests.goals.GOAL_KINDS`) the agent solves."""
    return {
        "license": "Apache-2.0", "authors": ["agentpkg"],
        "files": ["README.md", "metrics.json", "training_curve.png"],
        "goal_kinds": list(goal_kinds),
        "rate": {"hz": 2.0, "tolerance": 0.5, "mode": "event"},
        "policy": {"file": "policy.onnx", "format": "onnx", "output": "q", "action": "action",
                   "transform": "argmax", "inputs": [{"name": "obs", "ports": ["occupancy"]}]},
        "ports": [
            {"name": "occupancy", "role": "observation", "type": "occupancy_grid", "shape": [3, 3, 3, 3],
             "dtype": "float32", "unit": "1", "frame": "grid", "range": [0.0, 1.0],
             "channels": list(grid.CHANNELS),
             "description": "Boolean grids [channel, r, c, h], h = 0 the table: resting cubes (the held "
                            "cube is left out and shows only as the end-effector), the end-effector cell, "
                            f"{goal_text}."},
            {"name": "action", "role": "action", "type": "discrete_action", "shape": [1], "dtype": "int64",
             "unit": "1", "n": grid.N_ACTIONS, "labels": grid.action_labels(),
             "description": "0 grasp, 1 release, 2 + 9(dr+1) + 3(dc+1) + (dh+1) move by (dr, dc, dh)."},
        ],
    }


def repackage(folder: Path, fields: dict) -> Path:
    """`folder/agent.toml` written again with `fields` (name, version, description, interface...) and the
    training and evaluation facts the manifest there records: what changes a package without
    changing its weights (published versions are immutable, so `fields` carries a new version)."""
    from agentpkg.manifests.manifest import AgentManifest, dump_manifest, load_manifest

    path = Path(folder) / "agent.toml"
    recorded = load_manifest(path).model_dump(mode="json", exclude_none=True, include={"training", "evaluation"})
    dump_manifest(AgentManifest.model_validate({**fields, **recorded}), path)
    return path


def onnx_q_function(path: str) -> QFunction:
    """obs [B,3,3,3,3] -> q [B,29] through onnxruntime: what ships is judged as it will run."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1  # the machines are 2-core and shared: one thread per session
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    return lambda obs: session.run(["q"], {"obs": obs.astype(np.float32)})[0]


def hardware() -> str:
    """The training machine in one line, for the manifest's training facts."""
    import torch

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    gpu = "CUDA GPU" if torch.cuda.is_available() else "no GPU"
    return f"{os.cpu_count()} vCPU ({model}), {gpu}, torch threads 1"
