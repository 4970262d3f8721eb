"""The high level's ports, shared by the grid world, perception, the planner node and the DQN agent.

`occupancy` (3 boolean 3x3x3 grids: cubes without the held one, end-effector, goal) in; `action`
(one of 29: grasp, release, 27 moves) out. `step_done` is the flag that triggers a decision.
`goal_cells` is a goal alone (one boolean 3x3x3 grid), as the worlds publish the trial's first goal
and the task sequencer the current phase's; `done` says perception sees that goal built.
"""
from __future__ import annotations

from agentpkg.manifests.ports import Port
from agentpkg.runtime.tasks.stacking.grid import CHANNELS, N_ACTIONS, SIZE, action_labels

# the task's grid: its channels over SIZE x SIZE x SIZE cells (3x3x3)
OCCUPANCY = Port(name="occupancy", role="observation", type="occupancy_grid",
                 shape=[len(CHANNELS), SIZE, SIZE, SIZE], dtype="float32",
                 unit="1", frame="grid", range=(0.0, 1.0), channels=list(CHANNELS),
                 description="[channel, r, c, h]; the held cube shows only as the end-effector")
ACTION = Port(name="action", role="action", type="discrete_action", shape=[1], dtype="int64", unit="1",
              n=N_ACTIONS, labels=action_labels(), range=(0.0, float(N_ACTIONS - 1)),
              description="0 grasp, 1 release, 2 + 9(dr+1) + 3(dc+1) + (dh+1) moves")
STEP_DONE = Port(name="step_done", role="observation", type="flag", shape=[1], dtype="float32", unit="1",
                 range=(0.0, 1.0), description="1 when the last abstract step has been carried out")
GOAL_CELLS = Port(name="goal_cells", role="observation", type="occupancy_grid", shape=[SIZE, SIZE, SIZE],
                  dtype="float32", unit="1", frame="grid", range=(0.0, 1.0),
                  description="[r, c, h]: 1 in each of the goal's three cells")
DONE = Port(name="done", role="observation", type="flag", shape=[1], dtype="float32", unit="1", range=(0.0, 1.0),
            description="1 when the cubes fill the goal cells, nothing is held and the gripper is open")
