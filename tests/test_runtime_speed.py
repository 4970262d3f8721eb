"""The runtime's fast paths give the numbers of the plain ones: the same episode, message by message.

The scheduler skips the due checks of quiet ticks, publishes the world's state as one checked
float32 buffer, runs agents on IO-bound preallocated buffers and judges the goal cells on plain
floats (docs/runtime.md, "What an episode costs"). Each test here runs a real episode (PyBullet,
onnxruntime, the shipped agents) against the loop as it was before them: every port checked on its
own, `PolicyRunner.act_one`, the IK node's numpy velocity law, the world's state and goal-cell check recomputed with numpy as they were;
then compares every message, bit for bit. The GIF's frames, drawn after the
run from recorded poses, are compared with frames drawn during it.
"""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from agentpkg.client.registry import open_registry
from agentpkg.manifests.stack import WORLD
from agentpkg.runtime import session
from agentpkg.runtime.gif import GifRecorder
from agentpkg.runtime.logic.ik_node import IKNode
from agentpkg.runtime.nodes.agent_node import AgentNode
from agentpkg.runtime.nodes.base import EpisodeFailure
from agentpkg.runtime.robots.sim import p
from agentpkg.runtime.scheduler import Bus, PackedCheck, PortCheck, Scheduler, TickPlan, _float32_inside, check_value
from agentpkg.runtime.trials import episodes, trials_from_file

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
EPISODE = episodes(trials_from_file(EXAMPLES / "demo_trials.toml")[:1], seed=0)[0]


@pytest.fixture
def shipped_agents():
    with open_registry() as registry:
        for name in ("high_stacking", "low_reach_ur5e", "low_reach_panda"):
            registry.publish(ROOT / "agents" / name)


class RecordingBus(Bus):
    """A plain bus that checks every port on its own (a packed publish as a plain dict) and logs each message."""

    def __init__(self, checks):
        super().__init__(checks)
        self.log: list[tuple[int, str, str, bytes]] = []

    def publish(self, node, outputs):
        super().publish(node, dict(outputs))
        self.log += [(self.now, node, port, np.asarray(v).tobytes()) for port, v in outputs.items()]


class FastLog(Bus):
    """The scheduler's own bus, logging what it accepted (packed publishes stay packed)."""

    def __init__(self, checks):
        super().__init__(checks)
        self.log: list[tuple[int, str, str, bytes]] = []

    def publish(self, node, outputs):
        super().publish(node, outputs)
        self.log += [(self.now, node, port, np.asarray(v).tobytes()) for port, v in outputs.items()]


def plain_agent_step(node: AgentNode, inputs: dict) -> dict:
    """AgentNode.step as it was: PolicyRunner.act_one on a dict of the inputs."""
    if len(inputs) < len(node.inputs):
        return {}
    action = node.policy.act_one({name: inputs[name] for name in node.inputs})
    return {node.action.name: np.asarray(action, dtype=node.action.dtype).reshape(node.action.shape)}


def plain_ik_step(node: IKNode, inputs: dict) -> dict:
    """IKNode.step as it was: `IKController.act`'s numpy formula on the solver's solution."""
    if len(inputs) < len(node.inputs):
        return {}
    ik = node.controller
    q = np.asarray(inputs["joint_positions"], dtype=np.float64)
    v = ik.gain * (ik.solve(np.asarray(inputs["goal"], dtype=np.float64), q) - q)
    v *= min(1.0, float(np.min(ik.speed_fraction * ik.model.velocity_limits / (np.abs(v) + 1e-12))))
    return {node.action.name: v.astype(np.float32)}


def plain_world_state(world) -> dict[str, np.ndarray]:
    """What the world publishes, computed as before: numpy arrays, the TCP through `tcp_pose`."""
    c, body, dof = world.client, world.sim.body, world.model.dof
    states = p.getJointStates(body, world.sim.arm + world.sim.fingers, physicsClientId=c)
    tcp, rot = world.sim.tcp_pose()
    cubes = np.array([world.frames.to_base(p.getBasePositionAndOrientation(b, physicsClientId=c)[0])
                      for b in world.cubes])
    mean = sum(s[0] for s in states[dof:]) / len(world.sim.fingers)
    m = world.model
    closure = min(1.0, max(0.0, (m.finger_open - mean) / (m.finger_open - m.finger_closed)))
    f32 = np.float32
    return {"joint_positions": np.array([s[0] for s in states[:dof]]).astype(f32),
            "joint_velocities": np.array([s[1] for s in states[:dof]]).astype(f32),
            "tcp_position": tcp.astype(f32), "tcp_z_axis": rot[:, 2].astype(f32), "dt": np.array([world.dt], f32),
            "cube_positions": cubes.astype(f32), "gripper_state": np.array([closure], f32), "_cubes64": cubes}


