"""Animated GIFs of episodes from the world's fixed camera (Pillow), drawn after the run.

A PyBullet world that loads no visual meshes is pictured by a `scene.Mirror`, a low-polygon copy of
the scene. During the run the recorder only reads the world's pose at each frame tick (every
joint, each cube: tens of microseconds, `world.pose()`); `save` puts the Mirror in each recorded
pose and draws the frames one after the other (~4.5 ms each at 200x150, 2 per simulated second),
so the physics loop never pays for pictures and the renderer runs with its caches warm. A world
that draws itself (the GUI, `visual_meshes = true`) or has no mirror is pictured during the run by
`world.frame()`.

A world with an RGB-D camera (`world.camera`, the PyBullet world's `camera` param) gets the
camera's view beside each frame (`CameraView`): a `CameraRig` put in the same recorded pose
renders what the camera saw, at the camera's own resolution, with the light and the mounting the
episode's perturbations gave the world (`world.look`, `world.mounted`, recorded with each pose),
the tags the detector finds there are outlined in `OUTLINE`, and the picture is scaled to the
frame's height. The camera's view costs a full-size render and a tag search per frame
(~70 ms at 640x480), after the run like the rest.

All frames share one palette, taken from the first frame: the scene's colours never change, and
mapping pixels to a fixed palette costs ~10 ms for an episode's frames where Pillow's adaptive
per-frame palettes (`optimize=True`) took ~130 ms. The outline's colour is kept in the palette even
when the first frame shows no tag. docs/runtime.md has the measured costs.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from agentpkg.manifests.package_io.files import write_atomic

PALETTE_COLOURS = 96
OUTLINE = (0, 255, 0)  # a found tag's outline in the camera's view


class GifRecorder:
    """Collects a frame every `1 / fps` simulated seconds; `save` writes one GIF of all episodes."""

    def __init__(self, world, fps: float = 2.0, max_frames: int = 600):
        self.world = world
        self.every = max(1, round(world.tick_hz / fps))
        self.fps = fps
        self.max_frames = max_frames
        self.spec = world.mirror_spec() if hasattr(world, "mirror_spec") else None
        self.camera = CameraView.of(world)
        self.poses: list = []  # with a mirror or a camera: what each frame shows, drawn at `save`
        self.looks: list = []  # with a camera: its light and mounting at each frame
        self.frames: list[Image.Image] = []  # without a mirror: the world's own pictures

    @property
    def count(self) -> int:
        return len(self.frames) if self.spec is None else len(self.poses)

    def on_tick(self, tick: int) -> None:
        if tick % self.every or self.count >= self.max_frames:
            return
        if self.spec is None:
            frame = self.world.frame()
            if frame is None:
                return
            self.frames.append(Image.fromarray(np.asarray(frame, dtype=np.uint8)[..., :3]))
        if self.spec is not None or self.camera is not None:
            self.poses.append(self.world.pose())
        if self.camera is not None:
            self.looks.append(self.camera.look_of(self.world))

    def save(self, path: Path) -> int:
        """Writes the GIF (atomically) and returns its number of frames; 0 and no file without frames."""
        if not self.count:
            return 0
        write_atomic(Path(path), encode(self._draw(), self.fps, reserved=(OUTLINE,) if self.camera else ()))
        return self.count

    def _draw(self) -> list[Image.Image]:
        scenes = self.frames or self._mirrored()
        if self.camera is None:
            return scenes
        views = self.camera.draw(self.poses, self.looks, scenes[0].height)
        return [beside(frame, Image.fromarray(view)) for frame, view in zip(scenes, views)]

    def _mirrored(self) -> list[Image.Image]:
        from agentpkg.runtime.worlds import scene

        mirror = scene.Mirror(*self.spec)
        try:
            return [Image.fromarray(mirror.render(pose)) for pose in self.poses]
        finally:
            mirror.close()


class CameraView:
    """A world camera's view of recorded poses, rendered as the world renders it, found tags outlined."""

    def __init__(self, model, cube_size: float, camera):
        self.model, self.cube_size, self.camera = model, cube_size, camera

    @classmethod
    def of(cls, world) -> CameraView | None:
        camera = getattr(world, "camera", None)
        if camera is None:
            return None
        return cls(world.model, world.workspace.cube_size, camera)

    @staticmethod
    def look_of(world) -> tuple:
        """(light and image noise, the camera as mounted) the world renders with now; None for the defaults."""
        return getattr(world, "look", None), getattr(world, "mounted", None)

    def draw(self, poses: list, looks: list, height: int) -> list[np.ndarray]:
        """One RGB picture [height, width scaled alike, 3] per pose, each with its light and mounting."""
        import cv2

        from agentpkg.runtime.vision.detect import CubeDetector
        from agentpkg.runtime.vision.render import CameraRig, Look

        rig = CameraRig(self.model, self.cube_size, self.camera)
        detector = CubeDetector(self.camera, self.cube_size)
        scale = height / self.camera.height
        size = (max(1, round(self.camera.width * scale)), height)
        views = []
        try:
            for pose, (look, mounted) in zip(poses, looks):
                rig.look = look or Look()
                if (mounted or self.camera) is not rig.camera:
                    rig.aim(mounted or self.camera)
                rgb, _ = rig.render(pose)
                small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
                outlines = [np.rint(corners * scale).astype(np.int32) for _, corners in detector.tags(rgb)]
                if outlines:  # drawn without blending, so the outline keeps its palette colour
                    cv2.polylines(small, outlines, True, OUTLINE, 1, cv2.LINE_8)
                views.append(small)
        finally:
            rig.close()
        return views


def beside(left: Image.Image, right: Image.Image) -> Image.Image:
    """The two pictures side by side (same height)."""
    both = Image.new("RGB", (left.width + right.width, left.height))
    both.paste(left, (0, 0))
    both.paste(right, (left.width, 0))
    return both


def encode(frames: list[Image.Image], fps: float, reserved: tuple[tuple[int, int, int], ...] = ()) -> bytes:
    """One looping GIF of RGB frames, mapped to the first frame's palette (plus the `reserved` colours)."""
    palette = frames[0].quantize(colors=PALETTE_COLOURS - len(reserved), method=Image.Quantize.MEDIANCUT)
    if reserved:
        colours = (palette.getpalette() or [])[:3 * (PALETTE_COLOURS - len(reserved))]
        palette = Image.new("P", (1, 1))
        palette.putpalette(colours + [v for colour in reserved for v in colour])
    frames = [frame.quantize(palette=palette, dither=Image.Dither.NONE) for frame in frames]
    buffer = io.BytesIO()
    frames[0].save(buffer, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0,
                   optimize=False)
    return buffer.getvalue()
