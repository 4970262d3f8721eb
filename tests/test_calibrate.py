"""`runtime calibrate`: the camera's pose in base_link from a marker board on the table.

Real PyBullet (DIRECT, the tiny renderer), real OpenCV. The board is rendered in a CameraRig's
client with the camera where its file says or moved off it, the estimate compared with the pose
it was rendered from; the command writes a camera file that the camera_aruco node takes; bad
input is refused with its message; and one camera stack episode under a miscalibrated camera
fails where the same episode with the calibrated file succeeds.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import AgentpkgError
from agentpkg.runtime import perturb, session
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.cli.run import run_loaded
from agentpkg.runtime.nodes.base import NodeContext
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.tasks.stacking.camera_aruco import CameraAruco
from agentpkg.runtime.trials import episodes, trials_from_file
from agentpkg.runtime.vision import calibrate as cal
from agentpkg.runtime.vision.camera_file import load_camera
from agentpkg.runtime.vision.render import CameraRig

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()
_register()


@pytest.fixture(scope="module")
def rig():
    made = CameraRig(get_robot("panda"), 0.05, load_camera("realsense_d435"))
    yield made
    made.close()


def board_view(rig, camera):
    rig.aim(camera)
    rig.seed(0)
    return cal.render_board(rig, get_robot("panda"))


def test_the_board_is_drawn_where_the_camera_projects_its_corners(rig):
    camera = load_camera("realsense_d435")
    rgb, _ = board_view(rig, camera)
    corners, ids = cal.board_tags(rgb)
    assert sorted(ids.ravel()) == list(range(20, 32))  # every marker, none of the cubes' ids
    points = np.array(cal.grid_board().getObjPoints())
    for marker, seen in zip(ids.ravel(), corners):
        drawn = camera.project(cal.Board().to_base(points[marker - cal.FIRST_ID]))
        assert np.abs(seen.reshape(4, 2) - drawn).max() < 2.0  # pixels: the texture's corners where K puts them


def test_the_estimate_is_within_millimetres_and_a_tenth_of_a_degree_of_the_rendered_pose(rig):
    file = load_camera("realsense_d435")
    draw = perturb.CameraDraw(perturb.parse("camera_offset_mm=40,camera_tilt_deg=3"), file)
    for truth in (file, draw.mounted(1), draw.mounted(2)):
        rgb, depth = board_view(rig, truth)
        found = cal.estimate(file, rgb, depth)
        mm, deg = found.error(truth)
        assert mm < 2.5 and deg < 0.15 and len(found.markers) == 12 and found.reprojection_px < 1.0
        # without depth (a photo) the planar PnP: its tilt coarser along the oblique view
        mm, deg = cal.estimate(file, rgb).error(truth)
        assert mm < 5.0 and deg < 0.4
    assert cal.pose_difference(file.R, file.position, truth.R, truth.position)[0] == pytest.approx(40.0, abs=1e-3)


def test_runtime_calibrate_writes_a_camera_file_the_camera_node_takes(tmp_path):
    out = tmp_path / "calibrated" / "d435.toml"
    result = runner.invoke(app, ["calibrate", "realsense_d435", "--robot", "panda", "--out", str(out)])
    assert result.exit_code == 0, result.output
    said = " ".join(result.output.split())
    assert "board: 12 of 12 markers seen at 0.5, 0 (depth plane and corner rays" in said
    assert "error against the pose in" in said and f"written: {out}" in said
    calibrated, file = load_camera(str(out)), load_camera("realsense_d435")
    mm, deg = cal.pose_difference(calibrated.R, calibrated.position, file.R, file.position)
    assert mm < 2.5 and deg < 0.15 and out.read_text().startswith("# Calibrated by `runtime calibrate`")
    assert np.array_equal(calibrated.K, file.K) and calibrated.spec.depth == file.spec.depth
    node = CameraAruco(NodeContext(name="camera", params={"camera": "realsense_d435", "calibration": str(out)}))
    # the node takes the calibrated position and the point it looks at (the roll about its axis from its own file)
    assert np.allclose(node.camera.position, calibrated.position) and np.allclose(node.camera.R[:, 2], calibrated.R[:, 2])


def test_runtime_calibrate_takes_a_photo_and_says_how_far_the_camera_is_from_its_file(rig, tmp_path):
    import cv2

    file = load_camera("realsense_d435")
    moved = file.moved(file.position + [0.0, 0.03, 0.0], np.add(file.spec.pose.look_at, [0.0, 0.03, 0.0]))
    rgb, _ = board_view(rig, moved)
    photo = tmp_path / "photo.png"
    cv2.imwrite(str(photo), rgb[:, :, ::-1])
    result = runner.invoke(app, ["calibrate", "realsense_d435", "--robot", "panda", "--image", str(photo), "--json"])
    assert result.exit_code == 0, result.output
    facts = json.loads(result.output)
    assert facts["method"] == "planar PnP" and facts["from"] == "photo" and facts["written"] is None
    assert abs(facts["difference_mm"] - 30.0) < 10.0 and np.linalg.norm(np.subtract(facts["position"],
                                                                                     moved.position)) < 0.01


def refusal(args: list[str]) -> str:
    result = runner.invoke(app, ["calibrate", "realsense_d435", "--robot", "panda", *args])
    assert result.exit_code == 1 and isinstance(result.exception, AgentpkgError), (result.output, result.exception)
    return " ".join(str(result.exception).split()) + " " + " ".join(str(result.exception.hint or "").split())


def test_a_board_off_the_table_out_of_view_or_a_bad_photo_is_refused_saying_why(tmp_path):
    import cv2

    assert "--board-at 2,0: off the table (x -0.3 to 0.9, y -0.5 to 0.5 m in base_link)" in \
        refusal(["--board-at", "2,0"])
    assert "--board-at 'half,way': not two numbers X,Y" in refusal(["--board-at", "half,way"])
    said = refusal(["--board-at", "0.88,0.45"])
    assert "calibration board not found: 0 of its 12 markers (ids 20-31) seen, 4 needed" in said
    assert "centre at 0.88, 0.45 (base_link) in the camera's view" in said
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320, 3), np.uint8))
    assert "320 x 240 pixels, but the camera 'realsense_d435' takes 640 x 480" in refusal(["--image", str(small)])
    text = tmp_path / "notes.png"
    text.write_text("not a picture")
    assert "not an image OpenCV can read" in refusal(["--image", str(text)])
    assert "no such file" in refusal(["--image", str(tmp_path / "missing.png")])


def test_calibrating_fixes_the_episode_a_miscalibrated_camera_fails(tmp_path):
    with open_registry() as registry:
        for name in ("high_stacking", "low_reach_panda"):
            registry.publish(ROOT / "agents" / name)
    text = (ROOT / "examples" / "panda_camera_stack.toml").read_text()
    assert "time_limit_s = 120.0" in text
    text = text.replace("time_limit_s = 120.0", "time_limit_s = 45.0")  # a lost episode ends sooner
    trials = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
    bumped = perturb.parse("camera_offset_mm=30,camera_tilt_deg=3")

    def episode(stack_text: str) -> dict:
        path = tmp_path / "stack.toml"
        path.write_text(stack_text)
        loaded = session.load(path)
        session.check(loaded)
        return run_loaded(loaded, trials, 0, show_progress=False, perturbations=bumped)["episodes"][0]

    lost = episode(text)
    assert not lost["success"]
    # calibrate the camera where this episode mounts it, and tell the camera node
    file = load_camera("realsense_d435")
    truth = perturb.CameraDraw(bumped, file).mounted(episodes(trials, 0)[0].seed)
    assert np.allclose(truth.position, lost["perturbation"]["camera"]["position"], atol=1e-6)
    model = get_robot("panda")
    rig = CameraRig(model, 0.05, truth)
    try:
        found = cal.estimate(file, *cal.render_board(rig, model))
    finally:
        rig.close()
    assert found.error(truth)[0] < 2.5
    calibration = tmp_path / "calibrated.toml"
    calibration.write_text(cal.camera_file_text(cal.calibrated(file, found), "calibrated"))
    node = '[nodes.camera.params]\ncamera = "realsense_d435"'
    won = episode(text.replace(node, f'{node}\ncalibration = "{calibration}"'))
    assert won["success"], won["failure"]
