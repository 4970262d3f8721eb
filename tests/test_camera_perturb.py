"""The camera's perturbations: light, image noise and a camera off its file's pose, through the real run path.

Real PyBullet (DIRECT, the tiny renderer), real OpenCV. A small camera stack (the world with its
camera, the camera_aruco node, the middle level holding the arm at home with the IK node) runs
one short episode per perturbation, and what the camera node received is compared with the
scene; single rendered scenes show what each key does to the detector; the keys are refused
for a world without a camera, and the suite offers their rows only to a stack with one.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agentpkg.client.registry import open_registry
from agentpkg.manifests.errors import AgentpkgError, ConfigError
from agentpkg.runtime import perturb, session
from agentpkg.runtime.cli.app import _register, app
from agentpkg.runtime.nodes.base import Episode
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.robots.sim import p
from agentpkg.runtime.scheduler import Scheduler
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.vision.camera_file import load_camera
from agentpkg.runtime.vision.detect import CubeDetector
from agentpkg.runtime.vision.render import CameraRig, Look
from tests.test_perturb import ARM_STACK

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
TRIAL = Trial(cubes=((0, 0), (1, 0), (2, 1)), goal=(1, 1))
SIZE = 0.05
runner = CliRunner()
_register()

# test_perturb's arm (the middle level holding it at home with the IK node), and for the camera stack the
# world's camera with the camera node watching it, the middle level taking the cubes from that node
CAMERA = """
[nodes.camera]
logic = "camera_aruco"
rate_hz = 10.0
[nodes.camera.params]
camera = "realsense_d435"
""" + "".join(f'[[wires]]\nfrom = "{a}"\nto = "{b}"\n' for a, b in [
    ("world.camera_rgb", "camera.rgb"), ("world.camera_depth", "camera.depth"),
    ("world.gripper_state", "camera.gripper_state"), ("world.tcp_position", "camera.tcp_position")])


def camera_arm(tmp_path, camera: bool = True) -> Path:
    """The stack file: with the camera and its node, or without (the middle level sees the truth)."""
    text = ARM_STACK.replace('name = "arm_only"', 'name = "camera_arm"').replace("{limit}", "0.5")
    if camera:
        text = text.replace("time_limit_s = 0.5", 'time_limit_s = 0.5\ncamera = "realsense_d435"').replace(
            'from = "world.cube_positions"', 'from = "camera.cube_positions"') + CAMERA
    path = tmp_path / ("camera_arm.toml" if camera else "arm.toml")
    path.write_text(text)
    return path


def run_camera_arm(tmp_path, spec: str, seed: int = 3) -> tuple[dict, list[dict], object]:
    """One short episode under `spec`: (the episode's perturbation record, the frames the camera node
    received, the world)."""
    loaded = session.load(camera_arm(tmp_path))
    hooks, _ = perturb.prepare(loaded.built, perturb.parse(spec))
    node, world = loaded.built.nodes["camera"], loaded.built.world
    frames, step = [], node.step

    def record(t, inputs, new):
        if "rgb" in new:
            frames.append({k: np.array(v) for k, v in inputs.items()})
        return step(t, inputs, new)

    node.step = record
    try:
        Scheduler(loaded.built, perturbation=hooks).run_episode(Episode(0, TRIAL, seed=seed))
    finally:
        loaded.built.close()
    return (hooks.episode_record() if hooks else {}), frames, world


def test_a_camera_off_its_file_renders_the_drawn_pose_while_the_node_keeps_the_files(tmp_path):
    record, frames, world = run_camera_arm(tmp_path, "camera_offset_mm=30,camera_tilt_deg=2")
    file = load_camera("realsense_d435")
    moved = np.array(record["camera"]["position"])
    assert np.linalg.norm(moved - file.position) == pytest.approx(0.030, abs=1e-5)
    axis = np.subtract(record["camera"]["look_at"], moved)
    angle = math.degrees(math.acos(axis @ file.R[:, 2] / np.linalg.norm(axis)))
    assert angle == pytest.approx(2.0, abs=1e-3)
    assert np.allclose(world.mounted.position, moved, atol=1e-6) and frames
    # the same episode seed draws the same camera; another seed another direction
    again, _, _ = run_camera_arm(tmp_path, "camera_offset_mm=30,camera_tilt_deg=2")
    other, _, _ = run_camera_arm(tmp_path, "camera_offset_mm=30,camera_tilt_deg=2", seed=4)
    assert again["camera"] == record["camera"] and other["camera"]["position"] != record["camera"]["position"]
    # the node's detector still uses the file's pose: its cube centres are off by about the offset
    truth = np.array([world.workspace.cell_position(r, c, 0) for r, c in TRIAL.cubes])
    detector = CubeDetector(file, SIZE)
    seen = detector.detect(frames[0]["rgb"], frames[0]["depth"])
    errors = [np.linalg.norm(s.position - truth[cube]) for cube, s in seen.items()]
    assert seen and min(errors) > 0.02
    right = CubeDetector(world.mounted, SIZE).detect(frames[0]["rgb"], frames[0]["depth"])
    assert right and max(np.linalg.norm(s.position - truth[cube]) for cube, s in right.items()) < 0.004


def test_image_noise_and_a_dim_room_reach_the_camera_node_and_the_depth_stays_as_it_was(tmp_path):
    plain, plain_frames, _ = run_camera_arm(tmp_path, "")
    record, noisy, _ = run_camera_arm(tmp_path, "image_noise=12")
    _, dim, _ = run_camera_arm(tmp_path, "light=0.3")
    assert plain == {} and "camera" not in record  # nothing drawn for noise alone
    difference = noisy[0]["rgb"].astype(float) - plain_frames[0]["rgb"].astype(float)
    unclipped = (plain_frames[0]["rgb"] > 40) & (plain_frames[0]["rgb"] < 215)
    assert np.std(difference[unclipped]) == pytest.approx(12.0, rel=0.05)
    assert np.array_equal(noisy[0]["depth"], plain_frames[0]["depth"])  # depth noise has its own stream
    assert dim[0]["rgb"].mean() < 0.75 * plain_frames[0]["rgb"].mean()


def test_a_lamp_from_the_side_is_drawn_per_episode_and_recorded(tmp_path):
    record, frames, world = run_camera_arm(tmp_path, "light_elevation_deg=10")
    azimuth = math.radians(record["camera"]["light_azimuth_deg"])
    e = math.radians(10)
    assert np.allclose(world.look.light_direction, (math.cos(e) * math.cos(azimuth), math.cos(e) * math.sin(azimuth),
                                                    math.sin(e)))
    assert world.mounted is None  # the camera stays where its file says
    other, _, _ = run_camera_arm(tmp_path, "light_elevation_deg=10", seed=4)
    assert other["camera"]["light_azimuth_deg"] != record["camera"]["light_azimuth_deg"]


@pytest.fixture(scope="module")
def rig():
    made = CameraRig(get_robot("panda"), SIZE, load_camera("realsense_d435"))
    made.home = [0.0] * p.getNumJoints(made.body, physicsClientId=made.client)
    made.home[:7] = [0.0, -1.2, 0.0, -2.8, 0.0, 1.6, 0.8]  # the arm folded back, out of the workspace
    yield made
    made.close()


POSES = [((0.5, 0.0, SIZE / 2), p.getQuaternionFromEuler((0, 0, 0.3))), ((0.36, -0.14, SIZE / 2), (0, 0, 0, 1)),
         ((0.64, 0.14, SIZE / 2), p.getQuaternionFromEuler((0, 0, -0.5)))]


def found(rig, spec: str, frames: int = 3) -> float:
    """The fraction of cubes the detector finds in `frames` renders of one scene under `spec`'s look."""
    rig.look = perturb.CameraDraw(perturb.parse(spec), rig.camera).look
    rig.seed(0)
    detector = CubeDetector(rig.camera, SIZE)
    try:
        return sum(len(detector.detect(*rig.render((rig.home, POSES)))) for _ in range(frames)) / (3 * frames)
    finally:
        rig.look = Look()


