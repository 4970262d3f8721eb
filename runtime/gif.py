"""Animated GIFs of episodes from the world's fixed camera (Pillow), drawn after the run.

A PyBullet world that loads no visual meshes is pictured by a `scene.Mirror`, a low-polygon copy of
the scene. During the run the recorder only reads the world's pose at each frame tick (every
joint, each cube: tens of microseconds, `world.pose()`); `save` puts the Mirror in each recorded
pose and draws the frames one after the other (~4.5 ms each at 200x150, 2 per simulated second),
so the physics loop never pays for pictures and the renderer runs with its caches warm. A world
that draws itself (the GUI, `visual_meshes = true`) or has no mirror is pictured during the run by
`world.frame()`.

All frames share one palette, taken from the first frame: the scene's colours never change, and
mapping pixels to a fixed palette costs ~10 ms for an episode's frames where Pillow's adaptive
per-frame palettes (`optimize=True`) took ~130 ms. docs/runtime.md has the measured costs.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from agentpkg.manifests.package_io.files import write_atomic

PALETTE_COLOURS = 96


class GifRecorder:
    """Collects a frame every `1 / fps` simulated seconds; `save` writes one GIF of all episodes."""

    def __init__(self, world, fps: float = 2.0, max_frames: int = 600):
        self.world = world
        self.every = max(1, round(world.tick_hz / fps))
        self.fps = fps
        self.max_frames = max_frames
        self.spec = world.mirror_spec() if hasattr(world, "mirror_spec") else None
        self.poses: list = []  # with a mirror: what each frame shows, drawn at `save`
        self.frames: list[Image.Image] = []  # without one: the world's own pictures

    @property
    def count(self) -> int:
        return len(self.poses) + len(self.frames)

    def on_tick(self, tick: int) -> None:
        if tick % self.every or self.count >= self.max_frames:
            return
        if self.spec is not None:
            self.poses.append(self.world.pose())
            return
        frame = self.world.frame()
        if frame is not None:
            self.frames.append(Image.fromarray(np.asarray(frame, dtype=np.uint8)[..., :3]))

    def save(self, path: Path) -> int:
        """Writes the GIF (atomically) and returns its number of frames; 0 and no file without frames."""
        if not self.count:
            return 0
        write_atomic(Path(path), encode(self.frames or self._draw(), self.fps))
        return self.count

    def _draw(self) -> list[Image.Image]:
        from agentpkg.runtime.worlds import scene

        mirror = scene.Mirror(*self.spec)
        try:
            return [Image.fromarray(mirror.render(pose)) for pose in self.poses]
        finally:
            mirror.close()


def encode(frames: list[Image.Image], fps: float) -> bytes:
    """One looping GIF of RGB frames, mapped to the first frame's palette."""
    palette = frames[0].quantize(colors=PALETTE_COLOURS, method=Image.Quantize.MEDIANCUT)
    frames = [frame.quantize(palette=palette, dither=Image.Dither.NONE) for frame in frames]
    buffer = io.BytesIO()
    frames[0].save(buffer, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0,
                   optimize=False)
    return buffer.getvalue()
