"""The kinds of goal a high-level agent may declare it solves (`goal_kinds` in its manifest).

They are the grid world's goal shapes (`runtime/tasks/stacking/grid.py` takes its `SHAPES` from here; docs/tasks.md):
three goal cells in one column (`tower`), two stacked cells plus one on the table elsewhere (`column`),
three cells on the table (`table`). A stack's random episodes draw only the kinds its high level
declares, and trials of other kinds are refused before anything moves (`runtime/goal_kinds.py`).
"""
from __future__ import annotations

GOAL_KINDS: tuple[str, ...] = ("tower", "column", "table")
