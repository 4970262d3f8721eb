"""Robot descriptions (robot.toml beside a URDF): the shipped ones against PyBullet, every problem of
a broken file at once, where robots are found, `runtime robot`, what `runtime check` refuses, and
hostile files refused cleanly. Real PyBullet (DIRECT), the real CLI, real registries."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import AgentpkgError, InterfaceMismatch, ManifestError, NotFound
from agentpkg.manifests.stack import load_stack
from agentpkg.runtime import session
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.robots.description_checks import pybullet_fk_error
from agentpkg.runtime.robots.lookup import get_robot, list_robots, robot_names
from agentpkg.runtime.robots.models import SHIPPED_DIR
from agentpkg.runtime.robots.sim import RobotSim
from tests.hostile import refused

_register()
runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
SHIPPED = sorted(p.name for p in SHIPPED_DIR.iterdir() if (p / "robot.toml").is_file())
UR5E = SHIPPED_DIR / "ur5e"


def ur5e_data(name: str = "myarm") -> dict:
    data = tomllib.loads((UR5E / "robot.toml").read_text())
    data["name"] = name
    return data


def write_robot(folder: Path, data: dict, urdf_text: str | None = None) -> Path:
    """A robot folder: robot.toml from `data` and a copy of the UR5e's URDF (or `urdf_text`)."""
    folder.mkdir(parents=True, exist_ok=True)
    urdf = folder / "ur5e_2f85.urdf"
    if urdf_text is None:
        shutil.copy(UR5E / "ur5e_2f85.urdf", urdf)
    else:
        urdf.write_text(urdf_text)
    (folder / "robot.toml").write_text(tomli_w.dumps(data))
    return folder / "robot.toml"


def ur5e_urdf() -> str:
    return (UR5E / "ur5e_2f85.urdf").read_text()


# ---- the shipped robots ------------------------------------------------------------------------
def test_the_shipped_robots_are_found_by_name():
    assert {"panda", "ur5e"} <= set(SHIPPED) and set(SHIPPED) <= set(robot_names())


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_robot_validates_and_its_fk_matches_pybullet(name):
    model = get_robot(name)
    assert model.name == name and model.source == (SHIPPED_DIR / name / "robot.toml").resolve()
    assert len(model.sha256) == 64 and len(model.urdf_sha256) == 64
    problems, worst, configs = pybullet_fk_error(model, samples=5)
    assert problems == [] and configs == 6
    sim = RobotSim(model, table=False)
    try:
        for q in np.random.default_rng(7).uniform(model.lower, model.upper, (50, model.dof)):
            sim.reset(q)
            pos, rot = sim.tcp_pose()
            fk_pos, fk_rot = model.fk(q)
            assert np.abs(pos - fk_pos).max() < 1e-6
            assert np.abs(rot - fk_rot).max() < 1e-6
    finally:
        sim.close()


def test_the_shipped_files_carry_the_published_numbers():
    panda, ur5e = get_robot("panda"), get_robot("ur5e")
    assert panda.upper[3] == -0.0698 and panda.velocity_limits[4] == 2.61 and panda.effort_limits[0] == 87.0
    assert panda.finger_force == 20.0 and panda.gripper_width_open == 0.08
    assert np.allclose(ur5e.velocity_limits, np.pi) and list(ur5e.effort_limits) == [150, 150, 150, 28, 28, 28]
    assert ur5e.upper[2] == pytest.approx(np.pi) and ur5e.finger_open == 0.0425


def test_a_tcp_offset_from_a_link_equals_the_same_tcp_as_a_link(tmp_path):
    data = ur5e_data()
    data["tcp"] = {"link": "tool0", "offset": [0.0, 0.0, 0.15]}
    model, shipped = get_robot(str(write_robot(tmp_path / "myarm", data))), get_robot("ur5e")
    q = np.random.default_rng(3).uniform(-np.pi, np.pi, (100, 6))
    assert np.abs(model.fk(q)[0] - shipped.fk(q)[0]).max() < 1e-9
    assert pybullet_fk_error(model, samples=10)[0] == []