def plain_in_place(world, cubes: np.ndarray) -> bool:
    """The goal-cell check as it was, on numpy arrays."""
    ws, P = world.workspace, world.params
    centres = np.array([ws.cell_position(*cell) for cell in world.episode.trial.goal_cells])
    d = cubes[None, :, :] - centres[:, None, :]
    near = (np.hypot(d[..., 0], d[..., 1]) <= P["xy_tolerance_m"]) & (np.abs(d[..., 2]) <= P["z_tolerance_m"])
    return any(near[0, a] and near[1, b] and near[2, c] for a, b, c in itertools.permutations(range(3)))


def plain_episode(loaded, episode) -> tuple[tuple, list]:
    """The episode as the scheduler ran it before the fast paths: the same plan (due checks once per
    run of quiet ticks), but every port checked alone, agents through `PolicyRunner.act_one`, and the
    world's state and goal-cell check recomputed the old way at every publish."""
    built = loaded.built
    plan, world, nodes = TickPlan(built.stack), built.world, built.nodes
    bus = RecordingBus(Scheduler(built).checks)
    hz, tick, verdict, failure = world.tick_hz, 0, None, None
    plan.reset()

    def inputs_of(slot):
        present, new = plan.take_new(bus, slot)
        return {port: bus.values[source] for port, source in present}, new

    try:
        bus.publish(WORLD, world.reset(episode))
        for slot in plan.slots:
            bus.publish(slot.name, nodes[slot.name].reset(episode))
        while verdict is None:
            bus.now = tick
            for slot in plan.slots:
                if plan.due(bus, slot, tick, world.completing):
                    node, (inputs, new) = nodes[slot.name], inputs_of(slot)
                    plain = plain_agent_step if isinstance(node, AgentNode) else plain_ik_step if isinstance(node, IKNode) else None
                    out = plain(node, inputs) if plain else node.step(tick / hz, inputs, new)
                    bus.publish(slot.name, out)
                    slot.steps += 1
            inputs, new = inputs_of(plan.world_slot)
            for _ in range(plan.quiet_ticks(tick)):
                bus.now = tick
                out = world.step(tick / hz, inputs, new)
                if out:
                    expected = plain_world_state(world)
                    for port, value in out.items():
                        assert np.array_equal(value, expected[port]), (tick, port)
                    assert world._in_place == plain_in_place(world, expected["_cubes64"]), tick
                bus.publish(WORLD, out)
                new = frozenset()
                tick += 1
                verdict = world.status()
                if verdict is not None:
                    break
    except EpisodeFailure as error:
        failure = error.reason
    success, reason = verdict if verdict else (False, failure)
    return (success, reason, tick, sum(s.steps for s in plan.slots if s.trigger)), bus.log


def fast_episode(loaded, episode) -> tuple[tuple, list]:
    scheduler = Scheduler(loaded.built)
    scheduler.bus_type = FastLog
    result = scheduler.run_episode(episode)
    return (result.success, result.failure, round(result.sim_time_s * loaded.built.world.tick_hz),
            result.high_steps), scheduler.bus.log


@pytest.mark.parametrize("stack", ["panda_stack", "ur5e_stack", "ur5e_stack sensor_hz=60", "panda_ik_stack"])
def test_the_fast_paths_publish_every_message_of_the_loop_as_it_was(shipped_agents, stack, tmp_path):
    name, _, sensor = stack.partition(" ")
    path = EXAMPLES / f"{name}.toml"
    if sensor:  # the world publishes inside runs of quiet ticks (every 4 ticks, the nodes every 6)
        path = tmp_path / "sensor.toml"
        path.write_text((EXAMPLES / f"{name}.toml").read_text().replace("[world.params]", f"[world.params]\n{sensor}"))
    loaded = session.load(path)
    try:
        plain_outcome, plain_log = plain_episode(loaded, EPISODE)
        fast_outcome, fast_log = fast_episode(loaded, EPISODE)
    finally:
        loaded.built.close()
    if sensor:
        assert loaded.built.world.every == 4
    else:
        assert plain_outcome[0] is True and plain_outcome[3] > 5  # a real stacking episode, not a trivial one
    assert fast_outcome == plain_outcome
    assert len(fast_log) == len(plain_log) > 3000
    assert fast_log == plain_log  # every message: tick, node, port and bytes


def test_float32_bounds_give_the_float64_verdicts():
    rng = np.random.default_rng(7)
    bounds = np.concatenate([rng.normal(0, 3, 2000), [np.finfo(np.float64).max, -np.finfo(np.float64).max, 0.0,
                                                      float(np.float32(0.1)), 0.1]])
    with np.errstate(over="ignore"):
        near = np.clip(bounds, -3e38, 3e38).astype(np.float32)
    values = np.concatenate([rng.normal(0, 3, 2000).astype(np.float32), near,
                             np.nextafter(near, np.float32(np.inf)), np.nextafter(near, np.float32(-np.inf)),
                             np.array([np.inf, -np.inf, np.nan, 3.4e38, -3.4e38], np.float32)])
    big = np.finfo(np.float64).max  # an unbounded port's bounds: finite in float32, so infinities still fail
    assert np.isfinite(_float32_inside(np.array([-big]), up=True)) and np.isfinite(_float32_inside(np.array([big]), up=False))
    for up in (True, False):
        inner = _float32_inside(bounds, up)
        assert inner.dtype == np.float32
        for bound, bound32 in zip(bounds, inner):
            wanted = values.astype(np.float64) >= bound if up else values.astype(np.float64) <= bound
            got = values >= bound32 if up else values <= bound32
            assert np.array_equal(wanted, got), bound


