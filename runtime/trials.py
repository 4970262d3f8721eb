"""Episode starts, whatever the task: its trials from a trials file or a report, or drawn from a seed.

The trials themselves are the stack's task's (`runtime.tasks`: the stacking task's are
`runtime.tasks.stacking.trials`); this module only asks the task, and numbers the episodes. Every
function takes the task, `DEFAULT_TASK`'s when none is given (a caller that has no stack yet).
"""
from __future__ import annotations

from typing import Any

from agentpkg.manifests.stack import DEFAULT_TASK
from agentpkg.runtime.nodes.base import Episode
from agentpkg.runtime.tasks import TaskInfo, get_task


def _task(task: TaskInfo | None) -> TaskInfo:
    return task if task is not None else get_task(DEFAULT_TASK)


def random_trials(n: int, seed: int, shapes: tuple[str, ...] | None = None, task: TaskInfo | None = None) -> list:
    """`n` trials drawn reproducibly from `seed`, of the goal `shapes` (default: every shape the task has)."""
    task = _task(task)
    return task.random_trials(n, seed, task.shapes if shapes is None else shapes)


def parse_shapes(text: str, task: TaskInfo | None = None) -> tuple[str, ...]:
    return _task(task).parse_shapes(text)


def trials_from_file(path, task: TaskInfo | None = None) -> list:
    return _task(task).trials_from_file(path)


def trials_from_report(report: dict, source: str, task: TaskInfo | None = None) -> list:
    """The trials of a run report's episodes, validated as a trials file's are, or a `StackError`."""
    return _task(task).trials_from_report(report, source)


def episodes(trials: list[Any], seed: int) -> list[Episode]:
    # each episode's own seed (noise in perception, physics jitter) follows from the run's seed
    return [Episode(index=i, trial=t, seed=seed * 100_003 + i) for i, t in enumerate(trials)]
