"""`runtime robot ready NAME_OR_FILE`: a ready pose found by gripper-down IK from random restarts
(runtime/robots/ready_pose.py), on the shipped arms and on the hand-written Kinova Gen3-like 7-DoF arm
in tests/robots/gen3 (from Kinova's published DH parameters), checked with our FK; the printed line
pasted into a robot file passes `runtime robot check`. The real CLI through typer's CliRunner."""
from __future__ import annotations

import json
import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from typer.testing import CliRunner

from agentpkg.manifests.errors import AgentpkgError, ManifestError
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.robots.description import load_robot_file
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.robots.models import SHIPPED_DIR
from agentpkg.runtime.robots.ready_pose import CLEARANCE

_register()
runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
GEN3 = ROOT / "tests" / "robots" / "gen3"
SHIPPED = sorted(p.name for p in SHIPPED_DIR.iterdir() if (p / "robot.toml").is_file())


def said(*args: str) -> tuple[int, str]:
    """Exit status and everything a CLI call said: its output, or the error `run_app` prints."""
    result = runner.invoke(app, list(args))
    if result.exception is not None and not isinstance(result.exception, AgentpkgError):
        raise result.exception
    error = result.exception
    return (1 if error is not None else result.exit_code), " ".join((result.output + str(error or "")).split())


def ready_json(robot: str) -> dict:
    status, text = said("robot", "ready", robot, "--json")
    assert status == 0, text
    return json.loads(text)


def assert_a_good_ready_pose(model, found: dict) -> None:
    q = np.array(found["ready"])
    ws = model.workspace
    target = np.array([ws.center[0], ws.center[1], ws.z_max + CLEARANCE])
    assert found["target"] == pytest.approx(target.tolist())
    pos, rot = model.fk(q)  # our FK, not the tool's own numbers
    assert np.linalg.norm(pos - target) < 1e-3  # TCP within 1 mm
    assert math.degrees(math.acos(min(1.0, -rot[2, 2]))) < 0.5  # pointing down within half a degree
    assert (q > model.lower).all() and (q < model.upper).all()
    margins = np.minimum(q - model.lower, model.upper - q)
    assert found["margins"] == pytest.approx(margins.tolist(), abs=1e-9)
    assert found["margin_fraction"] > 0.3 and found["reached"] >= 1


@pytest.mark.parametrize("robot", SHIPPED)
def test_ready_finds_a_gripper_down_pose_over_the_workspace_for_each_shipped_arm(robot):
    assert_a_good_ready_pose(get_robot(robot), ready_json(robot))


def test_ready_finds_one_for_a_hand_written_7_dof_arm_and_prints_the_line_to_paste(tmp_path):
    model = load_robot_file(GEN3 / "robot.toml", check_workspace=False)
    found = ready_json(str(GEN3))
    assert_a_good_ready_pose(model, found)
    status, text = said("robot", "ready", str(GEN3))
    assert status == 0, text
    line = text.split("  ")[0].split(" # ")[0]
    assert tomllib.loads(line)["ready"] == found["ready"]  # the printed line is TOML, the same values
    assert f"# paste into [arm] of {GEN3 / 'robot.toml'}; then `runtime robot check {GEN3}`" in text
    assert "target TCP at [0.4, 0, 0.3] m in base_link: over the workspace centre, 5 cm above the lift height" in text
    assert "degrees from straight down" in text and "of its half-range" in text
    assert "IK starts reached the target; this one is furthest from the limits" in text


def test_a_robot_file_without_a_ready_pose_gets_one_to_paste_and_then_checks_out(tmp_path):
    folder = tmp_path / "mygen3"
    folder.mkdir()
    shutil.copy(GEN3 / "gen3_2f85.urdf", folder)
    data = tomllib.loads((GEN3 / "robot.toml").read_text())
    data["name"] = "mygen3"
    del data["arm"]["ready"]
    (folder / "robot.toml").write_text(tomli_w.dumps(data))
    status, text = said("robot", "check", str(folder))
    assert status == 1
    assert (f"arm.ready: required field is missing: `runtime robot ready {folder / 'robot.toml'}` finds a pose with "
            "the tool pointing down over the workspace, to paste into [arm]") in text
    found = ready_json(str(folder))
    data["arm"]["ready"] = found["ready"]
    (folder / "robot.toml").write_text(tomli_w.dumps(data))
    status, text = said("robot", "check", str(folder))
    assert status == 0, text
    assert "all 44 goals" in text and "(down)" in text


def test_a_bad_ready_pose_is_replaced_and_the_height_can_be_given(tmp_path):
    folder = tmp_path / "myarm"
    folder.mkdir()
    shutil.copy(SHIPPED_DIR / "ur5e" / "ur5e_2f85.urdf", folder)
    data = tomllib.loads((SHIPPED_DIR / "ur5e" / "robot.toml").read_text())
    data["name"] = "myarm"
    data["arm"]["ready"] = [0.0] * 6  # the arm stretched out sideways: the tool does not point down
    (folder / "robot.toml").write_text(tomli_w.dumps(data))
    with pytest.raises(ManifestError, match="degrees from straight down"):
        load_robot_file(folder / "robot.toml")
    status, text = said("robot", "ready", str(folder), "--height", "0.4", "--json")
    assert status == 0, text
    found = json.loads(text)
    assert found["target"] == [0.5, 0.0, 0.4]
    model = load_robot_file(folder / "robot.toml", check_workspace=False, check_ready=False)
    pos, rot = model.fk(np.array(found["ready"]))
    assert np.linalg.norm(pos - [0.5, 0.0, 0.4]) < 1e-3 and -rot[2, 2] > math.cos(math.radians(0.5))


def test_a_target_out_of_reach_is_one_clear_paragraph(tmp_path):
    folder = tmp_path / "far"
    folder.mkdir()
    shutil.copy(SHIPPED_DIR / "ur5e" / "ur5e_2f85.urdf", folder)
    data = tomllib.loads((SHIPPED_DIR / "ur5e" / "robot.toml").read_text())
    data.update(name="far", workspace={**data["workspace"], "center": [2.0, 0.0]})
    (folder / "robot.toml").write_text(tomli_w.dumps(data))
    status, text = said("robot", "ready", str(folder), "--restarts", "8")
    assert status == 1 and "Traceback" not in text
    assert (f"{folder / 'robot.toml'}: no ready pose found for 'far': gripper-down IK from 9 starts reaches "
            "(2.000, 0.000, 0.300) m (over the workspace centre) at best") in text
    assert "Move workspace.center within the arm's reach, or give another --height" in text