def test_the_standard_light_and_noise_leave_every_cube_found_and_darkness_with_noise_none(rig):
    assert found(rig, "light=0.3") == 1.0
    assert found(rig, "image_noise=10") == 1.0
    assert found(rig, "light=0.3,image_noise=10") == 1.0
    assert found(rig, "light=0.1,image_noise=30") == 0.0  # the tags too dark for their contrast under the noise
    assert found(rig, "light=0") == 0.0


def test_camera_keys_are_refused_for_a_stack_whose_world_has_no_camera(tmp_path):
    loaded = session.load(camera_arm(tmp_path, camera=False))
    try:
        with pytest.raises(ConfigError) as caught:
            perturb.prepare(loaded.built, perturb.parse("image_noise=5,camera_tilt_deg=1"))
    finally:
        loaded.built.close()
    said = " ".join(str(caught.value).split())
    assert "--perturb image_noise=5,camera_tilt_deg=1: the world of stack 'camera_arm' ('pybullet') renders no " \
           "camera" in said and "params.camera" in said
    # the command says it in one paragraph: the grid world has no camera either
    with open_registry() as registry:
        registry.publish(EXAMPLES.parent / "agents" / "high_stacking")
    result = runner.invoke(app, ["run", str(EXAMPLES / "grid_stack.toml"), "--perturb", "light=0.3"])
    assert result.exit_code == 1 and isinstance(result.exception, AgentpkgError)
    assert "--perturb light=0.3: the world of stack 'grid_stack' ('grid') renders no camera" in \
        " ".join(str(result.exception).split())