def test_a_robot_without_a_gripper_is_valid_for_reach(tmp_path):
    data = ur5e_data("reacher")
    del data["gripper"]
    model = get_robot(str(write_robot(tmp_path / "reacher", data)))
    assert not model.has_gripper and model.dof == 6
    sim = RobotSim(model)
    try:
        sim.set_joint_velocity_targets(np.full(6, 0.1))
        sim.step(6)
        assert sim.observe()["joint_positions"].shape == (6,) and sim.gripper_width() == 0.0
    finally:
        sim.close()


# ---- every problem at once -----------------------------------------------------------------------
def test_a_broken_robot_file_lists_every_name_and_limit_problem_at_once(tmp_path):
    data = ur5e_data()
    data["arm"]["joints"][2] = "elbow_jiont"
    data["tcp"]["link"] = "tpc"
    data["gripper"]["joints"][0] = "robotiq_85_left_finger_jiont"
    data["gripper"]["open"] = 0.05
    data["base"] = {"rpy": [0.1, 0.0, 0.0]}
    urdf = ur5e_urdf().replace('lower="-6.283185307179586"', 'lower="abc"', 1)  # shoulder_pan_joint's
    error = refused(lambda: get_robot(str(write_robot(tmp_path / "myarm", data, urdf))), ManifestError)
    text = str(error)
    assert "the robot 'myarm' does not check out (6 problems)" in text
    assert "arm.joints[2]: no joint 'elbow_jiont' in ur5e_2f85.urdf (did you mean 'elbow_joint'?)" in text
    assert "tcp.link: no link 'tpc' in ur5e_2f85.urdf (did you mean 'tcp'?)" in text
    assert "gripper.joints[0]: no joint 'robotiq_85_left_finger_jiont'" in text
    assert "(did you mean 'robotiq_85_left_finger_joint'?)" in text
    assert "gripper.open: 0.05 is outside robotiq_85_right_finger_joint's limits [0, 0.0425]" in text
    assert "base.rpy: roll 0.1 and pitch 0 must be 0" in text
    assert ("arm.joints[0] (shoulder_pan_joint): the URDF's <limit lower=\"abc\"> is not a number: fix the URDF "
            "or set arm.lower") in text
    assert "runtime robot check" in text  # the hint says how to check again


def test_a_broken_robot_file_lists_every_kinematic_problem_at_once(tmp_path):
    data = ur5e_data()
    data["arm"]["ready"][2] = 4.0
    data["arm"]["upper"] = [6.283, 6.283, 3.5, 6.283, 6.283, 6.283]
    data["workspace"]["center"] = [1.3, 0.0]
    error = refused(lambda: get_robot(str(write_robot(tmp_path / "myarm", data))), ManifestError)
    text, problems = str(error), error.problems
    assert "arm.upper[2] (elbow_joint): 3.5 is outside the URDF's own limit 3.14159" in text
    assert "a robot file may narrow a joint's range, not widen it" in text
    assert "arm.ready: outside the joint limits: elbow_joint = 4 not in [-6.283, 3.5]" not in text  # 4 > 3.5:
    assert "arm.ready: outside the joint limits: elbow_joint = 4 not in [-3.14159, 3.5]" in text
    assert re.search(r"arm\.ready: the TCP's z axis is \(.*\) in base_link, [\d.]+ degrees from straight down", text)
    unreachable = [p for p in problems if p.startswith("workspace: cell")]
    assert unreachable and all("is out of reach: gripper-down IK misses it by" in p for p in unreachable)
    assert "workspace: cell (2, 1) level 0 at (1.400, 0.000, 0.025) m is out of reach" in text
    assert re.search(r"workspace: \d+ of 44 goals unreachable: move workspace.center \(towards the base for far cells", text)


