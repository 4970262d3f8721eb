"""Full-stack episode vs a bare replay of the exact PyBullet calls it made; a `--gif` run vs one without.

The baseline is honest by construction: one untimed episode runs with the world's `pybullet`
module replaced by a tape that records every call (reset, loads, motor commands, steps AND the
world's own reads: joint states, link states, cube poses, contacts) with its result. The replay
calls the same functions with the same arguments from a plain list, nothing else. Both are timed
the same way (perf_counter around the whole episode, reset included), interleaved (stack, replay,
stack, replay, ...) so they share the machine's load; medians and p25-p75 are printed. Drift: the
replay's results must equal the tape's, call by call (0 differing calls), and every timed stack
episode must publish the same final state.

The gif figure: the same episode with a `GifRecorder` (made, fed by `on_tick` and saved, all timed)
vs without, interleaved the same way. Each note also gives the CPU-time ratio (this process's CPU
seconds, which a loaded machine disturbs less than wall time) and the load average at the start.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import pybullet

from agentpkg.runtime import session
from agentpkg.runtime.gif import GifRecorder
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.trials import episodes, trials_from_file
from bench.common import Result, home_with_agents, median, percentile

ROOT = Path(__file__).resolve().parent.parent
STACKS = ["panda_stack", "ur5e_stack", "panda_ik_stack", "ur5e_ik_stack"]
if os.environ.get("BENCH_RUNTIME_STACKS"):  # a subset, for a quick look
    STACKS = os.environ["BENCH_RUNTIME_STACKS"].split(",")
GIF_STACK = "panda_stack"
AGENTS = ["high_stacking", "low_reach_panda", "low_reach_ur5e"]
REPEATS = 5
TAPED_MODULES = ("agentpkg.runtime.worlds.pybullet_world", "agentpkg.runtime.worlds.scene", "agentpkg.runtime.worlds.grasp_assist", "agentpkg.runtime.robots.sim")


class _Tape:
    """Stands in for the `pybullet` module: forwards every call and records (function, args, kwargs, result)."""

    def __init__(self):
        self.calls: list[tuple] = []

    def __getattr__(self, name):
        value = getattr(pybullet, name)
        if not callable(value):
            return value

        def call(*args, **kwargs):
            result = value(*args, **kwargs)
            self.calls.append((value, args, kwargs, result))
            return result
        return call


def _taped_episode(scheduler, episode) -> list[tuple]:
    import importlib

    modules = [importlib.import_module(name) for name in TAPED_MODULES]
    tape = _Tape()
    for module in modules:
        module.p = tape
    try:
        scheduler.run_episode(episode)
    finally:
        for module in modules:
            module.p = pybullet
    return tape.calls


def _replay(calls: list[tuple]) -> tuple[float, float, int]:
    """Wall and CPU seconds for the bare calls, and how many gave another result than on the tape (drift)."""
    start, cpu = time.perf_counter(), time.process_time()
    results = [fn(*args, **kwargs) for fn, args, kwargs, _ in calls]
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    return elapsed, cpu, sum(1 for (_, _, _, taped), got in zip(calls, results) if got != taped)


def _cpu_ratio(subject: list[float], baseline: list[float]) -> str:
    return f"CPU {median(subject):.3f} vs {median(baseline):.3f} s = {median(subject) / median(baseline):.3f}x"


def _load() -> str:
    return "load average {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def _spread(samples: list[float]) -> str:
    return f"p25-p75 {percentile(samples, 25):.3f}-{percentile(samples, 75):.3f} s"


def _final_state(world) -> tuple:
    return tuple(map(tuple, world.pose()[1])) + tuple(world.pose()[0])


def _stack_vs_replay(name: str, episode) -> list[Result]:
    loaded = session.load(ROOT / "examples" / f"{name}.toml")
    try:
        scheduler = Scheduler(loaded.built)
        scheduler.run_episode(episode)  # warm-up: sessions, planner tables, IK caches
        calls = _taped_episode(scheduler, episode)
        stack, bare, stack_cpu, bare_cpu, drift, finals, load = [], [], [], [], 0, set(), _load()
        for _ in range(REPEATS):  # interleaved: the stack and its baseline share the machine's load
            cpu = time.process_time()
            result = scheduler.run_episode(episode)
            stack_cpu.append(time.process_time() - cpu)
            stack.append(result.wall_time_s)
            finals.add(_final_state(loaded.built.world))
            seconds, cpu, differing = _replay(calls)
            bare.append(seconds)
            bare_cpu.append(cpu)
            drift += differing
        steps = sum(1 for fn, *_ in calls if fn is pybullet.stepSimulation)
    finally:
        loaded.built.close()
    sim = result.sim_time_s
    outcome = "success" if result.success else result.failure
    same = "identical" if drift == 0 and len(finals) == 1 else f"DRIFT: {drift} calls differ, {len(finals)} finals"
    return [Result(f"{name}: episode wall s", median(stack), "s", median(bare), "bare replay of its PyBullet calls",
                   median(stack) / median(bare), goal="<= 1.15x",
                   note=f"{outcome}, {result.high_steps} decisions, {sim:.1f} s simulated, {steps} steps, "
                        f"{len(calls)} calls; stack {_spread(stack)}, replay {_spread(bare)}; "
                        f"{_cpu_ratio(stack_cpu, bare_cpu)}; traces {same}; {load}")]


def _gif_vs_plain(name: str, episode) -> Result:
    loaded = session.load(ROOT / "examples" / f"{name}.toml")
    try:
        scheduler = Scheduler(loaded.built)
        scheduler.run_episode(episode)
        plain, with_gif, plain_cpu, gif_cpu, frames, load = [], [], [], [], 0, _load()
        for _ in range(REPEATS):
            cpu = time.process_time()
            plain.append(scheduler.run_episode(episode).wall_time_s)
            plain_cpu.append(time.process_time() - cpu)
            start, cpu = time.perf_counter(), time.process_time()
            recorder = GifRecorder(loaded.built.world)
            scheduler.run_episode(episode, recorder.on_tick)
            with tempfile.TemporaryDirectory() as folder:
                frames = recorder.save(Path(folder) / "run.gif")  # drawing and writing the GIF are part of the cost
            with_gif.append(time.perf_counter() - start)
            gif_cpu.append(time.process_time() - cpu)
    finally:
        loaded.built.close()
    return Result(f"{name}: episode with --gif", median(with_gif), "s", median(plain), "same episode, no gif",
                  median(with_gif) / median(plain), goal="<= 1.5x",
                  note=f"{frames} frames {recorder.fps:g} fps; gif {_spread(with_gif)}, plain {_spread(plain)}; "
                       f"{_cpu_ratio(gif_cpu, plain_cpu)}; {load}")


def run() -> list[Result]:
    results = []
    trial = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
    episode = episodes(trial, seed=0)[0]
    with home_with_agents(AGENTS):
        for name in STACKS:
            results += _stack_vs_replay(name, episode)
        results.append(_gif_vs_plain(GIF_STACK, episode))
    return results


def sections(name: str, repeats: int = 5) -> dict[str, float]:
    """CPU seconds per part of one episode (medians of `repeats`), by thin wrappers around each part,
    then the bare replay's stepSimulation and other calls timed the same way: the per-step breakdown
    in docs/runtime.md. `python -m bench.bench_runtime sections panda_stack`."""
    import importlib
    import sys

    from agentpkg.runtime.scheduler import Bus

    clock, spent = time.process_time, {}

    def timed(label, fn):
        def call(*args, **kwargs):
            start = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[label] = spent.get(label, 0.0) + clock() - start
        return call

    class Stepping:  # the world's pybullet, with stepSimulation timed
        def __getattr__(self, attr):
            return timed("stepSimulation", pybullet.stepSimulation) if attr == "stepSimulation" else getattr(pybullet, attr)

    trial = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
    episode = episodes(trial, seed=0)[0]
    with tempfile.TemporaryDirectory() as home:
        os.environ["AGENTPKG_HOME"] = home
        from agentpkg.client.registry import open_registry

        with open_registry() as registry:
            for agent in AGENTS:
                registry.publish(ROOT / "agents" / agent)
        loaded = session.load(ROOT / "examples" / f"{name}.toml")
        scheduler, world = Scheduler(loaded.built), loaded.built.world
        scheduler.run_episode(episode)
        module = importlib.import_module(type(world).__module__)
        module.p = Stepping()
        world._publish = timed("world publish (reads, judge, buffer)", world._publish)
        for node_name, node in loaded.built.nodes.items():
            node.step = timed(f"{node_name} step", node.step)
            if getattr(node, "controller", None) is not None:  # the IK node: its solves, apart from the rest
                node.controller.solve = timed(f"{node_name} IK solves", node.controller.solve)
            if getattr(node, "_policy", None) is not None:
                session_ = node.policy.session
                for run_name in ("run", "run_with_iobinding"):
                    setattr(session_, run_name, timed(f"{node_name} ONNX run", getattr(session_, run_name)))
        original, Bus.publish = Bus.publish, timed("bus publish + port checks", Bus.publish)
        samples: dict[str, list[float]] = {}
        try:
            for _ in range(repeats):
                spent.clear()
                start = clock()
                scheduler.run_episode(episode)
                spent["episode"] = clock() - start
                for label, seconds in spent.items():
                    samples.setdefault(label, []).append(seconds)
            Bus.publish, module.p = original, pybullet
            # The bare replay of the same episode, split the same way: what stepSimulation and the
            # world's other PyBullet calls cost without the stack's Python work between them.
            calls = _taped_episode(scheduler, episode)
            for _ in range(repeats):
                step_cpu = other_cpu = 0.0
                for fn, args, kwargs, _ in calls:
                    start = clock()
                    fn(*args, **kwargs)
                    if fn is pybullet.stepSimulation:
                        step_cpu += clock() - start
                    else:
                        other_cpu += clock() - start
                samples.setdefault("replay: stepSimulation", []).append(step_cpu)
                samples.setdefault("replay: the other PyBullet calls", []).append(other_cpu)
        finally:
            Bus.publish, module.p = original, pybullet
            loaded.built.close()
    figures = {label: median(values) for label, values in samples.items()}
    for label, seconds in sorted(figures.items(), key=lambda item: -item[1]):
        print(f"{label:<40} {seconds * 1e3:8.1f} ms CPU  {100 * seconds / figures['episode']:5.1f}%", file=sys.stdout)
    return figures


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["sections"]:
        for stack_name in sys.argv[2:] or ["panda_stack"]:
            print(f"# {stack_name}: {_load()}")
            sections(stack_name)
