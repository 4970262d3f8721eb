"""A robot file's `[workspace]` is its task's table: the task validates it and makes the workspace.

The core (`runtime.robots.description`) holds the table unread; the stacking task's model
(`runtime/tasks/stacking/workspace.py`) checks it unless the table names another registered task
(`task = NAME`), whose model and workspace object then stand in (tests/plugin_task.py, registered as
an installed package's would be). The robot's checks reach what that task's workspace asks for.
"""
from __future__ import annotations

import numpy as np
import pytest

from agentpkg.manifests.errors import ManifestError
from agentpkg.runtime.robots.description import load_robot_file
from agentpkg.runtime.robots.pin import description_digest
from agentpkg.runtime.tasks.stacking.workspace import Workspace
from tests.plugin_task import Box
from tests.test_robot_descriptions import UR5E, ur5e_data, write_robot


@pytest.fixture
def boxes(tmp_path, monkeypatch):
    """tests/plugin_task.py registered under `agentpkg.tasks`."""
    info = tmp_path / "site" / "agentpkg_test_task-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: agentpkg-test-task\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[agentpkg.tasks]\nboxes = tests.plugin_task:TASK\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))


def test_a_robot_without_a_task_has_the_stacking_workspace_and_its_digest_is_unchanged(tmp_path):
    data = ur5e_data("ur5e")
    model = load_robot_file(write_robot(tmp_path / "ur5e", data), check_workspace=False)
    assert isinstance(model.workspace, Workspace) and model.workspace.pitch == data["workspace"]["pitch"]
    data["workspace"]["task"] = "stacking"  # said out loud: the same description
    named = write_robot(tmp_path / "named", data)
    assert description_digest(named) == description_digest(UR5E)


def test_another_tasks_workspace_is_validated_by_its_model_and_reached_by_the_arm(tmp_path, boxes):
    data = ur5e_data()
    data["workspace"] = {"task": "boxes", "low": [0.4, -0.1, 0.1], "high": [0.5, 0.1, 0.2]}
    model = load_robot_file(write_robot(tmp_path / "a", data))  # the robot check reaches the box's goals
    assert isinstance(model.workspace, Box)
    np.testing.assert_allclose(model.workspace.task_box()[0], [0.4, -0.1, 0.1])
    data["workspace"] = {"task": "boxes", "low": [0.4, -0.1, 0.1], "high": [0.3, 0.1, 0.2], "pitch": 0.1}
    with pytest.raises(ManifestError) as caught:
        load_robot_file(write_robot(tmp_path / "b", data))
    text = str(caught.value)
    assert "workspace: unknown field 'pitch'; allowed: high, low, task" in text
    assert "workspace: low must be below high on every axis" in text


def test_a_workspace_naming_an_unknown_task_is_refused_with_the_known_ones(tmp_path):
    data = ur5e_data()
    data["workspace"]["task"] = "stackng"
    with pytest.raises(ManifestError) as caught:
        load_robot_file(write_robot(tmp_path / "a", data))
    assert "workspace.task: no task named 'stackng' (did you mean 'stacking'?)" in str(caught.value)
    assert "Known: stacking" in str(caught.value)


def test_the_stacking_workspace_still_names_its_own_fields(tmp_path):
    data = ur5e_data()
    data["workspace"]["pich"] = 0.1
    data["workspace"]["cube_size"] = 0.2
    with pytest.raises(ManifestError) as caught:
        load_robot_file(write_robot(tmp_path / "a", data))
    text = str(caught.value)
    assert "workspace: unknown field 'pich' (did you mean 'pitch'?)" in text
    assert "workspace: pitch 0.1 m leaves no gap between 0.2 m cubes (use >= 1.2x)" in text


@pytest.mark.parametrize("name", ["\x1b[2Jstacking", "../../etc/passwd", "x" * 500])
def test_a_hostile_task_name_is_refused_before_it_is_shown_or_looked_up(tmp_path, name):
    data = ur5e_data()
    data["workspace"]["task"] = name
    with pytest.raises(ManifestError) as caught:
        load_robot_file(write_robot(tmp_path / "a", data))
    text = str(caught.value)
    assert "workspace.task:" in text and "\x1b" not in text and len(text) < 2000
