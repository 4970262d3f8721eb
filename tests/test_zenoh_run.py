"""Whole stacks over Zenoh, one OS process per node: the same episodes as in-process, failures named.

Real node processes on a loopback router. Each test starts its own coordinator (a few seconds of
process start-up on these machines), so the suite runs the fewest episodes that show the behaviour.
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path

import pytest
import tomli_w

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import RuntimeFailure
from agentpkg.runtime import session
from agentpkg.runtime.cli.run import run_loaded
from agentpkg.runtime.graph import build_stack
from agentpkg.runtime.nodes.agent_node import ResolvedAgent
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.transport.bus import ZenohBus
from agentpkg.runtime.transport.coordinator import zenoh_coordinator
from agentpkg.runtime.transport.node_process import NodeProcess
from agentpkg.runtime.transport.zenoh_session import free_loopback_endpoint, open_session
from agentpkg.runtime.trials import episodes, random_trials, trials_from_file
from tests.factory import GRID_STACK, nan_reach_agent

ROOT = Path(__file__).resolve().parent.parent
GRID = ROOT / "examples" / "grid_planner_stack.toml"
FIXED = ("success", "high_steps", "sim_time_s", "failure", "trial")



@pytest.fixture(autouse=True)
def private_temp(tmp_path, monkeypatch):
    """The log folders that failing runs keep (on purpose) land in this test's tmp, not in /tmp."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))

def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return Path(f"/proc/{pid}/stat").read_text().split(")")[1].split()[0] == "Z"  # a zombie holds nothing


def node_children() -> list[int]:
    """Live processes descended from this test process that run a node or its launcher."""
    table = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().split(")")[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        table[int(stat.parent.name)] = (int(fields[1]), fields[0], cmdline)

    def descends(pid: int) -> bool:
        for _ in range(8):
            pid = table.get(pid, (0,))[0]
            if pid == os.getpid():
                return True
        return False

    return [pid for pid, (_, state, cmdline) in table.items()
            if state != "Z" and b"agentpkg.runtime.transport" in cmdline and descends(pid)]


def same_episodes(stack_path: Path, trials) -> tuple[dict, dict]:
    inprocess = run_loaded(session.load(stack_path), trials, seed=0, show_progress=False)
    zenoh = run_loaded(session.load(stack_path), trials, seed=0, show_progress=False, transport="zenoh")
    return inprocess, zenoh


def test_grid_stack_over_zenoh_matches_the_in_process_run():
    inprocess, zenoh = same_episodes(GRID, random_trials(2, seed=4))
    assert [{k: e[k] for k in FIXED} for e in zenoh["episodes"]] == \
           [{k: e[k] for k in FIXED} for e in inprocess["episodes"]]
    assert zenoh["summary"]["success_rate"] == 1.0 and "transport" not in inprocess
    wires = zenoh["transport"]["wires"]
    assert set(wires) == {"world.occupancy -> high.occupancy", "high.action -> world.action"}
    action = wires["high.action -> world.action"]
    assert action["messages"] == sum(e["high_steps"] for e in zenoh["episodes"]) and action["late"] == 0
    assert 0 < action["latency_p50_us"] <= action["latency_p99_us"]
    assert node_children() == []


def test_physics_episodes_over_zenoh_match_the_in_process_run():
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "high_stacking")
    trials = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:2]  # rounds, chains and quiet runs
    inprocess, zenoh = same_episodes(ROOT / "examples" / "panda_ik_stack.toml", trials)
    assert all(e["success"] for e in zenoh["episodes"])
    assert [{k: e[k] for k in FIXED} for e in zenoh["episodes"]] == \
           [{k: e[k] for k in FIXED} for e in inprocess["episodes"]]
    assert zenoh["transport"]["processes"] == 5
    assert zenoh["transport"]["wires"]["middle.target -> low.goal"]["messages"] > 0


