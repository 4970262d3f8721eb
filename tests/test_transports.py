"""Transports are registry entries (runtime/transport/base.py), clocks and worlds' safe stops are seams.

A third transport (tests/plugin_transport.py) is registered here as a pip-installed package would
register one: a distribution's metadata on sys.path with an `agentpkg.transports` entry point. It
then shows in `runtime run --help`, runs a stack through the real CLI, and is refused the options
its metadata does not list, with no line of the runtime naming it.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agentpkg.manifests.errors import ConfigError
from agentpkg.runtime import perturb, session
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.cli.run import run_loaded
from agentpkg.runtime.nodes.base import Episode, NodeContext
from agentpkg.runtime.registry_nodes import WORLD_GROUP, make_node
from agentpkg.runtime.robots.sim import p
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.transport import base as transports
from agentpkg.runtime.transport.clock import SimulatedClock, WallClock
from agentpkg.runtime.trials import random_trials

ROOT = Path(__file__).resolve().parent.parent
GRID = str(ROOT / "examples" / "grid_planner_stack.toml")
FIXED = ("success", "high_steps", "sim_time_s", "failure", "trial")

_register()
runner = CliRunner()


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """tests/plugin_transport.py registered under `agentpkg.transports`, as an installed package's would be."""
    info = tmp_path / "site" / "agentpkg_test_transport-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: agentpkg-test-transport\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[agentpkg.transports]\ncounted = tests.plugin_transport:TRANSPORT\n"
                                           "broken = tests.plugin_transport:NOT_A_TRANSPORT\n"
                                           "missing = tests.no_such_module:TRANSPORT\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))


def test_the_shipped_transports_are_registered_with_what_they_support():
    assert {"inprocess", "ros2", "zenoh"} <= set(transports.names())
    assert transports.get("inprocess").supports == {"gif", "perturbations", "record"}
    assert transports.get("zenoh").supports == {"external", "listen", "record"}
    assert transports.get("ros2").supports == {"external", "record"}
    assert transports.supporting("gif") == ["inprocess"]
    assert transports.supporting("listen") == ["zenoh"]


def test_an_unknown_transport_is_refused_naming_the_registered_ones():
    result = runner.invoke(app, ["run", GRID, "--transport", "inprocss"])
    text = str(result.exception)
    assert result.exit_code == 1 and "unknown transport 'inprocss' (did you mean 'inprocess'?)" in text
    assert "known: inprocess, ros2, zenoh" in text
    assert "entry-point group 'agentpkg.transports'" in result.exception.hint


def test_run_help_lists_the_registered_transports_with_a_plugin_one(plugin):
    result = runner.invoke(app, ["run", "--help"])
    assert result.exit_code == 0, result.output
    shown = " ".join(result.output.replace("│", " ").split())  # the help box's borders cut the lines
    assert "inprocess: every node in this process" in shown and "zenoh: every node its own process" in shown
    assert "counted: in this process, every tick counted" in shown


def test_a_registered_third_transport_runs_the_stack_and_reports_through_the_cli(plugin, tmp_path):
    report_file = tmp_path / "report.json"
    result = runner.invoke(app, ["run", GRID, "--episodes", "2", "--seed", "4", "--transport", "counted",
                                 "--report", str(report_file)])
    assert result.exit_code == 0, result.output
    counted = json.loads(report_file.read_text())
    inprocess = run_loaded(session.load(GRID), random_trials(2, seed=4), seed=4, show_progress=False)
    assert [{k: e[k] for k in FIXED} for e in counted["episodes"]] == \
           [{k: e[k] for k in FIXED} for e in inprocess["episodes"]]
    hz = session.load(GRID).stack.world.physics_hz
    assert counted["transport"] == {"kind": "counted", "episodes": 2,
                                    "ticks": round(sum(e["sim_time_s"] for e in counted["episodes"]) * hz)}
    assert "transport" not in inprocess


def test_options_a_transport_does_not_support_are_refused_from_its_metadata(plugin, tmp_path):
    result = runner.invoke(app, ["run", GRID, "--transport", "counted", "--gif", str(tmp_path / "a.gif")])
    assert str(result.exception) == ("--gif needs the world in this process (the frames are its poses); transport "
                                     "'counted' does not support it: run it with --transport inprocess")
    result = runner.invoke(app, ["run", GRID, "--listen", "tcp/127.0.0.1:7447"])
    assert str(result.exception) == ("--listen needs nodes in processes of their own (it is where they connect); "
                                     "transport 'inprocess' does not support it: run it with --transport zenoh")
    result = runner.invoke(app, ["run", GRID, "--external", "high"])
    assert "--external needs nodes in processes of their own" in str(result.exception)
    with pytest.raises(ConfigError) as caught:  # refused before any node process starts
        run_loaded(session.load(GRID), random_trials(1, seed=4), seed=0, show_progress=False, transport="zenoh",
                   perturbations=perturb.parse("drop=0.1"))
    assert str(caught.value) == ("--perturb needs every message to pass through this process; transport 'zenoh' "
                                 "does not support it: run it with --transport inprocess")
    assert not list(tmp_path.glob("*.gif"))


