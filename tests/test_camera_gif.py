"""The GIF of a camera stack shows the camera's view beside the scene, with the tags it finds outlined
(runtime/gif.py's `CameraView`); the outline's colour survives the shared palette."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from agentpkg.runtime.gif import OUTLINE, CameraView, GifRecorder, encode

ROOT = Path(__file__).resolve().parent.parent
TRIAL = "[[trial]]\ncubes = [[0, 0], [1, 0], [2, 1]]\ngoal = [1, 1]\n"


def _camera_stack_without_agents(tmp_path: Path) -> Path:
    """panda_camera_stack with the planner and the IK module for the agents, and a 3 s episode."""
    text = (ROOT / "examples" / "panda_camera_stack.toml").read_text()
    for old, new in (('agent = "high_stacking@^1"', 'logic = "planner"'), ('agent = "low_reach_panda@^1"', 'logic = "ik"'),
                     ("time_limit_s = 120.0", "time_limit_s = 3.0")):
        assert old in text
        text = text.replace(old, new)
    (tmp_path / "stack.toml").write_text(text)
    return tmp_path / "stack.toml"


def _frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as image:
        found = []
        for index in range(image.n_frames):
            image.seek(index)
            found.append(np.asarray(image.convert("RGB")))
        return found


def test_a_camera_stack_gif_shows_the_camera_view_beside_the_scene_with_its_tags_outlined(tmp_path):
    """The view is the camera's as the episode had it: here a perturbation's dimmer light and a camera
    mounted 4 cm to the side of its file's pose (what `runtime perturb` sets on the world)."""
    import cv2

    from agentpkg.runtime import session
    from agentpkg.runtime.scheduler import Scheduler
    from agentpkg.runtime.trials import episodes, trials_from_file
    from agentpkg.runtime.vision.detect import CubeDetector
    from agentpkg.runtime.vision.render import CameraRig, Look

    (tmp_path / "one.toml").write_text(TRIAL)
    loaded = session.load(_camera_stack_without_agents(tmp_path))
    world = loaded.built.world
    try:
        filed = world.camera
        world.look = Look(brightness=0.7)
        world.mounted = filed.moved(filed.position + [0.0, 0.04, 0.0], filed.spec.pose.look_at)
        recorder = GifRecorder(world)
        Scheduler(loaded.built).run_episode(episodes(trials_from_file(tmp_path / "one.toml"), 0)[0], recorder.on_tick)
        count = recorder.save(tmp_path / "run.gif")
        rig = CameraRig(world.model, world.workspace.cube_size, filed)
        try:
            plain, _ = rig.render(recorder.poses[0])  # the file's camera in the plain lab
            rig.look = world.look
            rig.aim(world.mounted)
            rgb, _ = rig.render(recorder.poses[0])  # what the camera saw at the first frame
        finally:
            rig.close()
        detector = CubeDetector(world.camera, world.workspace.cube_size)
        tags = detector.tags(rgb)
    finally:
        loaded.built.close()
    frames = _frames(tmp_path / "run.gif")
    assert count == len(frames) >= 6
    assert frames[0].shape == (150, 400, 3)  # the 200x150 scene, then the 640x480 camera scaled to 150 high
    scene, view = frames[0][:, :200].astype(int), frames[0][:, 200:].astype(int)
    expected = cv2.resize(rgb, (200, 150), interpolation=cv2.INTER_AREA).astype(int)
    outlined = (view == OUTLINE).all(axis=2)
    # the camera's picture, up to the palette's rounding and the outlines; not the scene camera's
    assert np.abs(view - expected)[~outlined].mean() < 2.0
    assert np.abs(scene - expected).mean() > 20.0
    unperturbed = cv2.resize(plain, (200, 150), interpolation=cv2.INTER_AREA).astype(int)
    assert np.abs(view - unperturbed)[~outlined].mean() > 2 * np.abs(view - expected)[~outlined].mean()
    # every cube stands free at the start: each of its front tags is outlined where the detector found it
    assert len({tag // 6 for tag, _ in tags}) == 3
    for _, corners in tags:
        for u, v in np.rint(corners * 150 / 480).astype(int):
            assert outlined[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].any(), (u, v)
    assert not (scene == OUTLINE).all(axis=2).any()


def test_the_outline_colour_is_in_the_palette_though_the_first_frame_has_none():
    plain = Image.new("RGB", (20, 10), (120, 90, 60))
    marked = plain.copy()
    marked.putpixel((3, 4), OUTLINE)
    data = encode([plain, marked], 2.0, reserved=(OUTLINE,))
    import io

    with Image.open(io.BytesIO(data)) as image:
        image.seek(1)
        second = np.asarray(image.convert("RGB"))
    assert tuple(second[4, 3]) == OUTLINE and tuple(second[0, 0]) == (120, 90, 60)


def test_a_world_without_a_camera_has_no_camera_view():
    class World:
        tick_hz = 240.0
        camera = None

    assert CameraView.of(World()) is None and CameraView.of(object()) is None
    assert GifRecorder(World()).camera is None


def test_the_camera_stack_run_docs_perception_md_shows_runs_as_printed(tmp_path):
    from tests.test_docs_console import Shell, block, workdir

    found = block("docs/perception.md", "agentpkg publish agents/high_stacking")
    work = workdir(tmp_path, "agents/high_stacking", "agents/low_reach_panda", "examples/panda_camera_stack.toml")
    Shell(work, tmp_path / "home").run_block(found)
    frames = _frames(work / "camera.gif")
    assert len(frames) >= 10 and frames[0].shape == (150, 400, 3)
    assert all((frame[:, 200:] == OUTLINE).all(axis=2).any() for frame in frames[:3])  # the cubes' tags, found