def test_an_episode_a_node_fails_over_zenoh_drops_the_round_sent_after_it_and_the_next_starts_clean(tmp_path):
    """The coordinator takes a reply its plan does not read (the low level's) in only after the next
    round has gone out: when that reply is a failure, the round's nodes have skipped (the world is
    chained to the low level), nothing of it is taken in, and each episode is the in-process one."""
    with open_registry() as registry:
        for agent in ("high_stacking", "low_reach_panda"):
            registry.publish(ROOT / "agents" / agent)
    loaded = session.load(ROOT / "examples" / "panda_stack.toml")
    folder = nan_reach_agent(tmp_path / "nan_reach")
    agents = {**loaded.agents, "low": ResolvedAgent("nan_reach@^1", "nan_reach", "1.0.0", "0" * 64, folder)}
    failing = dataclasses.replace(loaded, agents=agents, built=build_stack(loaded.stack, agents))
    runs = episodes(trials_from_file(ROOT / "examples" / "demo_trials.toml")[:2], seed=0)
    try:
        inprocess = [Scheduler(failing.built).run_episode(e) for e in runs]
        with zenoh_coordinator(failing) as coordinator:
            zenoh = [coordinator.run_episode(e) for e in runs]
    finally:
        failing.built.close()
        loaded.built.close()
    fields = [(r.success, r.failure, r.sim_time_s, r.high_steps) for r in zenoh]
    assert fields == [(r.success, r.failure, r.sim_time_s, r.high_steps) for r in inprocess]
    assert all(r.failure.startswith("low.joint_velocity_targets published NaN or infinite values") for r in zenoh)
    assert node_children() == []


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGSTOP])
def test_a_node_that_dies_or_hangs_ends_the_run_with_its_name_and_no_orphans(how):
    loaded = session.load(GRID)
    episode = episodes(random_trials(1, seed=1), seed=0)[0]
    with pytest.raises(RuntimeFailure) as caught:
        with zenoh_coordinator(loaded) as coordinator:
            pids = [p.pid for p in coordinator.children.values()]
            high = coordinator.children["high"].pid

            def strike(tick: int) -> None:
                if tick == 3:
                    os.kill(high, how)

            coordinator.run_episode(episode, on_tick=strike)
    text = str(caught.value)
    assert text.startswith("node 'high' failed: ")
    assert ("killed by signal 9" in text) if how == signal.SIGKILL else ("no heartbeat for" in text)
    assert all(gone(pid) for pid in pids) and node_children() == []


def test_a_header_mismatch_between_two_nodes_stops_the_run_with_the_check_message():
    endpoint = free_loopback_endpoint()
    loaded = session.load(GRID)
    # the high level runs here, by hand, with an action port that no longer fits the world's input
    rogue = session.load(GRID).built
    rogue.nodes["high"].outputs["action"] = rogue.nodes["high"].outputs["action"].model_copy(update={"dtype": "int32"})
    opened = {}

    def play_high() -> None:
        # Open only once the coordinator's router listens: two zenoh.open calls racing in one
        # process (one of them retrying a connect forever) can deadlock under load.
        host, port = endpoint.removeprefix("tcp/").split(":")
        while True:  # however long a busy machine takes; pytest's timeout bounds a hang
            try:
                socket.create_connection((host, int(port)), timeout=0.5).close()
                break
            except OSError:
                time.sleep(0.05)
        opened["session"] = open_session(connect=[endpoint])
        opened["process"] = NodeProcess(rogue, "high", ZenohBus(opened["session"]), loaded.lock)
        opened["process"].serve()

    thread = threading.Thread(target=play_high, daemon=True)
    thread.start()
    try:
        with pytest.raises(RuntimeFailure) as caught:
            with zenoh_coordinator(loaded, listen=endpoint, external=("high",)) as coordinator:
                coordinator.run_episode(episodes(random_trials(1, seed=1), seed=0)[0])
        text = str(caught.value)
        assert text.startswith("node 'world' failed: world.action refused a message from high.action")
        assert ("world.action (discrete_action [1] int64 1) <- high.action (discrete_action [1] int32 1): "
                "dtype differs: int64 vs int32") in text
        thread.join()  # it ends: told to quit when the run stopped (a hang is pytest's timeout)
    finally:
        if "process" in opened:
            opened["process"].close()
        if "session" in opened:
            opened["session"].close()


