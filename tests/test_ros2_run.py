"""`runtime run --transport ros2`: every node its own process and ROS 2 node, in lockstep with the in-process run.

Real rclpy and Fast DDS across processes, each test in its own ROS_DOMAIN_ID with localhost-only
discovery (tests/ros2_env.py). What is checked: the same episodes as in process (grid and
physics stacks), the graph a ROS 2 user sees (a node per stack node on use_sim_time, a topic per
wired output, /clock going forward), a node started by hand (`--external`, `runtime ros2 node
NODE --stack STACK`), a recording over ROS 2 equal to the in-process one, and names ROS 2 cannot
carry refused before anything starts.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import ConfigError
from agentpkg.runtime import session
from agentpkg.runtime.cli.run import run_loaded
from agentpkg.runtime.trials import random_trials, trials_from_file
from tests.ros2_env import child_env
from tests.test_record import check_decisions, recorded_alike
from tests.test_zenoh_run import node_children

ROOT = Path(__file__).resolve().parent.parent
GRID = ROOT / "examples" / "grid_planner_stack.toml"
LEARNED_GRID = ROOT / "examples" / "grid_stack.toml"
TOPICS = ("/agentpkg/grid_planner_stack/world/occupancy", "/agentpkg/grid_planner_stack/high/action")
FIXED = ("success", "high_steps", "sim_time_s", "failure", "trial")


@pytest.fixture
def high_stacking():
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "high_stacking")


def same_episodes(stack: Path, trials, **options) -> tuple[dict, dict]:
    inprocess = run_loaded(session.load(stack), trials, seed=0, show_progress=False)
    ros2 = run_loaded(session.load(stack), trials, seed=0, show_progress=False, transport="ros2", **options)
    assert [{k: e[k] for k in FIXED} for e in ros2["episodes"]] == [{k: e[k] for k in FIXED} for e in inprocess["episodes"]]
    assert ros2["summary"]["success_rate"] == inprocess["summary"]["success_rate"]
    return inprocess, ros2


class GraphWatcher:
    """An rclpy node in the test process that records /clock and the graph while a run goes on."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("watcher", context=self.context)
        self.clock: list[float] = []
        self.node.create_subscription(Clock, "/clock", lambda m: self.clock.append(m.clock.sec + m.clock.nanosec * 1e-9), 100)
        self.nodes: set[str] = set()
        self.topics: dict[str, list[str]] = {}
        self.sim_time: dict[str, bool] = {}
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running:
            self.executor.spin_once(timeout_sec=0.05)
            for name, namespace in self.node.get_node_names_and_namespaces():
                self.nodes.add(f"{namespace.rstrip('/')}/{name}")
            for topic, types in self.node.get_topic_names_and_types():
                self.topics[topic] = types

    def close(self) -> None:
        import rclpy

        self._running = False
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def test_grid_stack_over_ros2_matches_the_in_process_run_and_shows_its_graph(ros_domain):
    watcher = GraphWatcher()
    wanted = {"/grid_planner_stack/world", "/grid_planner_stack/high", "/grid_planner_stack/agentpkg_coordinator"}

    def seen_while_running(result) -> None:
        # the run's processes exist until it ends: the watcher's discovery of them must not race it
        deadline = time.monotonic() + 30
        while not (wanted <= watcher.nodes and set(TOPICS) <= set(watcher.topics)) and time.monotonic() < deadline:
            time.sleep(0.05)

    try:
        _, ros2 = same_episodes(GRID, random_trials(3, seed=4), on_episode=seen_while_running)
        deadline = time.monotonic() + 10
        while len(watcher.clock) < sum(e["high_steps"] for e in ros2["episodes"]) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        watcher.close()
    assert ros2["summary"]["success_rate"] == 1.0
    transport = ros2["transport"]
    assert transport["kind"] == "ros2" and transport["processes"] == 2
    action = transport["wires"]["high.action -> world.action"]
    assert action["messages"] == sum(e["high_steps"] for e in ros2["episodes"]) and action["late"] == 0
    # a ROS 2 node per stack node (and the coordinator), in the stack's namespace
    assert wanted <= watcher.nodes
    # a topic per wired output, carrying the wire format
    for topic in TOPICS:
        assert watcher.topics[topic] == ["std_msgs/msg/UInt8MultiArray"]
    # the world's clock: one message a world step, never going back, across the episodes
    assert watcher.clock and watcher.clock == sorted(watcher.clock)
    assert watcher.clock[-1] >= sum(e["sim_time_s"] for e in ros2["episodes"][:-1])
    assert node_children() == []