def test_the_arm_joints_must_be_the_chain_to_the_tcp(tmp_path):
    data = ur5e_data()
    data["arm"]["joints"] = data["arm"]["joints"][:5]
    for key in ("ready", "effort"):
        data["arm"][key] = data["arm"][key][:5]
    error = refused(lambda: get_robot(str(write_robot(tmp_path / "myarm", data))), ManifestError)
    # what the file says first, then what the URDF has
    assert ("arm.joints: you listed [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, "
            "wrist_2_joint], but the URDF's movable joints from base_link to tcp are [shoulder_pan_joint, "
            "shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint]: list exactly the "
            "movable joints from the URDF's root to the TCP link, in that order") in str(error)


def test_schema_problems_are_listed_together_with_suggestions(tmp_path):
    data = ur5e_data()
    data["arm"]["redy"] = data["arm"].pop("ready")
    data["workspace"]["pitch"] = 0.01
    data["gripper"]["force"] = -1.0
    error = refused(lambda: get_robot(str(write_robot(tmp_path / "myarm", data))), ManifestError)
    text = str(error)
    assert "invalid robot file (3 problems)" in text
    assert "arm: unknown field 'redy' (did you mean 'ready'?)" in text
    assert "workspace: pitch 0.01 m leaves no gap between 0.05 m cubes" in text
    assert "gripper.force: Input should be greater than 0" in text


GEN3 = ROOT / "tests" / "robots" / "gen3"


def gen3_copy(folder: Path, name: str = "mygen3", continuous: tuple[str, ...] = ()) -> dict:
    """tests/robots/gen3 copied (its grid nearer the base), with the named joints made continuous (as Kinova's
    own URDF has them)."""
    folder.mkdir(parents=True, exist_ok=True)
    text = (GEN3 / "gen3_2f85.urdf").read_text()
    for joint in continuous:
        text = text.replace(f'<joint name="{joint}" type="revolute">', f'<joint name="{joint}" type="continuous">')
    (folder / "gen3_2f85.urdf").write_text(text)
    data = tomllib.loads((GEN3 / "robot.toml").read_text())
    data["name"] = name
    # at 0.5 m the far top corners of the reach training region are 38 mm beyond its gripper-down reach
    data["workspace"]["center"] = [0.42, 0.0]
    return data


def test_continuous_joints_keep_the_urdfs_velocity_and_effort(tmp_path):
    free = ("joint_1", "joint_3", "joint_5", "joint_7")
    data = gen3_copy(tmp_path / "mygen3", continuous=free)
    # position limits: a continuous joint has none, the robot file gives them; velocity and effort stay the URDF's
    data["arm"]["lower"] = [-6.28, -2.41, -6.28, -2.66, -6.28, -2.23, -6.28]
    data["arm"]["upper"] = [6.28, 2.41, 6.28, 2.66, 6.28, 2.23, 6.28]
    (tmp_path / "mygen3" / "robot.toml").write_text(tomli_w.dumps(data))
    model = get_robot(str(tmp_path / "mygen3" / "robot.toml"))
    assert model.velocity_limits.tolist() == [1.3963] * 4 + [1.2218] * 3
    assert model.effort_limits.tolist() == [39.0] * 4 + [9.0] * 3
    del data["arm"]["lower"], data["arm"]["upper"]
    (tmp_path / "mygen3" / "robot.toml").write_text(tomli_w.dumps(data))
    error = refused(lambda: get_robot(str(tmp_path / "mygen3" / "robot.toml")), ManifestError)
    assert len(error.problems) == 8 and "velocity" not in str(error) and "effort" not in str(error)
    assert ("arm.joints[0] (joint_1): 'joint_1' is a continuous joint, which has no lower position limit in the URDF: "
            "set arm.lower (one value per joint; for example -6.283 for a full turn each way)") in error.problems
    assert any(p.startswith("arm.joints[6] (joint_7): 'joint_7' is a continuous joint, which has no upper")
               for p in error.problems)