def test_a_broken_entry_point_is_refused_by_name_and_leaves_the_others_usable(plugin):
    with pytest.raises(ConfigError) as caught:
        transports.get("broken")
    assert str(caught.value).startswith("the entry point 'broken' in group 'agentpkg.transports' "
                                        "(tests.plugin_transport:NOT_A_TRANSPORT) is not a TransportInfo")
    with pytest.raises(ConfigError) as caught:
        transports.get("missing")
    assert str(caught.value).startswith("the transport 'missing' (tests.no_such_module:TRANSPORT) cannot be "
                                        "loaded: ModuleNotFoundError")
    assert "broken: unusable, the entry point 'broken'" in transports.help_text()
    assert transports.supporting("gif") == ["inprocess"]


def test_a_transport_claiming_an_unknown_feature_is_refused():
    with pytest.raises(ValueError, match=r"transport 'x' supports unknown features \['video'\]"):
        transports.TransportInfo(name="x", summary="", supports=frozenset({"video"}), open=lambda loaded, options: None)


def test_the_simulated_clock_never_waits_and_the_wall_clock_paces_ticks():
    simulated = SimulatedClock()
    simulated.begin(240.0)
    assert not simulated.paced and simulated.budget_us(10**9) is None
    wall = WallClock()
    wall.begin(1000.0)
    wall.wait(5)  # tick 5 starts 5 ms after the episode began, not before
    assert wall.paced and wall.budget_us(5) <= 1000.0  # at most one tick (1 ms) left before tick 6


def test_realtime_in_process_takes_at_least_the_simulated_time(tmp_path):
    fast = tmp_path / "grid40.toml"
    fast.write_text(Path(GRID).read_text().replace("physics_hz = 1.0", "physics_hz = 40.0"))
    report = run_loaded(session.load(fast), random_trials(1, seed=4), seed=0, realtime=True, show_progress=False)
    episode = report["episodes"][0]
    assert episode["success"] and episode["wall_time_s"] >= episode["sim_time_s"]


def _panda_world():
    context = NodeContext(name="world", params={"sensor_hz": 40.0}, physics_hz=240.0, robot="panda",
                          workspace=WorkspaceSpec())
    world = make_node(WORLD_GROUP, "pybullet", context, "world.kind")
    world.reset(Episode(index=0, trial=Trial(cubes=((0, 0), (1, 0), (2, 1)), goal=(1, 1)), seed=0))
    return world


def test_a_worlds_safe_stop_zeroes_its_joint_velocities_and_opens_nothing():
    world = _panda_world()
    try:
        dof = world.model.dof
        inputs = {"joint_velocity_targets": np.full(dof, 0.3, dtype=np.float32),
                  "gripper": np.array([1.0], dtype=np.float32)}  # closed
        world.step(0.0, inputs, frozenset(inputs))
        for tick in range(1, 120):
            world.step(tick / 240, inputs, frozenset())
        speeds = [abs(s[1]) for s in p.getJointStates(world.sim.body, world.sim.arm, physicsClientId=world.client)]
        assert max(speeds) > 0.1  # the arm is moving
        assert world.safe_stop(0.5, inputs) is True
        for tick in range(121, 361):  # the commands are not repeated: the stop is what the motors keep
            world.step(tick / 240, inputs, frozenset())
        speeds = [abs(s[1]) for s in p.getJointStates(world.sim.body, world.sim.arm, physicsClientId=world.client)]
        assert max(speeds) < 1e-3 and world.closed  # still, and the gripper still closed
    finally:
        world.close()


def test_a_world_without_joint_velocities_has_nothing_to_stop():
    world = session.load(GRID).built.world
    try:
        world.reset(Episode(index=0, trial=Trial(cubes=((0, 0), (1, 0), (2, 1)), goal=(1, 1)), seed=0))
        assert world.safe_stop(0.0, {}) is False
    finally:
        world.close()


def test_the_watchdog_reports_an_ended_process_a_lost_session_a_silent_node_and_a_late_reply():
    from agentpkg.runtime.transport.watchdog import HEARTBEAT_TIMEOUT_S, Watchdog

    found: list[tuple[str, str]] = []
    ended = [("low", "its process 42 ended (killed by signal 9)")]
    gone, beats = {"middle": "its Zenoh session closed (liveliness token withdrawn)"}, {"high": 100.0, "world": 100.9}
    dog = Watchdog(lambda name, reason: found.append((name, reason)), lambda: ended, gone, beats,
                   tail=lambda name: ": Traceback | boom" if name == "low" else "", step_timeout_s=5.0)
    dog.waiting = ("world", 96.0)
    dog.check(100.0 + HEARTBEAT_TIMEOUT_S + 0.5)
    assert found == [("low", "its process 42 ended (killed by signal 9): Traceback | boom"),
                     ("middle", "its Zenoh session closed (liveliness token withdrawn)"),
                     ("high", "no heartbeat for 1.5 s (hung, stopped or unreachable)"),
                     ("world", "did not answer within 5 s")]
    found.clear()
    ended.clear()
    gone.clear()
    dog.waiting = None
    dog.check(100.5)  # everything fresh: nothing to say
    assert found == []
