"""Tasks a stack can run: each a plugin, found by entry point under `agentpkg.tasks`.

A task owns what the core passes on unread: the stack's `[workspace]` table (its pydantic model)
and a robot file's (where the arm does the task, `robot_workspace`),
one trial (a trials file's `[[trial]]`, validated by its model, and the trial object every node's
`reset` gets in `Episode.trial`), how trials are drawn, and the goal shapes it knows. The core
(`runtime.nodes.base`, `manifests.stack`, `runtime.session`, the scheduler) names none of these:
a stack names its task (`task = "stacking"`, the default) and the core asks the plugin. A new task
is a new `TaskInfo` under the entry-point group, like a world or a logic node
(docs/architecture.md); the stacking / arrange task is `runtime.tasks.stacking`.
"""
from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from pydantic import BaseModel, create_model

from agentpkg.manifests.base import validate_or_raise
from agentpkg.manifests.errors import StackError, did_you_mean
from agentpkg.manifests.stack import StackFile

TASK_GROUP = "agentpkg.tasks"


@dataclass(frozen=True)
class TaskInfo:
    """One task, as its entry point gives it."""

    name: str
    summary: str  # one line, for errors and docs
    workspace: type[BaseModel]  # the stack's [workspace] table
    trial_spec: type[BaseModel]  # one trial of a trials file or a report, as given
    # The trial objects `Episode.trial` holds (each has `to_dict()`, its report form), from:
    trial_from_dict: Callable[[dict], Any]  # its report form (a reset message's); KeyError, TypeError or ValueError if not one
    trials_from_file: Callable[[str | Path], list]  # a trials file, validated by `trial_spec`, or a StackError
    trials_from_report: Callable[[dict, str], list]  # (report, source): a run report's, or a StackError
    random_trials: Callable[[int, int, tuple[str, ...]], list]  # (n, seed, shapes), reproducibly drawn
    parse_shapes: Callable[[str], tuple[str, ...]]  # `--shapes a,b` validated, or a ConfigError
    shapes: tuple[str, ...]  # the goal shapes `random_trials` can draw
    # A robot file's [workspace] table (`runtime.robots.description`), and the object a RobotModel holds
    # made from it: `goals()`, `task_box()` and `goal_box(margin, z_margin)` (runtime/tasks/stacking/workspace.py)
    robot_workspace: type[BaseModel] | None = None
    workspace_from_robot: Callable[[Any], Any] | None = None

    @functools.cached_property
    def _tables(self) -> type[BaseModel]:
        return create_model(f"{self.name}_tables", workspace=(self.workspace, ...))

    def workspace_of(self, stack: StackFile, source: str = "stack file") -> Any:
        """The stack's `[workspace]` table validated by this task's model, or a `StackError` whose
        problems name `workspace.<field>`."""
        return validate_or_raise(self._tables, {"workspace": stack.workspace}, source, "stack file",
                                 StackError).workspace


def _entry_points() -> dict:
    return {ep.name: ep for ep in entry_points(group=TASK_GROUP)}


def known() -> list[str]:
    return sorted(_entry_points())


@functools.cache
def _load(name: str) -> TaskInfo:
    return _entry_points()[name].load()


def get_task(name: str, where: str = "task") -> TaskInfo:
    """The task registered as `name`, or a `StackError` with a did-you-mean and the known tasks."""
    found = _entry_points()
    if name not in found:
        raise StackError(f"{where}: no task named '{name}'{did_you_mean(name, found)}",
                         hint=f"Known: {', '.join(sorted(found))}. Packages add more under the entry-point "
                              f"group '{TASK_GROUP}'.")
    return _load(name)


def task_of(stack: StackFile) -> TaskInfo:
    return get_task(stack.task)