def test_unknown_keys_are_listed_with_every_other_problem(tmp_path):
    data = ur5e_data()
    data["arm"]["velocty"] = [3.0] * 6
    data["colour"] = "blue"
    data["tcp"]["link"] = "tpc"
    data["gripper"]["open"] = 0.05
    error = refused(lambda: get_robot(str(write_robot(tmp_path / "myarm", data))), ManifestError)
    text = str(error)
    assert "the robot 'myarm' does not check out (5 problems)" in text  # the open value is wrong for both fingers
    assert "arm: unknown field 'velocty' (did you mean 'velocity'?); allowed: effort, joints, lower, ready, upper, " \
           "velocity" in error.problems
    assert any(p.startswith("unknown field 'colour'; allowed: arm, base, description,") for p in error.problems)
    assert "tcp.link: no link 'tpc' in ur5e_2f85.urdf (did you mean 'tcp'?)" in text
    assert "gripper.open: 0.05 is outside robotiq_85_left_finger_joint's limits [0, 0.0425]" in text


def test_the_workspace_check_covers_the_corners_of_the_training_region(tmp_path):
    # the xArm6 with its grid at 0.5 m: every cell and level is reached, the reach agent's far top corners are not
    data = tomllib.loads((SHIPPED_DIR / "xarm6" / "robot.toml").read_text())
    data.update(name="myxarm", workspace={**data["workspace"], "center": [0.5, 0.0]})
    (tmp_path / "myxarm").mkdir()
    (tmp_path / "myxarm" / "robot.toml").write_text(tomli_w.dumps(data))
    error = refused(lambda: get_robot(str(tmp_path / "myxarm" / "robot.toml")), ManifestError)
    unreachable = [p for p in error.problems if "is out of reach" in p]
    assert unreachable and all(p.startswith("workspace: training region corner (far, ") for p in unreachable)
    assert any(p.startswith("workspace: training region corner (far, left, top) at (0.675, 0.175, 0.350) m is out of "
                            "reach: gripper-down IK misses it by") for p in unreachable)
    assert f"workspace: {len(unreachable)} of 44 goals unreachable" in str(error)
    assert "the training region's corners lie 5 cm beyond the outer cells and 10 cm above the lift height" in str(error)


def test_robot_list_says_which_folder_shadows_which(tmp_path):
    home = Path(os.environ["AGENTPKG_HOME"])
    write_robot(tmp_path / "option" / "myarm", ur5e_data())
    write_robot(home / "robots" / "myarm", ur5e_data())
    write_robot(home / "robots" / "panda", ur5e_data("panda"))
    result = runner.invoke(app, ["robot", "list", "--robots", str(tmp_path / "option")])
    assert result.exit_code == 0, result.output
    lines = {line.split()[0] + " " + line.split()[1]: line for line in result.output.splitlines()}
    assert re.search(r"ignored: .*option/myarm/robot\.toml \(a user folder searched first\) has this name  "
                     r".*agentpkg_home/robots/myarm/robot\.toml", lines["myarm shadowed"])
    assert "ignored: the shipped robot 'panda' has this name" in lines["panda shadowed"]
    assert re.search(r"myarm +user +6 joints, gripper  .*option/myarm/robot\.toml", result.output)


# ---- where robots are found ----------------------------------------------------------------------
def test_lookup_order_is_shipped_then_user_folders_then_paths(tmp_path, monkeypatch):
    home = Path(os.environ["AGENTPKG_HOME"])
    write_robot(home / "robots" / "myarm", {**ur5e_data(), "description": "from home"})
    assert get_robot("myarm").description == "from home"
    # AGENTPKG_ROBOTS comes before $AGENTPKG_HOME/robots, and --robots (robots_dir) replaces it
    write_robot(tmp_path / "setting" / "myarm", {**ur5e_data(), "description": "from the setting"})
    write_robot(tmp_path / "option" / "myarm", {**ur5e_data(), "description": "from the option"})
    monkeypatch.setenv("AGENTPKG_ROBOTS", str(tmp_path / "setting"))
    assert get_robot("myarm").description == "from the setting"
    assert get_robot("myarm", tmp_path / "option").description == "from the option"
    # a user robot cannot shadow a shipped one: the name means the shipped arm, and list says so
    write_robot(home / "robots" / "panda", ur5e_data("panda"))
    assert get_robot("panda").source == (SHIPPED_DIR / "panda" / "robot.toml").resolve()
    assert ("panda", home / "robots" / "panda" / "robot.toml", "shadowed", SHIPPED_DIR / "panda" / "robot.toml") \
        in list_robots()
    # by path: the file or its folder (a path has a / or ends in .toml)
    path = write_robot(tmp_path / "elsewhere" / "other", ur5e_data("other"))
    assert get_robot(str(path)).name == "other" and get_robot(str(path.parent)) is get_robot(str(path))