@pytest.mark.parametrize("spec,message", [
    ("light=-0.1", r"light=-0.1: must be a number in \[0, 3\]"),
    ("image_nosie=4", r"unknown key 'image_nosie'.*did you mean 'image_noise'"),
    ("camera_tilt_deg=45", r"camera_tilt_deg=45.0: must be a number in \[0, 20\]"),
])
def test_a_bad_camera_key_is_refused_naming_it_and_its_range(spec, message):
    with pytest.raises(AgentpkgError, match=message):
        perturb.parse(spec)


def test_the_suite_runs_the_camera_rows_only_for_a_stack_with_a_camera(tmp_path):
    from agentpkg.runtime.cli.perturb import conditions
    from agentpkg.runtime.registry_nodes import world_info

    physics = world_info("pybullet").perturbations
    plain = [name for name, _ in conditions(0.14, physics)]
    camera = [name for name, _ in conditions(0.14, physics, camera=True)]
    assert camera == plain[:-1] + ["light", "light_elevation_deg", "image_noise", "camera_offset_mm", "camera_tilt_deg",
                                   "obs_noise+latency", "light+image_noise", "camera_offset+tilt"]
    assert [name for name, _ in conditions(0.14, world_info("grid").perturbations, camera=True)] == \
        ["none", "obs_noise", "latency_ms", "obs_noise+latency"]
    result = runner.invoke(app, ["perturb", str(camera_arm(tmp_path, camera=False)), "--rows", "light"])
    assert result.exit_code == 1 and "unknown condition light; known: none, obs_noise" in str(result.exception)


def test_write_doc_replaces_the_tables_of_the_stacks_it_ran_and_keeps_the_others():
    from agentpkg.runtime.cli.perturb import robustness_doc, stack_sections

    def result(stacks: list[str], date: str) -> dict:
        row = {"condition": "none", "perturbations": "none", "episodes": 2, "successes": 2, "success_rate": 1.0,
               "mean_decisions": 12.0, "mean_sim_time_s": 15.0, "failures": {}, "target": None, "met": None}
        return {"command": f"runtime perturb {' '.join(stacks)}", "date": date, "machine": "here", "seed": 0,
                "shapes": ["tower"], "stacks": [{"stack": s, "rows": [row]} for s in stacks]}

    first = robustness_doc(result(["a.toml", "b.toml"], "day 1"))
    second = robustness_doc(result(["b.toml", "c.toml"], "day 2"), first)
    sections = stack_sections(second)
    assert list(sections) == ["a.toml", "b.toml", "c.toml"]
    assert "day 1" in sections["a.toml"] and "day 2" in sections["b.toml"] and "day 1" not in sections["b.toml"]
    assert second.count("## What each perturbation does") == 1 and "`camera_tilt_deg=A`" in second
