"""The camera path: camera files, tagged cubes rendered by PyBullet, the ArUco detector, the camera_aruco node, the stacks.

Real PyBullet (DIRECT, the tiny renderer), real OpenCV. Scenes are rendered with known cube poses
and the detector's centres compared with them; the node is fed rendered frames with cubes hidden
behind an occluder; the camera stacks run in physics; hostile camera files and mis-wired images are
refused before anything runs.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import AgentpkgError, ConfigError
from agentpkg.runtime import session
from agentpkg.runtime.nodes.base import Episode, NodeContext
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.robots.sim import p
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.tasks.stacking.camera_aruco import CameraAruco
from agentpkg.runtime.trials import episodes, trials_from_file
from agentpkg.runtime.vision import markers
from agentpkg.runtime.vision.camera_file import SHIPPED, load_camera
from agentpkg.runtime.vision.detect import CubeDetector
from agentpkg.runtime.vision.render import CameraRig

ROOT = Path(__file__).resolve().parent.parent
SIZE = 0.05
CELLS = [(0.36, -0.14), (0.5, 0.0), (0.64, 0.14), (0.36, 0.14), (0.64, -0.14), (0.5, 0.14)]


@pytest.fixture(scope="module")
def rig():
    camera = load_camera("realsense_d435")
    made = CameraRig(get_robot("panda"), SIZE, camera)
    made.home = [0.0] * p.getNumJoints(made.body, physicsClientId=made.client)
    made.home[:7] = [0.0, -1.2, 0.0, -2.8, 0.0, 1.6, 0.8]  # the arm folded back, out of the workspace
    yield made
    made.close()


def scene(rng, stacked: bool):
    """Three cube poses (world = base_link for the Panda): on the table, or the last on top of the first."""
    cells = rng.choice(len(CELLS), 3, replace=False)
    poses = []
    for i, cell in enumerate(cells):
        x, y = CELLS[cell]
        z = SIZE / 2
        if stacked and i == 2:
            (x, y, _), z = poses[0][0], 1.5 * SIZE
        dx, dy = rng.uniform(-0.01, 0.01, 2)
        poses.append(((x + dx, y + dy, z), p.getQuaternionFromEuler((0.0, 0.0, rng.uniform(-0.6, 0.6)))))
    return poses


def test_the_renderer_draws_what_k_projects(rig):
    """A tag's centre as the detector finds it is where the camera's K projects the tag's true centre."""
    poses = [((0.5, 0.0, SIZE / 2), (0, 0, 0, 1)), ((0.36, -0.14, SIZE / 2), (0, 0, 0, 1)),
             ((0.64, 0.14, SIZE / 2), (0, 0, 0, 1))]
    rgb, depth = rig.render((rig.home, poses))
    detector = CubeDetector(rig.camera, SIZE)
    tops = {markers.marker_id(i, 0): np.array(pos) + [0, 0, SIZE / 2] for i, (pos, _) in enumerate(poses)}
    found = {tag: corners.mean(axis=0) for tag, corners in detector.tags(rgb) if tag in tops}
    assert found, "no top tag was found"
    for tag, centre in found.items():
        assert np.linalg.norm(centre - rig.camera.project(tops[tag][None])[0]) < 1.0  # pixels
    # and the depth image holds the distance along the optical axis
    u, v = np.rint(rig.camera.project(np.array([poses[0][0]]) + [0, 0, SIZE / 2])[0]).astype(int)
    along = (np.array(poses[0][0]) + [0, 0, SIZE / 2] - rig.camera.position) @ rig.camera.R[:, 2]
    assert abs(float(depth[v, u, 0]) - along) < 0.01


def test_the_detector_finds_cubes_within_millimetres_of_their_poses(rig):
    rng = np.random.default_rng(7)
    detector = CubeDetector(rig.camera, SIZE)
    errors, missed = [], 0
    for k in range(12):
        poses = scene(rng, stacked=k % 3 == 0)
        rgb, depth = rig.render((rig.home, poses))
        found = detector.detect(rgb, depth)
        for cube, (position, _) in enumerate(poses):
            if cube in found:
                errors.append(float(np.linalg.norm(found[cube].position - position)))
            else:
                missed += 1
    errors_mm = 1000 * np.array(errors)
    print(f"\n{len(errors)} of 36 cubes found; error median {np.median(errors_mm):.2f} mm, "
          f"95th {np.percentile(errors_mm, 95):.2f} mm, max {errors_mm.max():.2f} mm")
    assert len(errors) >= 30 and np.median(errors_mm) < 3.0 and errors_mm.max() < 10.0