def test_a_robot_found_by_name_must_carry_that_name(tmp_path):
    write_robot(Path(os.environ["AGENTPKG_HOME"]) / "robots" / "arm2", ur5e_data("arm3"))
    error = refused(lambda: get_robot("arm2"), ManifestError)
    assert "name: 'arm3', but the file was found as 'arm2': a robot's folder and its name must agree" in str(error)


def test_a_file_cannot_borrow_a_shipped_name(tmp_path):
    path = write_robot(tmp_path / "fake", ur5e_data("panda"))
    error = refused(lambda: get_robot(str(path)), ManifestError)
    assert "name 'panda' is a shipped robot's name, and this is not that robot's file" in str(error)


def test_an_unknown_robot_suggests_and_names_the_folders():
    error = refused(lambda: get_robot("ur5"), NotFound)
    assert "Unknown robot 'ur5' (did you mean 'ur5e'?)" in str(error)
    assert "Known robots: panda, ur5e" in str(error) and str(Path(os.environ["AGENTPKG_HOME"]) / "robots") in str(error)
    assert "No robot file at nowhere/robot.toml" in str(refused(lambda: get_robot("nowhere/robot.toml"), NotFound))
    for name in ("..", ".", ""):
        assert "is neither a robot name nor a robot file" in str(refused(lambda: get_robot(name), NotFound))


# ---- runtime robot -------------------------------------------------------------------------------
def test_robot_check_prints_what_the_file_describes():
    result = runner.invoke(app, ["robot", "check", "ur5e"])
    assert result.exit_code == 0, result.output
    out = result.output
    assert "ok ur5e: " in out and "(shipped), sha256 " in out
    assert "arm        6 joints: shoulder_pan_joint, shoulder_lift_joint, elbow_joint" in out
    assert "tcp        tcp; at ready [0.4919, 0.1333, 0.3379] m, tool axis [0, 0, -1] (down)" in out
    assert "all 44 goals (9 cells x 3 levels + lift height, and the training region's 8 corners) reachable " \
           "gripper-down" in out
    assert re.search(r"pybullet   loads; TCP equals the URDF FK on 21 configurations \(max difference .* m\)", out)


def runtime_cli(*args: str) -> subprocess.CompletedProcess:
    """The real console script's error handling (one paragraph on stderr, exit 1), as a subprocess."""
    return subprocess.run([sys.executable, "-c", "from agentpkg.runtime.cli.app import main; main()", *args],
                          capture_output=True, text=True, timeout=120)


def test_robot_check_lists_every_problem_and_exits_1(tmp_path):
    data = ur5e_data()
    data["arm"]["joints"][0] = "shoulder_pan"
    data["tcp"]["link"] = "tcp0"
    proc = runtime_cli("robot", "check", str(write_robot(tmp_path / "myarm", data)))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "does not check out (2 problems)" in proc.stderr
    assert "(did you mean 'shoulder_pan_joint'?)" in proc.stderr and "(did you mean 'tcp'?)" in proc.stderr


def test_robot_list_and_check_json_with_a_user_folder(tmp_path):
    write_robot(tmp_path / "robots" / "myarm", ur5e_data())
    bad = ur5e_data("broken")
    bad["arm"]["ready"][0] = 9.0
    write_robot(tmp_path / "robots" / "broken", bad)
    result = runner.invoke(app, ["robot", "list", "--robots", str(tmp_path / "robots")])
    assert result.exit_code == 0, result.output
    assert re.search(r"myarm +user +6 joints, gripper", result.output)
    assert re.search(r"broken +user +invalid: `runtime robot check .*broken/robot.toml` says why", result.output)
    result = runner.invoke(app, ["robot", "check", "myarm", "--robots", str(tmp_path / "robots"), "--json"])
    assert result.exit_code == 0, result.output
    assert '"name": "myarm"' in result.output and '"pybullet_configurations": 21' in result.output


