"""Recordings (`runtime run --record FILE.mcap`, docs/recording.md), read back as Foxglove and ros2 bag would.

Each run records real episodes (the grid world, and the Panda in PyBullet with the shipped
high-level agent) and the file is read with the `mcap` reader and `mcap_ros2`'s decoder: one channel
per wired output with its ROS 2 type, as many messages as the run published, time never going
back, the episodes' markers and what produced the file; then the high level's decisions are
recomputed from the recorded observations through the project's PolicyRunner. A run over Zenoh must
record the very messages the in-process run records (`recorded_alike`, which the ROS 2 transport's
test calls with transport="ros2"). The shipped .msg definitions are checked against the installed
ROS 2 packages', and rclpy itself reads the recorded CDR.
"""
from __future__ import annotations

import json
import os
import sys
import tomllib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.policy_runner import PolicyRunner
from agentpkg.manifests.ports import Port
from agentpkg.manifests.stack import StackFile
from agentpkg.runtime import session
from agentpkg.runtime.cli.app import app
from agentpkg.runtime.cli.run import run_loaded
from agentpkg.runtime.recording.recorder import EPISODE_TOPIC
from agentpkg.runtime.ros2 import messages, msgdefs, topics
from agentpkg.runtime.scheduler import Bus, Scheduler
from agentpkg.runtime.transport import base as transports
from agentpkg.runtime.trials import random_trials, trials_from_file

ROOT = Path(__file__).resolve().parent.parent
GRID = ROOT / "examples" / "grid_stack.toml"  # the learned high level on the grid world
PLANNER = ROOT / "examples" / "grid_planner_stack.toml"
PANDA = ROOT / "examples" / "panda_ik_stack.toml"


@dataclass
class Recorded:
    """A recording as read back: every message in file order, the channels' types, metadata, attachments."""

    messages: list = field(default_factory=list)  # (topic, log_time, publish_time, sequence, data, ros_msg)
    types: dict[str, str] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)  # the summary's statistics
    metadata: dict[str, dict] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)

    def on(self, topic: str) -> list:
        return [m for m in self.messages if m[0] == topic]


def read(path: Path) -> Recorded:
    found = Recorded()
    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        found.types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        found.counts = {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            found.messages.append((channel.topic, message.log_time, message.publish_time, message.sequence,
                                   message.data, decoded))
        found.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        found.attachments = {a.name: a.data for a in reader.iter_attachments()}
    return found


@pytest.fixture
def high_stacking():
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "high_stacking")


def counted_run(monkeypatch, stack: Path, trials, record: Path) -> tuple[dict, Counter]:
    """An in-process recorded run, and every output's publishes counted on the scheduler's own bus."""
    counts: Counter = Counter()

    class CountingBus(Bus):
        def publish(self, node, outputs):
            super().publish(node, outputs)
            counts.update((node, port) for port in outputs)

    monkeypatch.setattr(Scheduler, "bus_type", CountingBus)
    return run_loaded(session.load(stack), trials, seed=0, show_progress=False, record=record), counts


def wired_ports(stack: Path) -> dict[str, Port]:
    """topic -> the wired output's port, from the stack as built."""
    loaded = session.load(stack)
    try:
        nodes = loaded.built.all_nodes()
        return {topic: nodes[node].outputs[port] for (node, port), topic in topics.wire_topics(loaded.stack).items()}
    finally:
        loaded.built.close()