def _occluder(rig, cube):
    """A grey box on the line of sight from the camera to a cube, a third of the way (a hand in the way)."""
    c = rig.client
    at = np.asarray(cube) + 0.35 * (rig.camera.position - np.asarray(cube))
    shape = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.05, 0.05, 0.05], rgbaColor=[0.4, 0.4, 0.4, 1],
                                physicsClientId=c)
    return p.createMultiBody(0, -1, shape, at.tolist(), physicsClientId=c)


def _node(**params):
    node = CameraAruco(NodeContext("camera", params={"camera": "realsense_d435", **params}))
    node.reset(Episode(0, None, 0))
    return node


def test_a_hidden_cube_keeps_its_place_while_the_gripper_is_open_and_ages_once_it_closes_near_it(rig):
    node = _node()
    poses = [((0.5, 0.0, SIZE / 2), (0, 0, 0, 1)), ((0.36, -0.14, SIZE / 2), (0, 0, 0, 1)),
             ((0.64, 0.14, SIZE / 2), (0, 0, 0, 1))]
    rgb, depth = rig.render((rig.home, poses))
    far_tcp = np.array([0.3, 0.3, 0.3], np.float32)
    out = node.step(0.0, {"rgb": rgb, "depth": depth, "gripper_state": np.zeros(1, np.float32),
                          "tcp_position": far_tcp}, frozenset({"rgb"}))
    assert np.allclose(out["cube_positions"], [pos for pos, _ in poses], atol=0.005)
    assert not out["cube_ages"].any()
    slab = _occluder(rig, poses[2][0])
    try:
        rgb, depth = rig.render((rig.home, poses))
        assert 2 not in CubeDetector(rig.camera, SIZE).detect(rgb, depth)  # its tags are hidden
        inputs = {"rgb": rgb, "depth": depth, "tcp_position": far_tcp}
        out = node.step(1.0, {**inputs, "gripper_state": np.zeros(1, np.float32)}, frozenset({"rgb"}))
        assert out["cube_ages"][2] == 0.0  # hidden, but an open gripper moves nothing
        near = np.array(poses[2][0], np.float32) + [0, 0, 0.06]
        closed = {**inputs, "gripper_state": np.array([0.5], np.float32), "tcp_position": near}
        node.step(2.0, closed, frozenset({"rgb"}))
        out = node.step(3.0, {**inputs, "gripper_state": np.zeros(1, np.float32)}, frozenset({"rgb"}))
        assert out["cube_ages"][2] == pytest.approx(2.0)  # the closed gripper came near it: unconfirmed
        assert out["cube_ages"][0] == 0.0 and out["cube_ages"][1] == 0.0
        assert np.allclose(out["cube_positions"][2], poses[2][0], atol=0.005)  # the last seen place, kept
    finally:
        p.removeBody(slab, physicsClientId=rig.client)


def test_a_cube_never_seen_publishes_nothing_and_a_carried_cube_follows_the_tcp(rig):
    node = _node()
    poses = [((0.5, 0.0, SIZE / 2), (0, 0, 0, 1)), ((0.36, -0.14, SIZE / 2), (0, 0, 0, 1)),
             ((0.64, 0.14, -1.0), (0, 0, 0, 1))]  # the third under the table
    rgb, depth = rig.render((rig.home, poses))
    assert node.step(0.0, {"rgb": rgb, "depth": depth, "gripper_state": np.zeros(1, np.float32)},
                     frozenset({"rgb"})) == {}
    poses[2] = ((0.64, 0.14, SIZE / 2), (0, 0, 0, 1))
    rgb, depth = rig.render((rig.home, poses))
    out = node.step(0.2, {"rgb": rgb, "depth": depth, "gripper_state": np.zeros(1, np.float32)}, frozenset({"rgb"}))
    assert set(out) == {"cube_positions", "cube_ages"}
    # the gripper closes on cube 0 (it disappears from view, under the table here) and carries it away
    tcp = np.array(poses[0][0], np.float32)
    gone = [((0.5, 0.0, -1.0), (0, 0, 0, 1)), *poses[1:]]
    rgb, depth = rig.render((rig.home, gone))
    closed = np.array([0.5], np.float32)
    node.step(0.4, {"rgb": rgb, "depth": depth, "gripper_state": closed, "tcp_position": tcp}, frozenset({"rgb"}))
    moved = tcp + np.array([0.0, 0.07, 0.2], np.float32)  # further than held_radius_m in one frame
    out = node.step(0.6, {"rgb": rgb, "depth": depth, "gripper_state": closed, "tcp_position": moved},
                    frozenset({"rgb"}))
    assert np.allclose(out["cube_positions"][0], moved) and out["cube_ages"][0] == 0.0


