"""Animated GIFs of episodes from the world's fixed camera (Pillow)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from manifests.manifest import write_atomic


class GifRecorder:
    """Collects frames every `1 / fps` simulated seconds; `save` writes one GIF of all episodes."""

    def __init__(self, world, fps: float = 4.0, max_frames: int = 600):
        self.world = world
        self.every = max(1, round(world.tick_hz / fps))
        self.fps = fps
        self.max_frames = max_frames
        self.frames: list[Image.Image] = []

    def on_tick(self, tick: int) -> None:
        if tick % self.every == 0 and len(self.frames) < self.max_frames:
            frame = self.world.frame()
            if frame is not None:
                self.frames.append(Image.fromarray(np.asarray(frame, dtype=np.uint8)[..., :3]))

    def save(self, path: Path) -> int:
        if not self.frames:
            return 0
        import io

        buffer = io.BytesIO()
        self.frames[0].save(buffer, format="GIF", save_all=True, append_images=self.frames[1:],
                            duration=int(1000 / self.fps), loop=0, optimize=True)
        write_atomic(Path(path), buffer.getvalue())
        return len(self.frames)
