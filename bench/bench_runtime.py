"""Full-stack cost per simulated second vs. the same PyBullet world stepped with no nodes; real-time factors.

Two baselines, both measured in the same run on the same world and episode:
- the world alone, replaying the commands the nodes sent (same reset, physics, contacts and state
  publishing; no nodes, no scheduler): the ratio is what the stack adds (goal <= 1.25x);
- bare `stepSimulation` of the reset scene for the same number of steps (the robot stands still, so
  there are fewer contacts to solve): shown for reference.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from runtime.robots.sim import p  # imported without its build-time banner on stdout

from bench.common import Result
from runtime import session
from runtime.scheduler import Scheduler
from runtime.trials import episodes, trials_from_file

ROOT = Path(__file__).resolve().parent.parent
STACKS = ["panda_stack", "ur5e_stack", "panda_ik_stack", "ur5e_ik_stack"]
AGENTS = ["high_stacking", "low_reach_panda", "low_reach_ur5e"]
REPEATS = 5


class _Recorder:
    """Wraps world.step to keep the inputs the nodes sent, for the replay baseline."""

    def __init__(self, world):
        self.world, self.calls, self._step = world, [], world.step
        world.step = self.step

    def step(self, t, inputs, new):
        self.calls.append((t, {k: v.copy() for k, v in inputs.items()} if new else inputs, new))
        return self._step(t, inputs, new)

    def replay(self, episode) -> float:
        """Seconds for the world alone: reset (as the episode's wall time includes it), then every step."""
        self.world.step = self._step
        start = time.perf_counter()
        self.world.reset(episode)
        for t, inputs, new in self.calls:
            self._step(t, inputs, new)
        return time.perf_counter() - start


def _bare_stepping(world, episode, ticks: int) -> float:
    world.reset(episode)
    start = time.perf_counter()
    for _ in range(ticks):
        p.stepSimulation(physicsClientId=world.client)
    return time.perf_counter() - start


def run() -> list[Result]:
    results = []
    trial = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
    with tempfile.TemporaryDirectory() as home:
        os.environ["AGENTPKG_HOME"] = home
        os.environ.pop("AGENTPKG_REGISTRY", None)
        from client.registry import open_registry

        with open_registry() as registry:
            for name in AGENTS:
                registry.publish(ROOT / "agents" / name)
        for name in STACKS:
            loaded = session.load(ROOT / "examples" / f"{name}.toml")
            episode = episodes(trial, seed=0)[0]
            scheduler = Scheduler(loaded.built)
            scheduler.run_episode(episode)  # warm-up: sessions, planner tables, IK caches
            runs = []
            for _ in range(REPEATS):  # interleaved, so the stack and its baseline share the machine's load
                recorder = _Recorder(loaded.built.world)
                result = scheduler.run_episode(episode)
                runs.append((result.wall_time_s / recorder.replay(episode), result, recorder.calls))
            ratio, result, calls = sorted(runs, key=lambda r: r[0])[len(runs) // 2]  # the median ratio
            replay = result.wall_time_s / ratio
            bare = _bare_stepping(loaded.built.world, episode, len(calls))
            loaded.built.close()
            sim = result.sim_time_s
            outcome = "success" if result.success else result.failure
            results.append(Result(f"{name}: wall s per simulated s", result.wall_time_s / sim, "s/s", replay / sim,
                                  "world alone, same commands", result.wall_time_s / replay, goal="<= 1.25x",
                                  note=f"{outcome}, {result.high_steps} decisions, {sim:.1f} s simulated, "
                                       f"real-time factor {sim / result.wall_time_s:.1f}"))
            results.append(Result(f"{name}: vs bare stepSimulation", result.wall_time_s / sim, "s/s", bare / sim,
                                  "static scene stepSimulation", result.wall_time_s / bare,
                                  note="reference: a still robot makes fewer contacts"))
    return results
