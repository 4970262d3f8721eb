"""The episode reset is fast AND a fresh load: trajectories equal to the float, whatever ran before.

A world resets by `resetSimulation` and loads the robot without its visual meshes (most of a
Panda's load time; they never touch the physics). Keeping the robot loaded and teleporting it back
was measured and refused: PyBullet's broadphase keeps pair and tree history that no API resets, and
a UR5e episode drifted after 2.5 s of simulated time (docs/runtime.md). These tests pin both claims
with real PyBullet, onnxruntime and the shipped agents. Also: a bad value still ends the episode
naming the port.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agentpkg.client.registry import open_registry
from agentpkg.runtime import session
from agentpkg.runtime.nodes.base import EpisodeFailure, Packed
from agentpkg.runtime.scheduler import Bus, PortCheck, Scheduler, check_value
from agentpkg.runtime.trials import episodes, trials_from_file

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
TRIALS = trials_from_file(EXAMPLES / "demo_trials.toml")


@pytest.fixture
def shipped_agents():
    with open_registry() as registry:
        for name in ("high_stacking", "low_reach_ur5e", "low_reach_panda"):
            registry.publish(ROOT / "agents" / name)


def traced(loaded) -> list[np.ndarray]:
    """Every state the world publishes (cube poses, joints), appended as the episode runs."""
    world, trace = loaded.built.world, []
    publish = world._publish

    def recording():
        out = publish()
        trace.append(np.concatenate([out[k].ravel() for k in ("cube_positions", "joint_positions",
                                                              "joint_velocities", "gripper_state")]))
        return out

    world._publish = recording
    return trace


def run(loaded, trace, episode) -> np.ndarray:
    trace.clear()
    result = Scheduler(loaded.built).run_episode(episode)
    assert result.failure is None, result.failure
    return np.array(trace)


def test_an_episode_after_other_episodes_equals_the_first_episode_of_a_new_world(shipped_agents):
    first, second, third = episodes(TRIALS, seed=0)[:3]
    loaded = session.load(EXAMPLES / "ur5e_stack.toml")
    trace = traced(loaded)
    try:
        fresh = run(loaded, trace, first)
        run(loaded, trace, second)  # the history that broke a keep-the-robot reset at 2.5 s
        run(loaded, trace, third)
        again = run(loaded, trace, first)
    finally:
        loaded.built.close()
    assert len(fresh) > 300 and fresh.shape == again.shape
    assert np.array_equal(fresh, again)  # to the float


def test_loading_the_visual_meshes_changes_no_trajectory(shipped_agents, tmp_path):
    text = (EXAMPLES / "panda_stack.toml").read_text().replace("settle_s = 1.0", "settle_s = 1.0\nvisual_meshes = true")
    (tmp_path / "meshes.toml").write_text(text)
    episode = episodes(TRIALS, seed=0)[0]
    traces = []
    for path in (EXAMPLES / "panda_stack.toml", tmp_path / "meshes.toml"):
        loaded = session.load(path)
        try:
            traces.append(run(loaded, traced(loaded), episode))
        finally:
            loaded.built.close()
    assert loaded.built.world.params["visual_meshes"] is True
    assert traces[0].shape == traces[1].shape and np.array_equal(traces[0], traces[1])


def test_a_bad_value_in_a_packed_publish_still_names_its_port():
    from agentpkg.manifests.ports import Port

    ports = {"a": Port(name="a", type="vector", shape=[2], dtype="float32", unit="m", range=[-1.0, 1.0]),
             "b": Port(name="b", type="vector", shape=[3], dtype="float32", unit="m", range=[0.0, 2.0])}
    bus = Bus({("world", name): PortCheck(port) for name, port in ports.items()})
    good = {"a": np.array([0.5, -0.5], np.float32), "b": np.array([0.0, 1.0, 2.0], np.float32)}
    bus.publish("world", good)
    assert bus.seq[("world", "b")] == 1
    with pytest.raises(EpisodeFailure) as caught:
        bus.publish("world", {**good, "b": np.array([0.0, 2.5, 1.0], np.float32)})
    assert caught.value.reason == "world.b published 2.5 at index 1, outside its range [0, 2]"
    with pytest.raises(EpisodeFailure) as caught:
        bus.publish("world", {**good, "a": np.array([np.nan, 0.0], np.float32)})
    assert caught.value.reason.startswith("world.a published NaN or infinite values")
    buffer = np.array([0.5, -0.5, 0.0, 1.0, np.inf], np.float32)  # a world's packed publish (one buffer)
    with pytest.raises(EpisodeFailure) as caught:
        bus.publish("world", Packed(buffer, {"a": buffer[:2], "b": buffer[2:]}))
    assert caught.value.reason.startswith("world.b published NaN or infinite values")
    buffer[4] = -3.0
    with pytest.raises(EpisodeFailure) as caught:
        bus.publish("world", Packed(buffer, {"a": buffer[:2], "b": buffer[2:]}))
    assert caught.value.reason == "world.b published -3 at index 2, outside its range [0, 2]"
    buffer[4] = 2.0
    bus.publish("world", Packed(buffer, {"a": buffer[:2], "b": buffer[2:]}))
    assert bus.seq[("world", "b")] == 2 and bus.values[("world", "b")][2] == 2.0
    with pytest.raises(EpisodeFailure, match=r"world.a published 3 values, its port declares 2"):
        check_value("world", "a", np.zeros(3, np.float32), bus.checks[("world", "a")])