def test_nodes_start_in_parallel_with_their_status_and_a_node_that_cannot_start_is_named(tmp_path, published_high):
    (tmp_path / "grid.toml").write_text(tomli_w.dumps(GRID_STACK))
    events = []
    record = lambda name, state, detail: events.append((name, state, detail))  # noqa: E731
    with zenoh_coordinator(session.load(tmp_path / "grid.toml"), status=record) as coordinator:
        launcher = coordinator.launcher.process.pid
        parents = {int(Path(f"/proc/{h.pid}/stat").read_text().split(")")[1].split()[1])
                   for h in coordinator.children.values()}
        assert parents == {launcher}  # every node forked by the one launcher, none started after another
        assert coordinator.ready_s["start"] > 0
    for name in ("world", "high"):
        assert [state for n, state, _ in events if n == name] == ["starting", "loading", "ready"]
    # the same stack with the agent's model damaged after the checks: only the high level's process sees it
    loaded = session.load(tmp_path / "grid.toml")
    agent = loaded.agents["high"]
    (agent.path / agent.manifest.policy.file).write_bytes(b"not an onnx model")
    events.clear()
    with pytest.raises(RuntimeFailure) as caught:
        with zenoh_coordinator(loaded, status=record) as coordinator:
            pass
    text = str(caught.value)
    assert text.startswith("node 'high' failed to start: could not get ready: ") and "The other nodes are stopped." in text
    assert [(n, state) for n, state, _ in events if state == "failed"] == [("high", "failed")]
    assert node_children() == []


def test_a_node_refuses_a_hostile_control_frame_and_the_run_stops_naming_it():
    loaded = session.load(GRID)
    with pytest.raises(RuntimeFailure) as caught:
        with zenoh_coordinator(loaded) as coordinator:
            rogue = open_session(connect=[coordinator.endpoint])
            try:
                bad = b"AGPC\x02\x03\x01\x00" + (500).to_bytes(4, "little")  # a step promising 500 bytes, with none
                publisher = rogue.declare_publisher(f"agentpkg/{loaded.stack.name}/_ctl/high")
                while not publisher.matching_status.matching:
                    time.sleep(0.01)  # until the route to the node exists, or the frame is lost
                publisher.put(bad)
                for episode in episodes(random_trials(50, seed=1), seed=0):  # the refusal ends one of them
                    coordinator.run_episode(episode)
            finally:
                rogue.close()
    assert str(caught.value).startswith("node 'high' failed: high refused a control message: "
                                        "body of 0 bytes, the header says 500")
    assert node_children() == []


def test_runtime_run_over_zenoh_shows_each_node_ready_and_paces_with_realtime(tmp_path):
    from typer.testing import CliRunner

    from agentpkg.runtime.cli.app import _register, app

    _register()
    text = GRID.read_text().replace("physics_hz = 1.0", "physics_hz = 40.0")
    path = tmp_path / "grid40.toml"
    path.write_text(text)
    report = tmp_path / "report.json"
    result = CliRunner().invoke(app, ["run", str(path), "--episodes", "1", "--transport", "zenoh", "--realtime",
                                      "--report", str(report)])
    assert result.exit_code == 0, result.output
    shown = result.stderr if hasattr(result, "stderr") and result.stderr else result.output
    assert "starting the node processes" in shown
    assert all(f" {name} " in shown for name in ("world", "high")) and shown.count("ready") >= 2
    episode = json.loads(report.read_text())["episodes"][0]
    assert episode["success"] and episode["wall_time_s"] >= episode["sim_time_s"]
    assert node_children() == []