def test_a_jump_needs_a_second_frame(rig):
    node = _node(max_jump_m=0.05)
    poses = [((0.5, 0.0, SIZE / 2), (0, 0, 0, 1)), ((0.36, -0.14, SIZE / 2), (0, 0, 0, 1)),
             ((0.64, 0.14, SIZE / 2), (0, 0, 0, 1))]
    frame = dict(zip(("rgb", "depth"), rig.render((rig.home, poses))), gripper_state=np.zeros(1, np.float32))
    node.step(0.0, frame, frozenset({"rgb"}))
    poses[1] = ((0.36, 0.0, SIZE / 2), (0, 0, 0, 1))  # moved 14 cm between two frames
    frame = dict(zip(("rgb", "depth"), rig.render((rig.home, poses))), gripper_state=np.zeros(1, np.float32))
    first = node.step(0.2, frame, frozenset({"rgb"}))
    assert np.allclose(first["cube_positions"][1], (0.36, -0.14, SIZE / 2), atol=0.005)
    second = node.step(0.4, frame, frozenset({"rgb"}))
    assert np.allclose(second["cube_positions"][1], (0.36, 0.0, SIZE / 2), atol=0.005)


@pytest.mark.parametrize("text, message", [
    ("name = 'x'\n[intrinsics]\nwidth = 640\nheight = 480\nfx = nan\nfy = 400\ncx = 320\ncy = 240\n"
     "[pose]\nposition = [1, 0, 0.5]\nlook_at = [0.5, 0, 0]", "fx"),
    ("name = 'x'\n[intrinsics]\nwidth = 640\nheight = 480\nfx = -400\nfy = 400\ncx = 320\ncy = 240\n"
     "[pose]\nposition = [1, 0, 0.5]\nlook_at = [0.5, 0, 0]", "fx"),
    ("name = 'x'\n[intrinsics]\nwidth = 100000\nheight = 480\nfx = 400\nfy = 400\ncx = 320\ncy = 240\n"
     "[pose]\nposition = [1, 0, 0.5]\nlook_at = [0.5, 0, 0]", "width"),
    ("name = 'x'\n[intrinsics]\nwidth = 640\nheight = 480\nfx = 400\nfy = 400\ncx = 900\ncy = 240\n"
     "[pose]\nposition = [1, 0, 0.5]\nlook_at = [0.5, 0, 0]", "principal point"),
    ("name = 'x'\n[intrinsics]\nwidth = 640\nheight = 480\nfx = 4\nfy = 4\ncx = 320\ncy = 240\n"
     "[pose]\nposition = [1, 0, 0.5]\nlook_at = [0.5, 0, 0]", "field of view"),
    ("name = 'x'\n[intrinsics]\nwidth = 640\nheight = 480\nfx = 400\nfy = 400\ncx = 320\ncy = 240\n"
     "[pose]\nposition = [1, 0, 0.5]\nlook_at = [1, 0, 0.5]", "looks nowhere"),
    ("name = 'x'\n[intrinsics]\nwidth = 640\nheight = 480\nfx = 400\nfy = 400\ncx = 320\ncy = 240\n"
     "[pose]\nposition = [1, 0, 0.5]\nlook_at = [0.5, 0, 0]\n[depth]\nnear_m = 2\nfar_m = 1", "far_m"),
    ("name = 'x'\n[intrinsics]\nwidth = 640\nheight = 480\nfx = 400\nfy = 400\ncx = 320\ncy = 240\nzoom = 2\n"
     "[pose]\nposition = [1, 0, 0.5]\nlook_at = [0.5, 0, 0]", "zoom"),
    ("name = 'x'\n[intrinsics]\nwidth = 640\n", "pose"),
    ("not toml at all [", "not valid TOML"),
])
def test_a_wrong_intrinsics_file_is_refused_saying_what_and_where(tmp_path, text, message):
    path = tmp_path / "bad_camera.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        load_camera(str(path))
    said = str(caught.value) + " ".join(str(problem) for problem in caught.value.problems)
    assert message in said and "bad_camera.toml" in said


