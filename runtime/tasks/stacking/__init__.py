"""The stacking / arrange task: three cubes on a 3x3 table, a goal of three cells of a 3x3x3 grid.

Registered as the `stacking` task (`agentpkg.tasks` entry point, `TASK`). It owns the stack's
`[workspace]` table and a trial's schema (`schema`), the trial object (`trial`), the trials' drawing
and reading (`trials`) and the physics world's judge (`judge`); the discrete grid world it shares
with the high level's training (`grid`) and its stack world (`grid_node`, world kind `grid`); the
high level's ports (`high_ports`) and the logic nodes `perception`, `stacking_middle` (`middle`),
`planner` (`planner`, `planner_node`) and `task_sequencer` (`sequencer`: a trial's goals one phase at a
time); a robot file's `[workspace]` (`workspace`). The PyBullet world's physics and grasp assist, which any task
with bodies could use, are `runtime.worlds.pybullet_world` and `runtime.worlds.grasp_assist`.
"""
from __future__ import annotations

from agentpkg.runtime.tasks import TaskInfo
from agentpkg.runtime.tasks.stacking import grid, trials
from agentpkg.runtime.tasks.stacking.schema import TrialSpec, WorkspaceSpec
from agentpkg.runtime.tasks.stacking.trial import Trial
from agentpkg.runtime.tasks.stacking.workspace import RobotWorkspace, Workspace

TASK = TaskInfo(
    name="stacking",
    summary="three cubes from three table cells into three goal cells of a 3x3x3 grid (a tower, a column "
            "of two plus one, or three on the table)",
    workspace=WorkspaceSpec,
    trial_spec=TrialSpec,
    trial_from_dict=Trial.from_dict,
    trials_from_file=trials.trials_from_file,
    trials_from_report=trials.trials_from_report,
    random_trials=trials.random_trials,
    parse_shapes=trials.parse_shapes,
    shapes=grid.SHAPES,
    robot_workspace=RobotWorkspace,
    workspace_from_robot=Workspace.of,
)
