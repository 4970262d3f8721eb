"""Zenoh transport: node-to-node round trip through the wire header vs bare Zenoh; full stack vs in-process.

The round trip runs between two processes over a loopback router, as a `runtime run --transport
zenoh` does: one echoes what it gets. The bare loop puts and gets raw bytes; the wire loop encodes
with the port's header, and the echo decodes, checks the header against its input port, and
re-encodes. Full-stack wall time is the grid stack's episodes (and one physics episode when the
shipped high-level agent can be published to a scratch registry) under both transports.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import Result, percentile
from manifests.ports import Port

ROOT = Path(__file__).resolve().parent.parent
ROUNDS = 2000


def port(size: int) -> Port:
    return Port(name="v", type="vector", shape=[size], dtype="float32", unit="1")


def _echo(endpoint: str, size: int) -> None:
    """The far end: echo every ping back (decoding and re-encoding in wire mode)."""
    from runtime.transport import wire
    from runtime.transport.zenoh_session import open_session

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
    from runtime.transport import wire
    from runtime.transport.zenoh_session import free_loopback_endpoint, open_session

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


def stack_wall(stack: Path, trials) -> tuple[float, float]:
    from runtime import session
    from runtime.cli.run import run_loaded

    walls = []
    for transport in ("inprocess", "zenoh"):
        start = time.perf_counter()
        report = run_loaded(session.load(stack), trials, seed=0, show_progress=False, transport=transport)
        walls.append((report["summary"]["wall_time_s"], time.perf_counter() - start))
    return walls[0], walls[1]


def run() -> list[Result]:
    results = []
    for size in (7, 81):
        bare, framed = round_trips(size)
        for q in (50, 99):
            b, f = percentile(bare, q) * 1e6, percentile(framed, q) * 1e6
            results.append(Result(f"zenoh round trip {size} floats p{q} (header + checks)", f, "us", b,
                                  "bare zenoh", f / b, goal="<= 1.2x" if q == 50 else ""))
    from client.registry import open_registry
    from runtime.trials import random_trials, trials_from_file

    with tempfile.TemporaryDirectory() as home:
        os.environ["AGENTPKG_HOME"] = home  # a scratch registry for the shipped high-level agent
        for label, stack, trials in (("grid stack 5 episodes", "grid_planner_stack", random_trials(5, seed=0)),
                                     ("panda_ik 1 episode", "panda_ik_stack", None)):
            if trials is None:
                with open_registry() as registry:
                    registry.publish(ROOT / "agents" / "high_stacking")
                trials = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
            (inproc, inproc_total), (zenoh, zenoh_total) = stack_wall(ROOT / "examples" / f"{stack}.toml", trials)
            results.append(Result(f"{label}, zenoh episodes wall", zenoh, "s", inproc, "in-process", zenoh / inproc,
                                  note=f"with start-up and shutdown {zenoh_total:.1f} s vs {inproc_total:.1f} s"))
    return results


if __name__ == "__main__":
    _echo(sys.argv[1], int(sys.argv[2]))