# ---- runtime check ---------------------------------------------------------------------------------
def write_stack(tmp_path: Path, example: str, **world) -> Path:
    data = tomllib.loads((EXAMPLES / example).read_text())
    data["world"].update(world)
    path = tmp_path / example
    path.write_text(tomli_w.dumps(data))
    return path


def test_check_refuses_a_6_joint_agent_on_a_7_joint_arm(tmp_path):
    with open_registry() as registry:
        for name in ("high_stacking", "low_reach_ur5e"):
            registry.publish(ROOT / "agents" / name)
    with pytest.raises(InterfaceMismatch) as caught:
        session.check(session.load(write_stack(tmp_path, "ur5e_stack.toml", robot="panda")))
    text = str(caught.value)
    assert re.search(r"low \(low_reach_ur5e [\d.]+\) is bound to ur5e \(6 joints: shoulder_pan_joint, .*wrist_3_joint\), "
                     r"but the world's robot is panda \(7 joints: panda_joint1, .*panda_joint7\): use a low-level "
                     r"agent built for panda", text)


def test_check_refuses_a_robot_without_a_gripper_in_a_stacking_stack(tmp_path, monkeypatch):
    data = ur5e_data("reacher")
    del data["gripper"]
    write_robot(tmp_path / "reacher", data)
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "high_stacking")
    monkeypatch.chdir(tmp_path)  # a robot path in a stack is relative to the current folder
    with pytest.raises(AgentpkgError) as caught:
        session.check(session.load(write_stack(tmp_path, "ur5e_ik_stack.toml", robot="reacher/robot.toml")))
    text = str(caught.value)
    assert "the robot 'reacher' has no gripper" in text and "Add a [gripper] table to the robot file" in text
    assert "has no [gripper] table), and the PyBullet world is the stacking scene: its grasp needs one" in text
    proc = runtime_cli("check", "ur5e_ik_stack.toml")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr and "has no gripper" in proc.stderr


def test_check_refuses_an_agent_whose_robot_of_that_name_now_has_other_joints(tmp_path):
    from tests.factory import manifest_dict, write_agent

    write_robot(Path(os.environ["AGENTPKG_HOME"]) / "robots" / "toy", ur5e_data("toy"))  # 6 joints; the agent has 2
    with open_registry() as registry:
        registry.publish(write_agent(tmp_path / "reach_test", manifest_dict()))
    data = tomllib.loads((EXAMPLES / "ur5e_ik_stack.toml").read_text())
    data["world"]["robot"] = "toy"
    data["nodes"] = {"low": {"agent": "reach_test@^1", "rate_hz": 40.0}}
    data["wires"] = [{"from": "world.joint_positions", "to": "low.joint_positions"},
                     {"from": "low.joint_velocity_targets", "to": "world.joint_velocity_targets"}]
    path = tmp_path / "toy.toml"
    path.write_text(tomli_w.dumps(data))
    with pytest.raises(InterfaceMismatch) as caught:
        session.check(session.load(path))
    assert re.search(r"low \(reach_test 1\.0\.0\) is bound to toy with 2 joints \(j1, j2\), but the robot file "
                     r".*toy/robot\.toml describes 6 \(shoulder_pan_joint, .*\): retrain the agent", str(caught.value))


def test_a_stack_may_name_its_robot_by_file(tmp_path, monkeypatch):
    write_robot(tmp_path / "myarm", ur5e_data())
    with open_registry() as registry:
        registry.publish(ROOT / "agents" / "high_stacking")
    monkeypatch.chdir(tmp_path)
    loaded = session.load(write_stack(tmp_path, "ur5e_ik_stack.toml", robot="myarm/robot.toml"))
    try:
        session.check(loaded)
        assert loaded.built.world.model.name == "myarm"
    finally:
        loaded.built.close()
    assert load_stack(EXAMPLES / "ur5e_ik_stack.toml")[0].world.robot == "ur5e"