def test_a_small_port_still_names_nan_and_out_of_range_values():
    from agentpkg.manifests.ports import Port

    port = Port(name="v", type="vector", shape=[7], dtype="float32", unit="rad/s", range=[-2.0, 2.0])
    check = PortCheck(port)
    assert check.small is not None  # the plain-float path is the one under test
    good = np.linspace(-2.0, 2.0, 7, dtype=np.float32)
    assert check_value("low", "v", good, check) is good
    with pytest.raises(EpisodeFailure) as caught:
        check_value("low", "v", np.array([0, 0, 0, 2.5, 0, 0, 0], np.float32), check)
    assert caught.value.reason == "low.v published 2.5 at index 3, outside its range [-2, 2]"
    with pytest.raises(EpisodeFailure) as caught:
        check_value("low", "v", np.array([0, 0, 0, 0, 0, np.nan, 0], np.float32), check)
    assert caught.value.reason.startswith("low.v published NaN or infinite values: [0.0, 0.0, 0.0, 0.0, 0.0, nan")
    packed = PackedCheck([check])
    assert packed.low32.dtype == np.float32 and (packed.low32 >= packed.low).all()


def test_gif_frames_drawn_after_the_run_are_the_frames_of_the_episode(shipped_agents, tmp_path):
    loaded = session.load(EXAMPLES / "ur5e_stack.toml")
    world, during = loaded.built.world, []
    try:
        recorder = GifRecorder(world, fps=1.0)

        def on_tick(tick):
            recorder.on_tick(tick)
            if tick % recorder.every == 0:
                during.append(world.frame())  # drawn now, from the world as it is at this tick

        result = Scheduler(loaded.built).run_episode(EPISODE, on_tick)
        after = [np.asarray(frame) for frame in recorder._draw()]
        frames = recorder.save(tmp_path / "run.gif")
    finally:
        loaded.built.close()
    assert result.success and frames == len(during) == len(after) >= 10
    assert all(np.array_equal(a, b) for a, b in zip(after, during))
    assert not np.array_equal(after[0], after[len(after) // 2])  # the arm moved: frames show the episode
    with Image.open(tmp_path / "run.gif") as image:
        assert image.format == "GIF" and image.n_frames == frames and image.size == (200, 150)


def test_perception_on_floats_sees_the_grid_the_array_functions_give():
    """Perception's float path against `held_cube` and `nearest_cell` on arrays (the old observe), on
    random scenes around the grid: cubes near the TCP, on cell borders, off the grid, grippers either side
    of the closed threshold. Both draw the same noise from their own seeded generators."""
    from agentpkg.runtime.nodes.base import NodeContext
    from agentpkg.runtime.tasks.stacking import grid
    from agentpkg.runtime.tasks.stacking.perception import Perception, held_cube, nearest_cell

    fast, plain = Perception(NodeContext("perception")), Perception(NodeContext("perception"))
    fast.goal_cells = plain.goal_cells = grid.tower_cells((1, 2))
    ws, P = plain.workspace, plain.params
    rng = np.random.default_rng(7)
    held_seen = 0
    for i in range(3000):
        fast.rng, plain.rng = np.random.default_rng(i), np.random.default_rng(i)
        tcp = (np.array([ws.center[0], ws.center[1], 0.1]) + rng.uniform(-0.3, 0.3, 3)).astype(np.float32)
        cubes = (tcp + rng.normal(0.0, 0.03, (3, 3))).astype(np.float32)
        if i % 3 == 0:  # on cell borders: half a pitch off a centre, a cube's height
            cubes[:, 0] = ws.center[0] + ws.pitch * (rng.integers(-2, 2, 3) + 0.5)
            cubes[:, 2] = ws.cube_size * rng.integers(0, 3, 3)
        closure = float(rng.choice([0.0, 0.1, 0.3, 0.0999]))
        noisy = np.asarray(cubes, dtype=float) + plain.rng.normal(0.0, P["noise_m"], (3, 3))
        held = held_cube(noisy, np.asarray(tcp, dtype=float), closure, P["closed_threshold"], P["held_radius_m"])
        held_seen += held >= 0
        expected = grid.build_observation([nearest_cell(xyz, ws) for xyz in noisy], nearest_cell(tcp, ws), held,
                                          plain.goal_cells)
        assert np.array_equal(fast.observe(cubes, tcp, closure), expected), i
    assert held_seen > 100  # the held-cube branch was exercised