def check_recording(recorded: Recorded, stack: Path, report: dict) -> None:
    """Types, counts, time line and episode markers, whichever transport recorded it."""
    wired = wired_ports(stack)
    assert recorded.types == {**{t: messages.mapping_for(p).message for t, p in wired.items()},
                              EPISODE_TOPIC: "std_msgs/msg/String"}
    assert {t: len(recorded.on(t)) for t in wired} == report["recording"]["counts"]
    assert all(recorded.counts.get(t, 0) == len(recorded.on(t)) for t in recorded.types)
    times = [m[1] for m in recorded.messages]
    assert times == sorted(times), "written in time order"
    assert all(m[1] == m[2] for m in recorded.messages)
    for topic in wired:  # a message's header stamp is its log time; sequences count per topic
        on = recorded.on(topic)
        assert [m[3] for m in on] == list(range(1, len(on) + 1))
        if hasattr(on[0][5], "header"):
            assert all(m[5].header.stamp.sec * 10**9 + m[5].header.stamp.nanosec == m[1] for m in on)
    markers = [(m[1], json.loads(m[5].data)) for m in recorded.on(EPISODE_TOPIC)]
    episodes = report["episodes"]
    assert [(e["episode"], e["event"]) for _, e in markers] == \
           [(i, event) for i in range(len(episodes)) for event in ("start", "end")]
    start = 0
    for (began, opened), (ended, closed), episode in zip(markers[::2], markers[1::2], episodes):
        assert began == start and opened["trial"] == episode["trial"]
        assert ended == began + round(episode["sim_time_s"] * 1e9) and closed["success"] == episode["success"]
        start = (ended // 10**9 + 1) * 10**9  # the next episode from the first whole second after
        assert not [m for m in recorded.messages if ended < m[1] < start]
    assert json.loads(recorded.metadata["agentpkg.episodes"]["0"]) == {"episode": 0, "start_ns": 0,
                                                                       "end_ns": markers[1][0]}


def check_decisions(recorded: Recorded, stack: Path, observation: str, node: str = "high") -> int:
    """Every decision of the agent node `node` recomputed from the recorded observation before it,
    through the PolicyRunner; the number checked."""
    loaded = session.load(stack)
    loaded.built.close()
    agent = loaded.agents[node]
    manifest = agent.manifest
    runner = PolicyRunner(manifest, (agent.path / manifest.policy.file).read_bytes())
    src = next(w.src for w in loaded.stack.wires if w.dst == (node, observation))
    observed = topics.topic(loaded.stack.name, *src)
    acted = topics.topic(loaded.stack.name, node, manifest.action_port.name)
    port = wired_ports(stack)[observed]
    latest, checked = None, 0
    for topic, *_, decoded in recorded.messages:
        if topic == observed:
            latest = decoded
        elif topic == acted:
            value = messages.mapping_for(port).decode(port, latest)  # the message as the node would read it
            action = runner.act_one({observation: value})
            assert int(np.asarray(action).reshape(-1)[0]) == decoded.data
            checked += 1
    return checked


# ---- in process -------------------------------------------------------------------------------
def test_an_in_process_grid_run_records_every_wire_and_its_decisions_recompute(tmp_path, monkeypatch, high_stacking):
    report, counts = counted_run(monkeypatch, GRID, random_trials(2, seed=3), tmp_path / "grid.mcap")
    recorded = read(tmp_path / "grid.mcap")
    check_recording(recorded, GRID, report)
    assert report["recording"]["counts"] == {"/grid_stack/world/occupancy": counts["world", "occupancy"],
                                             "/grid_stack/high/action": counts["high", "action"]}
    assert counts["high", "action"] == sum(e["high_steps"] for e in report["episodes"])
    assert check_decisions(recorded, GRID, "occupancy") == counts["high", "action"]
    assert recorded.attachments["grid_stack.toml"] == GRID.read_bytes()
    assert json.loads(recorded.attachments["lock.json"]) == report["lock"]
    assert recorded.metadata["agentpkg"]["transport"] == "inprocess"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_a_physics_run_records_joint_states_points_and_the_high_levels_decisions(tmp_path, monkeypatch,
                                                                                 high_stacking):
    trials = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
    report, counts = counted_run(monkeypatch, PANDA, trials, tmp_path / "panda.mcap")
    recorded = read(tmp_path / "panda.mcap")
    check_recording(recorded, PANDA, report)
    wired = topics.wire_topics(StackFile.model_validate(tomllib.loads(PANDA.read_text())))
    assert report["recording"]["counts"] == {topic: counts[key] for key, topic in wired.items()}
    assert recorded.types["/panda_ik_stack/world/joint_positions"] == "sensor_msgs/msg/JointState"
    joints = recorded.on("/panda_ik_stack/world/joint_positions")[-1][5]
    assert list(joints.name) == [f"panda_joint{i}" for i in range(1, 8)] and len(joints.position) == 7
    target = recorded.on("/panda_ik_stack/middle/target")[0][5]
    assert target.header.frame_id == "base_link"
    assert check_decisions(recorded, PANDA, "occupancy") == report["episodes"][0]["high_steps"] > 0


def test_rclpy_reads_the_recorded_cdr_as_the_messages_it_would_receive(tmp_path, high_stacking):
    """What `ros2 bag play` publishes is the recorded CDR itself: rclpy must deserialize it to the
    same fields mcap_ros2 decodes."""
    serialization = pytest.importorskip("rclpy.serialization")
    trials = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
    run_loaded(session.load(PANDA), trials, seed=0, show_progress=False, record=tmp_path / "panda.mcap")
    recorded = read(tmp_path / "panda.mcap")
    for topic, kind in recorded.types.items():
        first = recorded.on(topic)[0]
        received = serialization.deserialize_message(first[4], messages.message_class(kind))
        assert _fields(received) == _fields(first[5]), topic


def _fields(message) -> dict:
    """A message's fields as plain values (an rclpy message and an mcap_ros2 one alike)."""
    names = message.get_fields_and_field_types() if hasattr(message, "get_fields_and_field_types") else \
        {name: None for name in message.__slots__}
    out = {}
    for name in names:
        value = getattr(message, name)
        if hasattr(value, "__slots__") and not isinstance(value, (str, bytes)):
            value = _fields(value)
        elif isinstance(value, (list, tuple)) and value and hasattr(value[0], "__slots__"):
            value = [_fields(item) for item in value]
        elif not isinstance(value, (str, int, float, bool)):
            value = [v if isinstance(v, str) else float(v) for v in value]
        out[name] = value
    return out


# ---- over node processes ------------------------------------------------------------------------
def recorded_alike(tmp_path: Path, stack: Path, trials, transport: str) -> tuple[Recorded, dict]:
    """The same episodes recorded in process and over `transport`: the same messages on every topic
    (times, sequences and bytes), the episodes the same; the transport's recording and report.
    The ROS 2 transport's test calls this with transport="ros2"."""
    here = run_loaded(session.load(stack), trials, seed=0, show_progress=False, record=tmp_path / "inprocess.mcap")
    there = run_loaded(session.load(stack), trials, seed=0, show_progress=False, transport=transport,
                       record=tmp_path / f"{transport}.mcap")
    fixed = ("success", "high_steps", "sim_time_s", "failure", "trial")
    assert [{k: e[k] for k in fixed} for e in there["episodes"]] == [{k: e[k] for k in fixed} for e in here["episodes"]]
    inprocess, remote = read(tmp_path / "inprocess.mcap"), read(tmp_path / f"{transport}.mcap")
    assert remote.types == inprocess.types
    for topic in inprocess.types:
        assert [m[1:5] for m in remote.on(topic)] == [m[1:5] for m in inprocess.on(topic)], topic
    # and in the same order across topics: a tick's messages as the in-process scheduler publishes them
    assert [(m[0], *m[1:5]) for m in remote.messages] == [(m[0], *m[1:5]) for m in inprocess.messages]
    check_recording(remote, stack, there)
    assert remote.metadata["agentpkg"]["transport"] == transport
    return remote, there


def test_a_grid_run_over_zenoh_records_what_the_in_process_run_records(tmp_path, high_stacking):
    recorded, report = recorded_alike(tmp_path, GRID, random_trials(2, seed=3), "zenoh")
    wires = report["transport"]["wires"]  # what the receiving nodes counted
    assert report["recording"]["counts"] == {"/grid_stack/world/occupancy": wires["world.occupancy -> high.occupancy"]["messages"],
                                             "/grid_stack/high/action": wires["high.action -> world.action"]["messages"]}
    assert check_decisions(recorded, GRID, "occupancy") == sum(e["high_steps"] for e in report["episodes"])


def test_a_physics_run_over_zenoh_records_what_the_in_process_run_records(tmp_path, high_stacking):
    trials = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
    recorded, report = recorded_alike(tmp_path, PANDA, trials, "zenoh")
    wires = report["transport"]["wires"]
    assert report["recording"]["counts"]["/panda_ik_stack/low/joint_velocity_targets"] == \
           wires["low.joint_velocity_targets -> world.joint_velocity_targets"]["messages"]
    assert check_decisions(recorded, PANDA, "occupancy") == report["episodes"][0]["high_steps"]


# ---- the file, the command ----------------------------------------------------------------------
def test_a_run_that_fails_leaves_no_recording_and_no_temporary_file(tmp_path):
    def interrupt(result):
        raise KeyboardInterrupt

    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(KeyboardInterrupt):
        run_loaded(session.load(PLANNER), random_trials(2, seed=1), seed=0, show_progress=False,
                   record=out / "run.mcap", on_episode=interrupt)
    assert list(out.iterdir()) == []


def test_the_command_says_what_it_recorded_and_refuses_a_folder_or_an_input(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    done = runner.invoke(app, ["run", str(PLANNER), "--episodes", "2", "--record", "run.mcap"])
    assert done.exit_code == 0, done.output
    assert "recording: run.mcap (50 messages on 2 topics, 2 episodes, 8 kB)" in " ".join(done.output.split())
    (tmp_path / "folder").mkdir()
    done = runner.invoke(app, ["run", str(PLANNER), "--record", "folder"])  # the CLI's handler prints the error
    assert done.exception.message == "--record folder: is a folder, not a file"
    assert done.exception.hint == "Give a file name in it, e.g. folder/run.mcap. Nothing was run."
    done = runner.invoke(app, ["run", str(PLANNER), "--record", "same.json", "--report", "same.json"])
    assert done.exception.message.startswith("--report and --record are the same file (same.json)")


def test_a_transport_without_the_record_feature_is_refused_naming_those_with_it():
    info = transports.TransportInfo(name="bare", summary="", supports=frozenset(), open=lambda loaded, options: None)
    with pytest.raises(ConfigError) as caught:
        transports.check_supported(info, record=True)
    assert caught.value.message.startswith("--record needs the run's messages to reach this process")
    assert {"inprocess", "zenoh"} <= set(transports.supporting("record"))
    assert caught.value.message.endswith("transport 'bare' does not support it: run it with --transport "
                                         + " or ".join(transports.supporting("record")))


def test_topic_names_are_valid_ros2_names_and_a_collision_names_both_outputs():
    assert topics.topic("my-stack.v2", "2nd", "a__b") == "/my_stack_v2/_2nd/a_b"
    stack = StackFile.model_validate({
        "name": "s", "world": {"kind": "grid", "physics_hz": 1.0},
        "nodes": {"a-b": {"logic": "planner", "trigger": "world.step_done"},
                  "a_b": {"logic": "planner", "trigger": "world.step_done"}},
        "wires": [{"from": "world.occupancy", "to": "a-b.occupancy"}, {"from": "a-b.action", "to": "world.action"},
                  {"from": "a_b.action", "to": "a_b.occupancy"}]})
    with pytest.raises(ConfigError) as caught:
        topics.wire_topics(stack)
    assert caught.value.message == "outputs a-b.action and a_b.action would both be the ROS 2 topic /s/a_b/action"


# ---- the shipped message definitions ------------------------------------------------------------
def test_the_shipped_message_definitions_are_the_installed_ros2_packages_files(monkeypatch):
    packages = pytest.importorskip("ament_index_python.packages")
    # the ROS 2 wheels put their share folders under this environment's prefix and set no AMENT_PREFIX_PATH
    monkeypatch.setenv("AMENT_PREFIX_PATH", os.environ.get("AMENT_PREFIX_PATH") or sys.prefix)
    for name in msgdefs.shipped():
        package, _, message = name.partition("/")
        installed = Path(packages.get_package_share_directory(package)) / "msg" / f"{message}.msg"
        assert msgdefs.msg_text(name) == installed.read_text(encoding="utf-8"), name


def test_every_message_of_the_table_has_its_full_definition_in_rosbag2s_layout():
    kinds = {m.message for m in messages.MAPPINGS} | set(messages._ARRAY_FOR_DTYPE.values())
    for kind in kinds:
        assert msgdefs.full_definition(kind).startswith(msgdefs.msg_text(kind))
    text = msgdefs.full_definition("geometry_msgs/msg/PointStamped")
    parts = text.split("\n" + "=" * 80 + "\n")
    assert [p.splitlines()[0] for p in parts[1:]] == \
           ["MSG: geometry_msgs/Point", "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    with pytest.raises(ConfigError) as caught:
        msgdefs.full_definition("my_msgs/msg/Thing")
    assert caught.value.message == "no message definition for 'my_msgs/Thing': a recording stores each message's definition"


def test_the_command_docs_recording_md_shows_runs_as_printed(tmp_path):
    from tests.test_docs_console import Shell, block, workdir

    work = workdir(tmp_path, "examples/grid_planner_stack.toml")
    Shell(work, tmp_path / "home").run_block(block(
        "docs/recording.md", "runtime run examples/grid_planner_stack.toml --episodes 2 --record run.mcap"))
    assert read(work / "run.mcap").counts == {"/grid_planner_stack/world/occupancy": 26,
                                              "/grid_planner_stack/high/action": 24, EPISODE_TOPIC: 4}
