"""Perturbations (`runtime run --perturb`, `runtime perturb`): each one really applies, runs
reproduce from their reports, bad values are refused naming the key and its range.

Real PyBullet (DIRECT), the real middle level and IK node, the real scheduler; nodes are wrapped
only to record what they receive. The physics runs are a few simulated seconds each.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import AgentpkgError, ConfigError, StackError
from agentpkg.runtime import perturb, session
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.nodes.base import Episode, NodeContext
from agentpkg.runtime.robots.sim import p
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.tasks.stacking.perception import Perception
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.worlds import scene
from agentpkg.runtime.worlds.pybullet_world import PyBulletWorld
from tests.hostile import refused

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
TRIAL = Trial(cubes=((0, 0), (1, 0), (2, 1)), goal=(1, 1))
runner = CliRunner()
_register()


def refusal(args: list[str]) -> str:
    """The one-paragraph error a command ends with (the console script prints it, status 1)."""
    result = runner.invoke(app, args)
    assert result.exit_code == 1 and isinstance(result.exception, AgentpkgError), (result.output, result.exception)
    return " ".join(str(result.exception).split())

# The world, the middle level (its reset publishes the home target) and the IK node: the arm holds
# its pose at home while every world port streams, so a port's spread over time is its noise.
ARM_STACK = """
name = "arm_only"
[world]
kind = "pybullet"
robot = "panda"
physics_hz = 240.0
[world.params]
time_limit_s = {limit}
[nodes.middle]
logic = "stacking_middle"
rate_hz = 40.0
[nodes.low]
logic = "ik"
rate_hz = 40.0
""" + "".join(f'[[wires]]\nfrom = "{a}"\nto = "{b}"\n' for a, b in [
    ("world.tcp_position", "middle.tcp_position"), ("world.cube_positions", "middle.cube_positions"),
    ("middle.target", "low.goal"), ("world.joint_positions", "low.joint_positions"),
    ("world.joint_velocities", "low.joint_velocities"), ("world.tcp_position", "low.tcp_position"),
    ("world.tcp_z_axis", "low.tcp_z_axis"), ("world.dt", "low.dt"),
    ("low.joint_velocity_targets", "world.joint_velocity_targets"), ("middle.gripper", "world.gripper")])


def arm_run(tmp_path, spec: str, seconds: float = 3.0, seed: int = 1):
    """One episode of the arm stack under `spec`: (hooks, what low received per step, world log)."""
    path = tmp_path / "arm.toml"
    path.write_text(ARM_STACK.replace("{limit}", str(seconds)))
    loaded = session.load(path)
    hooks, derived = perturb.prepare(loaded.built, perturb.parse(spec))
    scheduler = Scheduler(loaded.built, perturbation=hooks)
    low, world = loaded.built.nodes["low"], loaded.built.world
    received, published, commanded = [], [], []
    low_step, world_advance, world_reset = low.step, world.advance, world.reset

    def record_reset(episode):
        out = world_reset(episode)
        published.append((0, {f"world.{k}": np.array(v) for k, v in out.items()}))
        return out

    def record_low(t, inputs, new):
        received.append((round(t * 240), {k: np.array(v) for k, v in inputs.items()}))
        out = low_step(t, inputs, new)
        published.append((round(t * 240), {k: np.array(v) for k, v in out.items()}))
        return out

    def record_world(tick, hz, inputs, new, ticks):
        # the scheduler steps the world through `advance` (a run of quiet ticks in one call)
        if "joint_velocity_targets" in new:
            commanded.append((tick, np.array(inputs["joint_velocity_targets"])))
        done, out = world_advance(tick, hz, inputs, new, ticks)
        if out:
            published.append((tick + done - 1, {f"world.{k}": np.array(v) for k, v in out.items()}))
        return done, out

    low.step, world.advance, world.reset = record_low, record_world, record_reset
    try:
        scheduler.run_episode(Episode(0, TRIAL, seed=seed))
    finally:
        loaded.built.close()
    return hooks, derived, received, published, commanded


# ---- parsing -------------------------------------------------------------------------------------

@pytest.mark.parametrize("spec,message", [
    ("obs_nois=2", r"unknown key 'obs_nois'.*did you mean 'obs_noise'"),
    ("drop=0.9", r"drop=0\.9: must be a number in \[0, 0\.5\]"),
    ("latency_ms=nan", r"latency_ms: 'nan' is not a number .*; latency_ms takes a number in \[0, 500\]"),
    ("cube_mass=inf", r"cube_mass: 'inf' is not a number .*; cube_mass takes a number in \[0\.1, 10\]"),
    ("push", r"'push' is not KEY=VALUE"),
    ("drop=lots", r"drop: 'lots' is not a number"),
    ("drop=0.1,drop=0.2", r"'drop' is given twice"),
])
def test_bad_perturb_values_are_refused_naming_the_key_and_range(spec, message):
    text = refusal(["run", str(EXAMPLES / "grid_stack.toml"), "--perturb", spec])
    assert re.search(message, text), text


def test_resolved_perturbations_list_every_key_and_latency_rounds_up_to_ticks():
    resolved = perturb.parse(" obs_noise = 2 , latency_ms=10 ")
    assert set(resolved) == set(perturb.KEYS) and resolved["obs_noise"] == 2.0 and resolved["cube_mass"] == 1.0
    assert perturb.describe(resolved) == "obs_noise=2,latency_ms=10"
    assert perturb.describe(perturb.resolve({})) == "none"
    assert [perturb.latency_ticks(ms, 240.0) for ms in (25, 10, 1, 0)] == [6, 3, 1, 0]


def test_an_unperturbed_run_keeps_the_plain_scheduler_path(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text(ARM_STACK.replace("{limit}", "1"))
    loaded = session.load(path)
    try:
        hooks, derived = perturb.prepare(loaded.built, perturb.resolve({"cube_mass": 1.0}))
        assert hooks is None and derived == {}
        assert type(Scheduler(loaded.built, perturbation=hooks).plan).__name__ == "TickPlan"
    finally:
        loaded.built.close()


# ---- each perturbation applies --------------------------------------------------------------------

def test_observation_noise_is_k_times_the_reach_training_noise(tmp_path):
    _, derived, received, _, _ = arm_run(tmp_path, "obs_noise=2", seconds=5.0)
    # dt is constant (one sensor period): its spread is the added noise alone
    dt = np.array([inputs["dt"][0] for _, inputs in received if "dt" in inputs])
    assert len(dt) > 150
    expected = 2 * 0.002  # Randomization.noise_dt: the IK node records no training noise of its own
    assert derived["noise"]["dt"] == pytest.approx(expected)
    assert np.std(dt) == pytest.approx(expected, rel=0.2)
    assert np.mean(dt) == pytest.approx(0.025, abs=0.001)
    # the arm holds still at home: the joint readings' spread is the noise (2 x 1 mrad)
    q = np.array([inputs["joint_positions"] for _, inputs in received[40:] if "joint_positions" in inputs])
    assert np.median(np.std(q, axis=0)) == pytest.approx(2 * 0.001, rel=0.3)
    _, _, quiet, _, _ = arm_run(tmp_path, "cube_mass=1", seconds=1.0)
    assert np.std([inputs["dt"][0] for _, inputs in quiet if "dt" in inputs]) == 0.0


def test_obs_noise_scales_perceptions_camera_noise_from_the_stack(tmp_path):
    _agents_published()
    loaded = session.load(EXAMPLES / "panda_ik_stack.toml")
    try:
        _, derived = perturb.prepare(loaded.built, perturb.parse("obs_noise=3"))
        assert loaded.built.nodes["perception"].params["noise_m"] == pytest.approx(3 * 0.002)
        assert derived["perception_noise_m"] == {"perception": pytest.approx(0.006)}
    finally:
        loaded.built.close()


def test_messages_drop_at_about_the_rate_and_the_draws_are_seeded(tmp_path):
    hooks, _, received, _, _ = arm_run(tmp_path, "drop=0.2", seconds=3.0)
    first = hooks.episode_record()
    assert first["messages"] > 800
    assert first["dropped"] / first["messages"] == pytest.approx(0.2, abs=0.03)
    again, _, _, _, _ = arm_run(tmp_path, "drop=0.2", seconds=3.0)
    other, _, _, _, _ = arm_run(tmp_path, "drop=0.2", seconds=3.0, seed=2)
    assert again.episode_record() == first
    assert other.episode_record()["dropped"] != first["dropped"]


def test_latency_delays_both_directions_by_the_rounded_up_ticks(tmp_path):
    _, derived, received, published, commanded = arm_run(tmp_path, "latency_ms=25", seconds=2.0)
    assert derived["latency_ticks"] == 6
    states = [(tick, out["world.joint_positions"]) for tick, out in published if "world.joint_positions" in out]
    # what the low level sees at tick t is the world's latest state published at or before t - 6
    checked = 0
    for tick, inputs in received:
        if "joint_positions" not in inputs:
            continue
        due = [value for when, value in states if when + 6 <= tick]
        np.testing.assert_array_equal(inputs["joint_positions"], due[-1])
        assert not any(np.array_equal(inputs["joint_positions"], value) for when, value in states
                       if tick - 6 < when <= tick and not np.array_equal(value, due[-1]))
        checked += 1
    assert checked > 60
    # and each command reaches the world 6 ticks after the low level sent it
    sent = [tick for tick, out in published if "joint_velocity_targets" in out]
    assert [tick for tick, _ in commanded][:20] == [tick + 6 for tick in sent][:20]
    assert received[0][1] == {} or "joint_positions" not in received[0][1]  # nothing has arrived at tick 0


def test_cube_mass_and_friction_multiply_the_bodies_dynamics(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text(ARM_STACK.replace("{limit}", "1"))
    loaded = session.load(path)
    world = loaded.built.world
    try:
        _, derived = perturb.prepare(loaded.built, perturb.parse("cube_mass=1.5,cube_friction=0.7"))
        world.reset(Episode(0, TRIAL, seed=0))
        for body in world.cubes:
            info = p.getDynamicsInfo(body, -1, physicsClientId=world.client)
            assert info[0] == pytest.approx(1.5 * scene.cube_mass(0.05))  # mass, kg
            assert info[1] == pytest.approx(0.7 * scene.CUBE_FRICTION)  # lateral friction
        assert derived == {"cube_mass_kg": pytest.approx(0.13125), "cube_friction": pytest.approx(0.455)}
    finally:
        loaded.built.close()


def test_a_push_of_a_pitch_moves_a_resting_cube_into_the_next_cell_and_perception_sees_it():
    ctx = dict(robot="panda", physics_hz=240.0, workspace=WorkspaceSpec(center=(0.5, 0.0), pitch=0.14))
    world = PyBulletWorld(NodeContext("world", **ctx))
    perception = Perception(NodeContext("perception", **ctx, params={"noise_m": 0.0}))
    episode = Episode(0, TRIAL, seed=3)
    try:
        before = world.reset(episode)
        perception.reset(episode)
        grid_before = perception.observe(before["cube_positions"], before["tcp_position"], 0.0)
        push = perturb.Push(world.workspace.pitch, np.random.default_rng(5))
        push.at_s = 0.0
        push(world)
        after = world._publish()
        moved = np.linalg.norm(after["cube_positions"] - before["cube_positions"], axis=1)
        cube = push.record["cube"]
        assert cube is not None and moved[cube] == pytest.approx(world.workspace.pitch, abs=1e-4)
        assert np.delete(moved, cube).max() < 1e-6  # only that cube
        grid_after = perception.observe(after["cube_positions"], after["tcp_position"], 0.0)
        assert grid_after[0].sum() == 3 and not np.array_equal(grid_after[0], grid_before[0])
        push(world)  # once per episode
        assert np.array_equal(world._publish()["cube_positions"], after["cube_positions"])
    finally:
        world.close()


def test_a_push_never_moves_a_held_cube():
    world = PyBulletWorld(NodeContext("world", robot="panda", physics_hz=240.0))
    try:
        world.reset(Episode(0, TRIAL, seed=3))
        before = world._publish()["cube_positions"]
        push = perturb.Push(0.04, np.random.default_rng(5))
        push.at_s = 0.0
        world.closed = True  # the gripper is closed: no push while it may hold a cube
        push(world)
        assert push.record["cube"] is None and np.array_equal(world._publish()["cube_positions"], before)
    finally:
        world.close()


# ---- runs reproduce from their reports; the suite --------------------------------------------------

def _agents_published() -> bool:
    with open_registry() as registry:
        for name in ("high_stacking", "low_reach_panda"):
            registry.publish(ROOT / "agents" / name)
    return True


def test_a_perturbed_physics_run_reproduces_from_its_report(tmp_path):
    _agents_published()
    first, again = tmp_path / "first.json", tmp_path / "again.json"
    trials = tmp_path / "one.toml"
    trials.write_text("[[trial]]\ncubes = [[0, 0], [1, 0], [2, 1]]\ngoal = [1, 1]\n")
    result = runner.invoke(app, ["run", str(EXAMPLES / "panda_stack.toml"), "--trials", str(trials),
                                 "--seed", "4", "--perturb", "obs_noise=2,drop=0.02,push=0.14", "--report", str(first)])
    assert "Traceback" not in result.output
    report = json.loads(first.read_text())
    assert report["seed"] == 4 and report["perturbations"]["seed"] == 4
    assert {k: report["perturbations"][k] for k in perturb.KEYS} == perturb.parse("obs_noise=2,drop=0.02,push=0.14")
    assert all(e["perturbation"]["dropped"] > 0 for e in report["episodes"])
    assert any(e["perturbation"]["push"]["cube"] is not None for e in report["episodes"])
    runner.invoke(app, ["run", str(EXAMPLES / "panda_stack.toml"), "--from-report", str(first), "--report", str(again)])
    rerun = json.loads(again.read_text())
    keep = ("trial", "success", "high_steps", "sim_time_s", "failure", "perturbation")
    assert [{k: e[k] for k in keep} for e in rerun["episodes"]] == [{k: e[k] for k in keep} for e in report["episodes"]]
    assert rerun["perturbations"] == report["perturbations"]


def test_from_report_refuses_other_stacks_damaged_reports_and_mixed_options(tmp_path):
    report = tmp_path / "r.json"
    report.write_text(json.dumps({"stack": "panda_stack", "episodes": [], "perturbations": {"seed": 0}}))
    grid_stack = str(EXAMPLES / "grid_stack.toml")
    assert "is a report of the stack 'panda_stack', and" in refusal(["run", grid_stack, "--from-report", str(report)])
    report.write_text("{not json")
    assert "run report is not valid JSON" in refusal(["run", grid_stack, "--from-report", str(report)])
    assert "leave out --perturb" in refusal(["run", grid_stack, "--from-report", str(report), "--perturb", "drop=0.1"])
    report.write_text(json.dumps({"stack": "grid_stack", "episodes": [{"trial": {"cubes": [[0, 0]]}}],
                                  "perturbations": {"seed": 0, "drop": 7}}))
    from agentpkg.runtime.report import read_report_run

    refused(lambda: read_report_run(report, EXAMPLES / "grid_stack.toml"), ConfigError,
            r"perturbations: --perturb drop=7: must be a number in \[0, 0\.5\]")
    with report.open("wb") as huge:  # sparse: no disk used, and it is never read
        huge.truncate(65 * 1024 * 1024)
    refused(lambda: read_report_run(report, EXAMPLES / "grid_stack.toml"), ConfigError,
            r"the run report is 68,157,440 bytes, over the size limit of 67108864 bytes", megabytes=8)


def test_the_suite_runs_the_same_trials_per_row_and_prints_json(tmp_path):
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "high_stacking")
    doc = tmp_path / "robustness.md"
    result = runner.invoke(app, ["perturb", str(EXAMPLES / "grid_stack.toml"), "--episodes", "3", "--json",
                                 "--rows", "none,obs_noise,latency_ms", "--write-doc", str(doc)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert set(data) == {"command", "seed", "shapes", "machine", "date", "stacks"}
    rows = data["stacks"][0]["rows"]
    assert [r["condition"] for r in rows] == ["none", "obs_noise", "latency_ms"]
    for row in rows:
        assert {"perturbations", "episodes", "successes", "success_rate", "mean_decisions", "mean_sim_time_s",
                "failures", "target", "met"} <= set(row)
        assert row["episodes"] == 3
    assert rows[0]["target"] == 0.99 and rows[1]["target"] is None
    assert rows[2]["derived"] == {"latency_ticks": 1}  # the grid world ticks at 1 Hz
    text = doc.read_text()
    assert "runtime perturb" in text and "| none | `none` |" in text and "## What each perturbation does" in text
    # the grid world has no cubes to push and no time limit: those rows are not offered for it
    assert "unknown condition push, nope; known: none, obs_noise, latency_ms, obs_noise+latency" in \
        refusal(["perturb", str(EXAMPLES / "grid_stack.toml"), "--rows", "push,nope"])
    assert "drop needs a world that ends its episodes on time" in \
        refusal(["run", str(EXAMPLES / "grid_stack.toml"), "--perturb", "drop=0.1"])


def test_the_suite_offers_the_physical_rows_only_to_a_world_that_says_it_applies_them():
    from agentpkg.runtime.cli.perturb import conditions
    from agentpkg.runtime.registry_nodes import WorldInfo, world_info

    physics = [name for name, _ in conditions(0.1, world_info("pybullet").perturbations)]
    assert physics == ["none", "obs_noise", "latency_ms", "drop", "cube_mass", "cube_friction", "push", "push_cell",
                       "obs_noise+latency"]
    assert [name for name, _ in conditions(0.1, world_info("grid").perturbations)] == \
        ["none", "obs_noise", "latency_ms", "obs_noise+latency"]
    pushes = WorldInfo(lambda context: None, perturbations=frozenset({"push"}))
    assert [name for name, _ in conditions(0.1, pushes.perturbations)] == \
        ["none", "obs_noise", "latency_ms", "push", "push_cell", "obs_noise+latency"]
    with pytest.raises(StackError) as caught:
        world_info("gird")
    assert "no world named 'gird'" in str(caught.value) and "grid" in str(caught.value)