def test_an_oversized_or_unknown_camera_is_refused(tmp_path):
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * 100_000)
    with pytest.raises(AgentpkgError, match="big.toml"):
        load_camera(str(big))
    with pytest.raises(AgentpkgError, match="no camera named 'realsense_d453'.*did you mean"):
        load_camera("realsense_d453")
    assert (SHIPPED / "realsense_d435.toml").is_file()


@pytest.fixture
def camera_agents():
    with open_registry() as registry:
        for name in ("high_stacking", "low_reach_panda", "low_reach_ur5e"):
            registry.publish(ROOT / "agents" / name)


def _stack(tmp_path, replace: dict[str, str]) -> Path:
    text = (ROOT / "examples" / "panda_camera_stack.toml").read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "stack.toml"
    path.write_text(text)
    return path


def test_a_colour_image_wired_to_a_depth_input_is_refused_before_anything_runs(camera_agents, tmp_path):
    path = _stack(tmp_path, {'from = "world.camera_depth"\nto = "camera.depth"':
                             'from = "world.camera_rgb"\nto = "camera.depth"'})
    with pytest.raises(AgentpkgError) as caught:
        session.check(session.load(path))
    said = str(caught.value) + " ".join(str(problem) for problem in caught.value.problems)
    assert "camera.depth" in said and "world.camera_rgb" in said and ("encoding" in said or "dtype" in said)


def test_a_node_camera_file_that_is_not_the_worlds_camera_is_refused(camera_agents, tmp_path):
    other = tmp_path / "small.toml"
    other.write_text((SHIPPED / "realsense_d435.toml").read_text().replace('name = "realsense_d435"', 'name = "small"')
                     .replace("width = 640", "width = 424").replace("cx = 319.5", "cx = 211.5"))
    path = _stack(tmp_path, {'[nodes.camera.params]\ncamera = "realsense_d435"':
                             f'[nodes.camera.params]\ncamera = "{other}"'})
    with pytest.raises(AgentpkgError) as caught:
        session.check(session.load(path))
    said = str(caught.value) + " ".join(str(problem) for problem in caught.value.problems)
    assert "camera.rgb" in said and "shape" in said


@pytest.mark.parametrize("stack", ["panda_camera_stack", "ur5e_camera_stack"])
def test_the_camera_stack_builds_the_tower_in_physics(camera_agents, stack):
    loaded = session.load(ROOT / "examples" / f"{stack}.toml")
    session.check(loaded)
    trial = trials_from_file(ROOT / "examples" / "demo_trials.toml")[:1]
    try:
        result = Scheduler(loaded.built).run_episode(episodes(trial, seed=0)[0])
    finally:
        loaded.built.close()
    assert result.success, result.failure


def test_a_carried_cube_in_view_is_where_the_fingers_are_even_between_frames(rig):
    node = _node()
    poses = [((0.5, 0.0, SIZE / 2), (0, 0, 0, 1)), ((0.36, -0.14, SIZE / 2), (0, 0, 0, 1)),
             ((0.64, 0.14, SIZE / 2), (0, 0, 0, 1))]
    closed, opened = np.array([0.5], np.float32), np.zeros(1, np.float32)
    frame = dict(zip(("rgb", "depth"), rig.render((rig.home, poses))))
    node.step(0.0, {**frame, "gripper_state": opened, "tcp_position": np.array([0.3, 0.3, 0.3], np.float32)},
              frozenset({"rgb"}))
    tcp = np.array(poses[0][0], np.float32)
    node.step(0.2, {**frame, "gripper_state": closed, "tcp_position": tcp}, frozenset({"rgb"}))  # closes on cube 0
    lifted = tcp + np.array([0.0, 0.0, 0.12], np.float32)  # carried up 12 cm: a jump the filter would doubt
    poses[0] = (tuple(lifted.tolist()), (0, 0, 0, 1))
    frame = dict(zip(("rgb", "depth"), rig.render((rig.home, poses))))
    out = node.step(0.4, {**frame, "gripper_state": closed, "tcp_position": lifted}, frozenset({"rgb"}))
    assert np.allclose(out["cube_positions"][0], lifted) and out["cube_ages"][0] == 0.0
    moving = lifted + np.array([0.05, 0.0, 0.0], np.float32)
    between = node.step(0.5, {**frame, "gripper_state": closed, "tcp_position": moving}, frozenset({"tcp_position"}))
    assert np.allclose(between["cube_positions"][0], moving)  # no new frame: the carried cube moved with the TCP
    assert node.step(0.6, {**frame, "gripper_state": opened, "tcp_position": moving}, frozenset({"tcp_position"})) == {}
