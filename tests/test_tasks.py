"""Tasks, world kinds and their tables are open registries: a stack names them, the plugin validates.

The stacking task is the `agentpkg.tasks` entry point `stacking` (runtime.tasks.stacking); the core
holds its `[workspace]` table and trials opaquely. These tests go through the real loading path
(`runtime.session.load`, the stack file model, the trials file) on the shipped examples.
"""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from agentpkg.manifests.errors import StackError
from agentpkg.manifests.stack import DEFAULT_TASK, load_stack
from agentpkg.runtime.tasks import get_task, known, task_of
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.trials import random_trials
from tests.factory import GRID_STACK as GRID
from tests.test_stack_problems import refusal, write

ROOT = Path(__file__).resolve().parent.parent


def test_stacking_is_a_registered_task_and_every_stack_without_a_task_is_one():
    assert "stacking" in known() and DEFAULT_TASK == "stacking"
    stack, _ = load_stack(ROOT / "examples" / "panda_ik_stack.toml")
    assert stack.task == "stacking" and task_of(stack) is get_task("stacking")
    workspace = task_of(stack).workspace_of(stack)
    assert isinstance(workspace, WorkspaceSpec) and workspace.pitch == 0.14


def test_an_unknown_task_is_refused_with_did_you_mean(published_high):
    data = copy.deepcopy(GRID)
    data["task"] = "stackng"
    text = refusal(write(published_high, data))
    assert "task: no task named 'stackng' (did you mean 'stacking'?); known: stacking" in text
    with pytest.raises(StackError, match=r"task: no task named 'nope'\nKnown: stacking"):
        get_task("nope")


def test_a_world_kind_is_any_installed_world_entry_point(published_high):
    data = copy.deepcopy(GRID)
    data["world"]["kind"] = "pybulet"
    text = refusal(write(published_high, data))
    assert "world.kind: no world named 'pybulet' (did you mean 'pybullet'?); known: grid, pybullet" in text


def test_the_workspace_table_is_validated_by_the_tasks_model_with_its_field_named(published_high):
    data = tomllib.loads((ROOT / "examples" / "panda_ik_stack.toml").read_text())
    data["nodes"]["high"]["agent"] = "high_test@^1"
    data["workspace"]["pitch"] = 0.01
    data["workspace"]["colour"] = "red"
    path = write(published_high, data)
    text = refusal(path)
    assert text.startswith(f"{path}: invalid stack file (1 problem):")
    assert "workspace: unknown field 'colour'; allowed: center, cube_size, pitch, travel_height" in text
    data["workspace"].pop("colour")
    data["workspace"]["cube_size"] = -1.0
    text = refusal(write(published_high, data))
    assert "workspace.cube_size: Input should be greater than 0" in text
    data["workspace"]["cube_size"] = 0.05
    text = refusal(write(published_high, data))
    assert "workspace: pitch 0.01 m leaves no gap between 0.05 m cubes (use >= 1.2x)" in text


def test_the_tasks_trials_round_trip_through_their_report_form():
    task = get_task("stacking")
    for trial in random_trials(12, seed=3, task=task):
        assert isinstance(trial, Trial)
        assert task.trial_from_dict(trial.to_dict()) == trial
    with pytest.raises(ValueError, match="floats"):
        task.trial_from_dict({"cubes": [[0, 0], [0, 1], [0, 2]], "goal_cells": [[1, 1, 0], [1, 1, 2], [2, 2, 0]]})
