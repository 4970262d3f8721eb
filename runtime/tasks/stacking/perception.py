"""Perception: cube poses, TCP and gripper -> the high level's occupancy grids.

A camera-like node: it sees the cube centres with Gaussian noise (`noise_m`, seeded per episode),
rounds each to the nearest grid cell, and builds the observation with the grid world's own
`build_observation`, so the physics stack shows the high level exactly what training did. The
held-cube convention follows the grid world: a cube the gripper holds (gripper closed past
`closed_threshold` and the cube centre within `held_radius_m` of the TCP) is left out of the
cubes grid and shows only as the end-effector, whose cell comes from the TCP.

Fed by a camera (`camera_aruco`, with `max_age_s` > 0) it also takes `cube_ages`, the seconds
since each cube was last seen, and publishes no occupancy while any cube's is over `max_age_s`: the
high level then takes no decision (a trigger waits for an observation made after it) until every
cube has been seen again, rather than deciding on a cube's remembered place.

The goal channel is the trial's goal, or with `goal_input = true` the goal on its `goal_cells`
input (a task sequencer's, docs/tasks.md "Goal sequences"): then it also outputs `done`, 1 when the
cubes grid equals that goal, nothing is held and the gripper is open.
"""
from __future__ import annotations

import math

import numpy as np

from agentpkg.manifests.ports import Port
from agentpkg.runtime.nodes.base import Episode, EpisodeFailure, Node, NodeContext
from agentpkg.runtime.robots.reach_policy import tcp_position_port
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.high_ports import DONE, GOAL_CELLS, OCCUPANCY
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.worlds.pybullet_world import cube_positions_port, gripper_state_port
from agentpkg.runtime.worlds.scene import params_with_defaults

DEFAULTS = {
    "noise_m": 0.002,  # a good depth camera over a table; cells are 50 mm apart
    "closed_threshold": 0.1,  # measured closure: ~0 open; a 5 cm cube stops the fingers at 0.24 (Panda)
    "held_radius_m": 0.03,
    "goal_input": False,  # the goal from the `goal_cells` input, not the trial; adds the `done` output
    "max_age_s": 0.0,  # > 0: a `cube_ages` input (a camera's), and no occupancy while a cube is unseen longer
}
_DONE, _NOT_DONE = np.ones(1, dtype=np.float32), np.zeros(1, dtype=np.float32)


def nearest_cell(xyz, workspace: WorkspaceSpec) -> grid.Cell:
    """The grid cell whose centre is nearest to a point (base_link), clipped into the grid."""
    x, y, z = (float(v) for v in xyz)
    r = round((x - workspace.center[0]) / workspace.pitch) + 1
    c = round((y - workspace.center[1]) / workspace.pitch) + 1
    h = round(z / workspace.cube_size - 0.5)
    return tuple(int(min(max(v, 0), grid.SIZE - 1)) for v in (r, c, h))  # type: ignore[return-value]


def held_cube(cubes: np.ndarray, tcp: np.ndarray, closure: float, closed_threshold: float, radius: float) -> int:
    """Index of the cube the gripper holds, or -1: gripper closed and the nearest cube at the TCP."""
    if closure < closed_threshold:
        return -1
    distances = np.linalg.norm(cubes - tcp, axis=1)
    nearest = int(np.argmin(distances))
    return nearest if distances[nearest] <= radius else -1


