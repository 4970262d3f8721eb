"""Zenoh transport: node-to-node round trip through the wire header vs bare Zenoh; full stack vs in-process.

The round trip runs between two processes over a loopback router, as a `runtime run --transport
zenoh` does: one echoes what it gets. The bare loop puts and gets raw bytes; the wire loop encodes
with the port's header, and the echo decodes, checks the header against its input port, and
re-encodes. Full-stack wall time is the grid stack's episodes and the physics stacks' (IK and RL
low level, the shipped agents published to a scratch registry) under both transports, the same
trials, interleaved.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from agentpkg.manifests.ports import Port
from bench.common import Result, compare, median, percentile

ROOT = Path(__file__).resolve().parent.parent
ROUNDS = 2000


def port(size: int) -> Port:
    return Port(name="v", type="vector", shape=[size], dtype="float32", unit="1")


def _echo(endpoint: str, size: int) -> None:
    """The far end: echo every ping back (decoding and re-encoding in wire mode)."""
    from agentpkg.runtime.transport import wire
    from agentpkg.runtime.transport.zenoh_session import open_session

    session = open_session(connect=[endpoint])
    pong = session.declare_publisher("bench/pong")
    sub = session.declare_subscriber("bench/ping")
    reader, encoder = wire.PortReader(port(size), "b.in", port(size), "a.out"), wire.PortEncoder(port(size))
    while True:
        data = sub.recv().payload.to_bytes()
        if data == b"quit":
            break
        if data[:4] == wire.MAGIC:  # wire messages are decoded, checked and re-encoded; bare ones echoed
            message = reader.decode(data)
            data = encoder.encode(message.value, message.episode, message.seq, message.t)
        pong.put(data)
    session.close()


def round_trips(size: int) -> tuple[list[float], list[float]]:
    from agentpkg.runtime.transport import wire
    from agentpkg.runtime.transport.zenoh_session import free_loopback_endpoint, open_session

    endpoint = free_loopback_endpoint()
    router = open_session(listen=[endpoint])
    session = open_session(connect=[endpoint])
    echo = subprocess.Popen([sys.executable, "-m", "bench.bench_zenoh", endpoint, str(size)], cwd=ROOT)
    try:
        ping = session.declare_publisher("bench/ping")
        sub = session.declare_subscriber("bench/pong")
        value = np.linspace(0, 1, size, dtype=np.float32)
        reader, encoder = wire.PortReader(port(size), "a.in", port(size), "b.out"), wire.PortEncoder(port(size))
        raw = value.tobytes()
        deadline = time.monotonic() + 30
        while sub.try_recv() is None:  # handshake: puts before the route exists are lost
            if time.monotonic() > deadline:
                raise RuntimeError("echo process never answered")
            ping.put(raw)
            time.sleep(0.02)
        time.sleep(0.1)
        while sub.try_recv() is not None:
            pass
        bare, framed = [], []
        for seq in range(ROUNDS):  # interleaved, so both loops see the same load on a shared machine
            start = time.perf_counter()
            ping.put(raw)
            sub.recv().payload.to_bytes()
            middle = time.perf_counter()
            ping.put(encoder.encode(value, 0, seq, 0.0))
            reader.decode(sub.recv().payload.to_bytes())
            bare.append(middle - start)
            framed.append(time.perf_counter() - middle)
        ping.put(b"quit")
        return bare, framed
    finally:
        echo.wait(timeout=5) if echo.poll() is None else None
        session.close()
        router.close()


def episodes_interleaved(stack: Path, trials, rounds: int, bus: str = "zenoh") -> tuple[list[float], list[float], float]:
    """Wall seconds per episode, over `bus` (zenoh or ros2) and in-process, the same trials and seed,
    one of each per round (ABBA), on one started coordinator and one scheduler; and whether the
    results agreed."""
    from agentpkg.runtime import session
    from agentpkg.runtime.scheduler import Scheduler
    from agentpkg.runtime.transport.coordinator import zenoh_coordinator
    from agentpkg.runtime.trials import episodes

    runs = episodes(trials, seed=0)
    inprocess = session.load(stack)
    scheduler = Scheduler(inprocess.built)
    same = []
    with zenoh_coordinator(session.load(stack), bus=bus) as coordinator:
        def pair(index: int):
            return (lambda: same.append(("z", index, coordinator.run_episode(runs[index % len(runs)]))),
                    lambda: same.append(("i", index, scheduler.run_episode(runs[index % len(runs)]))))
        zenoh, local = [], []
        for index in range(rounds + 1):  # the first round warms both up and is not counted
            order = pair(index) if index % 2 == 0 else pair(index)[::-1]
            for fn in order:
                start = time.perf_counter()
                fn()
                (zenoh if fn is order[index % 2] else local).append(time.perf_counter() - start)
    inprocess.built.close()
    got = {(kind, i): (r.success, r.high_steps, r.sim_time_s, r.failure) for kind, i, r in same}
    agree = all(got[("z", i)] == got[("i", i)] for i in range(rounds + 1))
    return zenoh[1:], local[1:], agree


def startup_interleaved(stack: Path, rounds: int, bus: str = "zenoh") -> tuple[list[float], list[float]]:
    """Seconds to be ready to run the first episode: zenoh (prestart, load, checks, every node
    process up) vs in-process (load, checks, the scheduler), one of each per round (ABBA)."""
    from agentpkg.runtime import session
    from agentpkg.runtime.scheduler import Scheduler
    from agentpkg.runtime.transport import launcher
    from agentpkg.runtime.transport.coordinator import zenoh_coordinator

    def zenoh():
        launcher.prestart(stack, False)
        loaded = session.load(stack)
        session.check(loaded)
        with zenoh_coordinator(loaded, bus=bus) as coordinator:
            marks.append(time.perf_counter())  # ready: the rest of this call is shutting down
            assert coordinator.ready_s

    def local():
        loaded = session.load(stack)
        session.check(loaded)
        Scheduler(loaded.built)
        marks.append(time.perf_counter())
        loaded.built.close()

    marks: list[float] = []
    subject, baseline = [], []
    for index in range(rounds + 1):
        for name, fn in ((("z", zenoh), ("i", local)) if index % 2 == 0 else (("i", local), ("z", zenoh))):
            start = time.perf_counter()
            fn()
            if index:  # round 0 warms the imports and caches up
                (subject if name == "z" else baseline).append(marks[-1] - start)
    return subject, baseline


def command_ready(stack: Path, trials_file: Path, rounds: int) -> tuple[list[float], list[float]]:
    """`runtime run --transport zenoh` from its process start to every node ready (the report's
    ready_s), vs `python -c pass` run once per node process (a floor no start-up can beat), ABBA."""
    nodes = 1 + len(__import__("agentpkg.manifests.stack", fromlist=["load_stack"]).load_stack(stack)[0].nodes)
    subject, baseline = [], []
    cpu: list[tuple[float, float]] = []

    def cli():
        out = subprocess.run([str(Path(sys.executable).parent / "runtime"), "run", str(stack), "--transport", "zenoh",
                              "--trials", str(trials_file), "--json"], capture_output=True, cwd=ROOT, text=True)
        ready = json.loads(out.stdout)["transport"]["ready_s"]
        subject.append(ready["since_process_start"])
        cpu.append((ready["cpu_s"], ready["launcher_cpu_s"]))

    def floor():
        start = time.perf_counter()
        for _ in range(nodes):
            subprocess.run([sys.executable, "-c", "pass"], check=True)
        baseline.append(time.perf_counter() - start)

    for index in range(rounds):
        for fn in ((cli, floor) if index % 2 == 0 else (floor, cli)):
            fn()
    return subject, baseline, cpu


def run() -> list[Result]:
    results = []
    for size in (7, 81):
        bare, framed = round_trips(size)
        results.append(compare(f"zenoh round trip {size} floats (header + checks)", framed, bare, "bare zenoh",
                               scale=1e6, unit="us", goal="<= 1.2x",
                               note=f"p99 {percentile(framed, 99) * 1e6:.0f} vs {percentile(bare, 99) * 1e6:.0f} us"))
    from agentpkg.client.registry import open_registry
    from agentpkg.runtime.trials import random_trials, trials_from_file

    with tempfile.TemporaryDirectory() as home:
        os.environ["AGENTPKG_HOME"] = home  # a scratch registry for the shipped agents the stacks use
        with open_registry() as registry:
            for agent in ("high_stacking", "low_reach_panda"):
                registry.publish(ROOT / "agents" / agent)
        panda = ROOT / "examples" / "panda_ik_stack.toml"
        demo = ROOT / "examples" / "demo_trials.toml"
        for label, stack, trials, rounds in (
                ("grid stack episode", ROOT / "examples" / "grid_planner_stack.toml", random_trials(5, seed=0), 10),
                ("panda_ik_stack episode (5 processes)", panda, trials_from_file(demo), 3),
                ("panda_stack episode (RL low level, 5 processes)", ROOT / "examples" / "panda_stack.toml",
                 trials_from_file(demo), 3)):
            zenoh, local, agree = episodes_interleaved(stack, trials, rounds)
            results.append(compare(f"{label}, zenoh", zenoh, local, "in-process", scale=1.0, unit="s",
                                   goal="<= 1.5x" if "panda" in label else "",
                                   note="same results" if agree else "RESULTS DIFFER"))
        subject, baseline = startup_interleaved(panda, 3)
        results.append(compare("panda_ik_stack ready to run, zenoh", subject, baseline,
                               "in-process load+check+scheduler", scale=1.0, unit="s",
                               note="prestarted launcher, 5 node processes"))
        subject, baseline, cpu = command_ready(panda, demo, 2)
        command_cpu, launcher_cpu = (median([c[i] for c in cpu]) for i in (0, 1))
        results.append(compare("runtime run --transport zenoh: start to all ready", subject, baseline,
                               "python -c pass x 5", scale=1.0, unit="s", goal="<= 3 s",
                               note=f"CPU until ready: command {command_cpu:.2f} s, launcher {launcher_cpu:.2f} s, "
                                    "in parallel"))
    return results


if __name__ == "__main__":
    _echo(sys.argv[1], int(sys.argv[2]))
