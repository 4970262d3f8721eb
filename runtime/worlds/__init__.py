"""Worlds the runtime can run a stack in that are not one task's: the PyBullet world and its scene.

A task's own worlds live in its package (the stacking task's grid world in `runtime.tasks.stacking`)."""