class Perception(Node):
    def __init__(self, context: NodeContext):
        super().__init__(context)
        self.params = params_with_defaults(context.name, context.params, DEFAULTS)
        self.workspace = context.workspace or WorkspaceSpec()
        self.inputs = {"cube_positions": Port(**cube_positions_port()), "tcp_position": Port(**tcp_position_port()),
                       "gripper_state": Port(**gripper_state_port())}
        self.outputs = {"occupancy": OCCUPANCY}
        if self.params["goal_input"]:
            self.inputs["goal_cells"] = GOAL_CELLS
            self.outputs["done"] = DONE
        if self.params["max_age_s"]:
            from agentpkg.runtime.tasks.stacking.camera_aruco import cube_ages_port

            self.inputs["cube_ages"] = Port(**cube_ages_port())
        self.goal_cells: grid.Goal | None = None
        self._goal_seen: bytes | None = None  # the goal_cells message `goal_cells` was read from
        self.rng = np.random.default_rng(0)

    def reset(self, episode: Episode) -> dict[str, np.ndarray]:
        self.goal_cells = None if self.params["goal_input"] else episode.trial.goal_cells
        self._goal_seen = None
        # Its own stream, apart from the world's noise that uses the same episode seed.
        self.rng = np.random.default_rng([episode.seed, 0x7E5C])
        return {}

    def observe(self, cubes: np.ndarray, tcp: np.ndarray, closure: float) -> np.ndarray:
        # Plain floats after the noise (the same numbers as `held_cube` and `nearest_cell` compute on
        # arrays, in the same order): this runs at 10 Hz between physics steps, where numpy's
        # per-call cost on 3x3 numbers was most of the step.
        P = self.params
        cubes = np.asarray(cubes, dtype=float).reshape(-1, 3)
        if P["noise_m"]:
            cubes = cubes + self.rng.normal(0.0, P["noise_m"], cubes.shape)
        rows, tcp = cubes.tolist(), np.asarray(tcp, dtype=float).tolist()
        held = -1
        if closure >= P["closed_threshold"]:
            tx, ty, tz = tcp
            # np.linalg.norm(cubes - tcp, axis=1) sums a row's squares left to right: the same floats
            distances = [math.sqrt(((x - tx) * (x - tx) + (y - ty) * (y - ty)) + (z - tz) * (z - tz))
                         for x, y, z in rows]
            nearest = distances.index(min(distances))  # np.argmin's first minimum
            held = nearest if distances[nearest] <= P["held_radius_m"] else -1
        cell = self._cell
        return grid.build_observation([cell(*xyz) for xyz in rows], cell(*tcp), held, self.goal_cells)

    def _cell(self, x: float, y: float, z: float) -> grid.Cell:
        """`nearest_cell` on three floats."""
        ws, top = self.workspace, grid.SIZE - 1
        r = round((x - ws.center[0]) / ws.pitch) + 1
        c = round((y - ws.center[1]) / ws.pitch) + 1
        h = round(z / ws.cube_size - 0.5)
        return min(max(r, 0), top), min(max(c, 0), top), min(max(h, 0), top)

    def _wired_goal(self, value: np.ndarray) -> None:
        """`goal_cells` from the goal input's grid (read again only when the message differs)."""
        raw = np.asarray(value).tobytes()
        if raw != self._goal_seen:
            try:
                self.goal_cells = grid.goal_of_grid(value)
            except ValueError as error:
                raise EpisodeFailure(f"{self.name}.goal_cells is no goal: {error}") from None
            self._goal_seen = raw

    def step(self, t: float, inputs: dict[str, np.ndarray], new: frozenset[str]) -> dict[str, np.ndarray]:
        if "cube_positions" not in inputs or "tcp_position" not in inputs:
            return {}  # nothing seen yet
        if self.params["max_age_s"] and ("cube_ages" not in inputs
                                         or float(np.max(inputs["cube_ages"])) > self.params["max_age_s"]):
            return {}  # a cube not seen lately: no grid to decide on
        if self.params["goal_input"]:
            if "goal_cells" not in inputs:
                return {}  # no goal yet
            self._wired_goal(inputs["goal_cells"])
        closure = float(np.asarray(inputs.get("gripper_state", [0.0])).reshape(-1)[0])
        occupancy = self.observe(inputs["cube_positions"], inputs["tcp_position"], closure)
        if not self.params["goal_input"]:
            return {"occupancy": occupancy}
        # an open gripper holds nothing (`observe`'s rule), so the cubes channel then shows all three
        done = closure < self.params["closed_threshold"] and bool((occupancy[0] == occupancy[2]).all())
        if done:
            # While its goal stands the high level is shown nothing new, so it takes no decision (a
            # trigger waits for an observation made after it): a policy trained on episodes that end at
            # their goal never learnt what to do there (the arrange DQN, asked on, took a finished tower
            # apart). It decides again once the goal changes.
            return {"done": _DONE}
        return {"occupancy": occupancy, "done": _NOT_DONE}


def make(context: NodeContext) -> Perception:
    return Perception(context)
