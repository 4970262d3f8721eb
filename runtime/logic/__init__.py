"""Logic nodes any task can use: code (not registry agents) that a stack can name, e.g. the IK module.

A task's own nodes live in its package (the stacking task's in `runtime.tasks.stacking`)."""