# ---- hostile files ---------------------------------------------------------------------------------
def hostile_case(tmp_path: Path, case: str) -> Path:
    data, urdf = ur5e_data(), ur5e_urdf()
    folder = tmp_path / "arm"
    if case == "nan":
        path = write_robot(folder, data)
        path.write_text(re.sub(r"ready = \[\s*0\.0", "ready = [nan", path.read_text(), count=1))
        return path
    if case == "deep":
        path = write_robot(folder, data)
        path.write_text(path.read_text() + "\n[junk]\nx = " + "[" * 5000 + "]" * 5000 + "\n")
        return path
    if case == "huge":
        data["arm"]["velocity"] = [1e300] * 6
    elif case == "huge_int":
        data["workspace"]["levels"] = 2**62
    elif case == "traversal":
        data["urdf"] = "../ur5e/ur5e_2f85.urdf"
    elif case == "missing":
        data["urdf"] = "nothing_here.urdf"
    elif case == "absolute":
        data["urdf"] = "/etc/passwd"
    elif case == "pybullet_traversal":
        data["urdf"] = "pybullet_data:../../../../etc/passwd"
    elif case == "entities":
        urdf = ('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;">]>'
                '<robot name="r">&b;</robot>')
    elif case == "mesh":
        urdf = urdf.replace('<link name="base_link">', '<link name="base_link"><visual><geometry>'
                            '<mesh filename="../../../../etc/shadow"/></geometry></visual>', 1)
    elif case == "origin_nan":
        urdf = urdf.replace('xyz="0 0 0.1625"', 'xyz="nan 0 0.1625"', 1)
    elif case == "control":
        data["description"] = "an arm\x1b[2J"
    path = write_robot(folder, data, urdf)
    if case == "symlink":
        (folder / "ur5e_2f85.urdf").unlink()
        (folder / "ur5e_2f85.urdf").symlink_to(UR5E / "ur5e_2f85.urdf")
    if case == "big_urdf":
        (folder / "ur5e_2f85.urdf").write_text(urdf + " " * (8 * 1024 * 1024))
    return path


HOSTILE = {
    "nan": r"arm\.ready\[0\]: nan is not a finite number",
    "deep": r"nests arrays or tables more than 32 deep",
    "huge": r"arm\.velocity\[0\]: Input should be less than or equal to 100",
    "huge_int": r"workspace\.levels: Input should be less than or equal to 10",
    "traversal": r"'\.\./ur5e/ur5e_2f85\.urdf' is not a valid urdf path",
    "missing": r"urdf: no file at .*nothing_here\.urdf: put the URDF there or fix the path",
    "absolute": r"'/etc/passwd' is not a valid urdf path",
    "pybullet_traversal": r"'\.\./\.\./\.\./\.\./etc/passwd' is not a valid urdf path",
    "symlink": r"urdf: .*ur5e_2f85\.urdf leads outside the robot's folder",
    "big_urdf": r"urdf: ur5e_2f85\.urdf is over 8 MiB; refused",
    "entities": r"declares a DOCTYPE or ENTITY; URDFs need neither",
    "mesh": r"'\.\./\.\./\.\./\.\./etc/shadow' is not a valid mesh file",
    "origin_nan": r"urdf: a joint <origin> or <axis> between the root and tcp is not finite",
    "control": r"description: text holds a control or invisible character",
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_robot_files_are_clean_refusals(tmp_path, case):
    path = hostile_case(tmp_path, case)
    refused(lambda: get_robot(str(path)), ManifestError, HOSTILE[case], seconds=30)


def test_a_hostile_file_never_shows_a_traceback_in_the_cli(tmp_path):
    proc = runtime_cli("robot", "check", str(hostile_case(tmp_path, "entities")))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr and "DOCTYPE" in proc.stderr