def test_physics_episodes_over_ros2_match_the_in_process_run(ros_domain, high_stacking):
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "low_reach_panda")
    trials = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:2]
    _, ros2 = same_episodes(ROOT / "examples" / "panda_stack.toml", trials)
    assert all(e["success"] for e in ros2["episodes"])
    assert ros2["transport"]["processes"] == 5
    assert ros2["transport"]["wires"]["middle.target -> low.goal"]["messages"] > 0
    assert node_children() == []


def test_a_node_started_by_hand_joins_the_run(ros_domain):
    """`--external high`: the run waits for `runtime ros2 node high --stack STACK`, started here as
    a user would in another terminal, and the episodes are the in-process run's."""
    command = [str(Path(sys.executable).parent / "runtime"), "ros2", "node", "high", "--stack", str(GRID)]
    by_hand = subprocess.Popen(command, env=child_env(ros_domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        inprocess = run_loaded(session.load(GRID), random_trials(2, seed=6), seed=0, show_progress=False)
        ros2 = run_loaded(session.load(GRID), random_trials(2, seed=6), seed=0, show_progress=False,
                          transport="ros2", external=("high",))
        assert [{k: e[k] for k in FIXED} for e in ros2["episodes"]] == \
               [{k: e[k] for k in FIXED} for e in inprocess["episodes"]]
        assert ros2["transport"]["remote_nodes"] == ["high"] and ros2["transport"]["processes"] == 1
        assert by_hand.wait(timeout=30) == 0  # told to quit when the run ended
    finally:
        if by_hand.poll() is None:
            by_hand.kill()
        by_hand.wait()


def test_a_recording_over_ros2_equals_the_in_process_one(ros_domain, tmp_path, high_stacking):
    recorded, report = recorded_alike(tmp_path, LEARNED_GRID, random_trials(2, seed=3), "ros2")
    assert check_decisions(recorded, LEARNED_GRID, "occupancy") == sum(e["high_steps"] for e in report["episodes"])


def test_a_name_ros2_cannot_carry_is_refused_before_anything_starts(ros_domain, tmp_path):
    stack = tmp_path / "bad.toml"
    stack.write_text(GRID.read_text().replace('name = "grid_planner_stack"', 'name = "grid-planner"'))
    with pytest.raises(ConfigError) as caught:
        run_loaded(session.load(stack), random_trials(1, seed=0), seed=0, show_progress=False, transport="ros2")
    assert "'grid-planner'" in str(caught.value) and "ROS 2" in str(caught.value)
    assert "letters, digits and '_'" in caught.value.hint
    assert node_children() == []


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGSTOP])
def test_a_node_that_dies_or_hangs_over_ros2_ends_the_run_with_its_name(ros_domain, how):
    """The ROS 2 bus has no liveliness tokens: a killed node is found by its process's end, a hung
    one by its heartbeats (best effort, subscribed as such) going quiet."""
    from agentpkg.manifests.errors import RuntimeFailure
    from agentpkg.runtime.transport.coordinator import zenoh_coordinator
    from agentpkg.runtime.trials import episodes

    episode = episodes(random_trials(1, seed=1), seed=0)[0]
    with pytest.raises(RuntimeFailure) as caught:
        with zenoh_coordinator(session.load(GRID), bus="ros2") as coordinator:
            high = coordinator.children["high"].pid
            coordinator.run_episode(episode, on_tick=lambda tick: os.kill(high, how) if tick == 3 else None)
    text = str(caught.value)
    assert text.startswith("node 'high' failed: ")
    assert ("killed by signal 9" in text) if how == signal.SIGKILL else ("no heartbeat for" in text)
    assert node_children() == []
