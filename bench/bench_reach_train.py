"""The reach recipe on an arm that is not shipped: wall time, CPU time and success of the default recipe
(PPO's update on every core, `agents/sharded_ppo.py`) against the old single-thread recipe, same run.

The arm is the hand-written Kinova Gen3-like 7-DoF description of `tests/robots/gen3` (a test/bench
robot, not a product arm). Each run is the real command, `python -m agentpkg.agents.low_reach.train --robot
tests/robots/gen3/robot.toml`, in its own process, with `--threads 1` for the old recipe (its
update is SB3's bit for bit: tests/test_reach_recipe_threads.py) and the default threads for the
new; the figures are the ones the recipe itself writes into metrics.json and agent.toml (wall and
CPU time of training, the exported policy's deterministic success in the training simulation and
in PyBullet physics). Runs alternate new, old, new, ... (`--rounds`), and the 1-minute load
average before and after each is printed: on these shared 2-core machines a busy minute costs the
parallel update more than the serial one, so read the ratio with the load beside it.

    python -m bench reach_train                      # full default runs: ~2 + ~2.5 min of training on 2 cores
    python -m bench.bench_reach_train --steps 500000 --rounds 2
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.common import Result

ROOT = Path(__file__).resolve().parent.parent
GEN3 = ROOT / "tests" / "robots" / "gen3" / "robot.toml"
GOAL_WALL_S = 300.0  # a 7-DoF arm that is not shipped trains in <= 5 min wall on 2 cores (docs/robots.md, "3. Train its reach agent")
GOAL_WITHIN_5MM = 0.99


def _load() -> float:
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return float("nan")


def train_once(threads: int | None, steps: int | None, physics_episodes: int, folder: Path) -> dict:
    """One recipe run in a fresh process; its own recorded facts, the load around it."""
    command = [sys.executable, "-m", "agentpkg.agents.low_reach.train", "--robot", str(GEN3), "--out", str(folder),
               "--physics-episodes", str(physics_episodes)]
    if threads is not None:
        command += ["--threads", str(threads)]
    if steps is not None:
        command += ["--steps", str(steps)]
    before = _load()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{done.stderr[-2000:]}")
    metrics = json.loads((folder / "metrics.json").read_text())
    from agentpkg.manifests.manifest import load_manifest

    physics = {e.metric: e.value for e in load_manifest(folder).evaluation if "pybullet" in e.where}
    return {"wall_s": metrics["wall_time_s"], "cpu_s": metrics["cpu_time_s"], "threads": metrics["threads"],
            "sim_within_5mm": metrics["sim_eval"]["within_5mm"], "physics_within_5mm": physics.get("within_5mm"),
            "steps": metrics["steps"], "load_before": before, "load_after": _load()}


def measure(steps: int | None = None, rounds: int = 1, physics_episodes: int = 200, log=print) -> dict[str, list[dict]]:
    runs: dict[str, list[dict]] = {"new": [], "old": []}
    with tempfile.TemporaryDirectory(prefix="bench-reach-train-") as tmp:
        for index in range(rounds):
            for label in (("new", "old") if index % 2 == 0 else ("old", "new")):
                threads = 1 if label == "old" else None
                run = train_once(threads, steps, physics_episodes, Path(tmp) / f"{label}{index}")
                runs[label].append(run)
                log(f"  {label} (threads {run['threads']}): {run['steps']:,} steps, wall {run['wall_s']:.1f} s, "
                    f"CPU {run['cpu_s']:.1f} s, within 5 mm sim {run['sim_within_5mm']:.4f} physics "
                    f"{run['physics_within_5mm']}, load {run['load_before']:.2f} -> {run['load_after']:.2f}")
    return runs


def results(runs: dict[str, list[dict]]) -> list[Result]:
    def med(label: str, key: str) -> float:
        values = [r[key] for r in runs[label] if r[key] is not None]
        return statistics.median(values) if values else float("nan")

    loads = [r[k] for label in runs for r in runs[label] for k in ("load_before", "load_after")]
    load = f"1-min load average {min(loads):.1f}-{max(loads):.1f} on {os.cpu_count()} cores"
    threads = runs["new"][0]["threads"]
    new_wall, old_wall = med("new", "wall_s"), med("old", "wall_s")
    out = [
        Result(f"reach recipe gen3 (7 DoF, not shipped): train wall, {threads} threads", new_wall, "s", old_wall,
               "1 thread (old recipe)", new_wall / old_wall, goal=f"<= {GOAL_WALL_S:.0f} s wall",
               note=f"{len(runs['new'])} run(s) each; {load}"),
        Result("reach recipe gen3: train CPU time (process, all threads)", med("new", "cpu_s"), "s", med("old", "cpu_s"),
               "1 thread (old recipe)", med("new", "cpu_s") / med("old", "cpu_s")),
    ]
    for key, where in (("sim_within_5mm", "training simulation, 4096 goals"), ("physics_within_5mm", "PyBullet")):
        new, old = med("new", key), med("old", key)
        out.append(Result(f"reach recipe gen3: within 5 mm, {where}", new, "fraction", old, "1 thread (old recipe)",
                          new / old if old else float("nan"), goal=f">= {GOAL_WITHIN_5MM}"))
    return out


def run(steps: int | None = None, rounds: int = 1) -> list[Result]:
    return results(measure(steps, rounds))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=None, help="environment steps per run (default: the recipe's)")
    parser.add_argument("--rounds", type=int, default=1, help="new/old pairs, alternating which goes first")
    parser.add_argument("--physics-episodes", type=int, default=200)
    parser.add_argument("--json", type=Path, default=None, help="also write every run's figures here")
    args = parser.parse_args(argv)
    runs = measure(args.steps, args.rounds, args.physics_episodes)
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1) + "\n")
    for result in results(runs):
        print(result.line(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
