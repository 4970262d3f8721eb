"""The stacking middle level: abstract grid actions -> TCP waypoints and gripper commands.

On each new `action` (one of the grid world's 29) the node applies the grid rules
(`runtime.tasks.stacking.grid.transition`) to its own belief of the grid state, seeded at reset from the
trial, and turns the resulting change into a safe sequence: a move with a horizontal component
lifts to `travel_height`, traverses and descends; a vertical move goes straight; a grasp settles
at the cube, closes and waits; a release settles, opens, waits and lifts a little so the fingers
clear. An action that is a no-op under the grid rules (a move out of the grid, a held cube into
an occupied cell, a grasp with nothing graspable, a release with nothing held) moves nothing and
finishes at once. Each finished step publishes `step_done` (1) once: the high level is
event-driven on it. A waypoint the low level does not reach within `reach_timeout_s` ends the
episode with `EpisodeFailure`.

What it sees keeps it honest (docs/robustness.md): on each new action the belief is first set to
the grid of the cubes it observes (`cube_positions`: a cube pushed into another cell, a grasp
that missed, a cube that slipped out of the fingers, which it then opens them for), so the
action is applied to the state the high level decided on. An empty hand's descents into a cell
aim at the cube observed there, so a cube off its cell centre is still grasped square; the aim is
taken when the descent starts. A carried cube goes to the cell centre. Lost messages cost a little time, not the
episode: a target not reached, and the gripper command during a wait, are sent again every
`resend_s`, and `step_done` again after
`done_resend_s` without a new action (a lost decision or a lost `step_done`).

Heights: the TCP of both grippers sits between the finger pads (models.py), so grasping the cube
at level h puts the TCP at the cube centre (+ `grasp_offset_m`), and a held cube hangs centred on
the TCP; moves while holding aim `carry_offset_m` higher so the held cube is set down onto, not
pushed into, the one below.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.ports import Port
from agentpkg.manifests.problems import Where
from agentpkg.runtime.nodes.base import Episode, EpisodeFailure, Node, NodeContext
from agentpkg.runtime.robots.reach_policy import position_goal_port, tcp_position_port
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.high_ports import ACTION, STEP_DONE
from agentpkg.runtime.tasks.stacking.perception import nearest_cell
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.worlds.pybullet_world import cube_positions_port, gripper_port
from agentpkg.runtime.worlds.scene import params_with_defaults

DEFAULTS = {
    "reach_tolerance_m": 0.01,  # final waypoint of a step (where the gripper acts)
    "via_tolerance_m": 0.02,  # lift and traverse waypoints: only clearance matters there
    "reach_timeout_s": 4.0,
    "settle_s": 0.3,  # dwell at the cube before closing or opening, so the arm has stopped
    "grasp_wait_s": 0.6,
    "release_wait_s": 0.4,
    "grasp_offset_m": 0.0,
    "carry_offset_m": 0.005,
    "release_lift_m": 0.02,  # < cube_size / 2, so the TCP still reads as the same cell
    "align_max_m": 0.03,  # how far past the outer cell centres an aimed descent may go (the target box)
    "held_radius_m": 0.03,  # a cube centre this close to the closed gripper's TCP is held (as perception)
    "resend_s": 0.25,
    "done_resend_s": 3.0,  # > the world's settle time: an unperturbed run never re-sends
}


def _coord(v: float) -> str:
    """0.52 -> '0.52', 0.1 -> '0.10', 0.125 -> '0.125': 2 or 3 decimals, as people write targets."""
    s = f"{v:.3f}"
    return s.removesuffix("0")


def format_point(xyz) -> str:
    return "(" + ", ".join(_coord(float(v)) for v in xyz) + ")"


class StackingMiddle(Node):
    def __init__(self, context: NodeContext):
        super().__init__(context)
        self.params = params_with_defaults(context.name, context.params, DEFAULTS)
        self.workspace = context.workspace or WorkspaceSpec()
        if self.params["release_lift_m"] >= self.workspace.cube_size / 2:
            raise ConfigError(f"{context.name}.params.release_lift_m must stay below half a cube "
                              f"({self.workspace.cube_size / 2:g} m), or the TCP reads as the cell above",
                              where=Where(node=context.name))
        # no robot in these ports: the middle level is the same for every arm (and for the grid world)
        self.inputs = {"action": ACTION.model_copy(update={"role": "observation"}),
                       "tcp_position": Port(**tcp_position_port()),
                       "cube_positions": Port(**cube_positions_port())}
        target = {**position_goal_port(self.target_range()), "role": "observation", "name": "target"}
        self.outputs = {"target": Port(**target), "gripper": Port(**gripper_port()), "step_done": STEP_DONE}
        self.ops: deque = deque()
        self.belief: grid.GridState | None = None

    def target_range(self) -> list[list[float]]:
        """The box every waypoint lies in: the cell centres, from the lowest grasp to travel height."""
        ws, P = self.workspace, self.params
        slack = [P["align_max_m"], P["align_max_m"], 0.0]  # aimed descents: a cube off its cell centre
        lo = np.array(ws.cell_position(0, 0, 0)) + [0, 0, min(P["grasp_offset_m"], P["carry_offset_m"])] - slack
        top = ws.cell_position(2, 2, grid.SIZE - 1)[2] + max(P["grasp_offset_m"], P["carry_offset_m"]) + P["release_lift_m"]
        hi = np.array([*ws.cell_position(2, 2, 0)[:2], max(ws.travel_height, top)]) + slack
        return [[round(float(v), 6) for v in lo], [round(float(v), 6) for v in hi]]

    # ---- geometry --------------------------------------------------------------------------
    def pose(self, cell: grid.Cell, holding: bool) -> np.ndarray:
        offset = self.params["carry_offset_m"] if holding else self.params["grasp_offset_m"]
        return np.array(self.workspace.cell_position(*cell)) + [0.0, 0.0, offset]

    def aimed(self, cell: grid.Cell, holding: bool, dz: float = 0.0) -> np.ndarray:
        """`pose(cell)` + dz; an empty hand's x, y on the cube observed in the cell, if there is one.

        A carried cube goes to the cell centre: aiming it at the cube below would add each placing
        error to the next, and the tower is judged against the goal cell's centre."""
        xyz = self.pose(cell, holding) + [0.0, 0.0, dz]
        if holding or self.cubes_seen is None:
            return xyz
        for cube in self.cubes_seen:
            if nearest_cell(cube, self.workspace) == cell:
                (lx, ly, _), (hx, hy, _) = self.outputs["target"].bounds()
                xyz[:2] = np.clip(cube[:2], (lx, ly), (hx, hy))
                break
        return xyz

    def _move_ops(self, src: np.ndarray, frm: grid.Cell, to: grid.Cell, holding: bool) -> list[tuple]:
        """The ops from the TCP target `src` (at cell `frm`) to cell `to`; the descents are aimed."""
        via, tol = self.params["via_tolerance_m"], self.params["reach_tolerance_m"]
        if frm[:2] == to[:2]:
            return [("aim", to, holding, 0.0, tol)]
        high = self.workspace.travel_height
        dst = self.pose(to, holding)
        ops = [("goto", np.array([*src[:2], high]), via), ("goto", np.array([*dst[:2], high]), tol)]
        # A reach node moves roughly straight in joint space, not in Cartesian space: over a long
        # descent the fingers would wander sideways into the cube they straddle. Stop square above
        # the cell first, one cube higher (that cell is free: stacks are contiguous).
        if dst[2] + self.workspace.cube_size < high - tol:
            ops.append(("aim", to, holding, self.workspace.cube_size, tol))
        return [*ops, ("aim", to, holding, 0.0, tol)]

    def _sync(self, tcp) -> list[tuple]:
        """Sets the belief to the observed grid; the ops to run first (open fingers that lost their cube)."""
        belief, cubes = self.belief, self.cubes_seen
        if cubes is None or tcp is None:
            return []
        held = -1
        if self.gripper >= 0.5:
            distances = np.linalg.norm(cubes - np.asarray(tcp, dtype=float), axis=1)
            nearest = int(np.argmin(distances))
            held = nearest if distances[nearest] <= self.params["held_radius_m"] else -1
        cells = tuple(belief.ee if i == held else nearest_cell(xyz, self.workspace) for i, xyz in enumerate(cubes))
        if (cells, held) != (belief.cubes, belief.held):
            self.belief = grid.GridState(cubes=cells, ee=belief.ee, held=held, goal_cells=belief.goal_cells)
        if held == -1 and self.gripper >= 0.5:
            return [("gripper", 0.0), ("wait", self.params["release_wait_s"])]
        return []

    def _plan(self, action: int) -> list[tuple]:
        """The ops for one grid action, applied to the belief (empty for a grid no-op)."""
        state = self.belief
        nxt, _, _, info = grid.transition(state, action)
        self.belief = nxt
        event, P = info["event"], self.params
        here = ("aim", state.ee, state.held != -1, 0.0, P["reach_tolerance_m"])
        if event == "grasp":
            return [here, ("wait", P["settle_s"]), ("gripper", 1.0), ("wait", P["grasp_wait_s"])]
        if event in ("release", "air_release"):
            # straight up from where it let go, to release_lift_m above the cell's own pose (the carry
            # offset taken off): the TCP must still read as this cell, well away from the boundary
            lift = ("lift", P["release_lift_m"] - P["carry_offset_m"], P["reach_tolerance_m"])
            return [here, ("wait", P["settle_s"]), ("gripper", 0.0), ("wait", P["release_wait_s"]), lift]
        if event == "move":
            return self._move_ops(self.last_target, state.ee, nxt.ee, nxt.held != -1)
        return []

    # ---- node interface --------------------------------------------------------------------
    def reset(self, episode: Episode) -> dict[str, np.ndarray]:
        trial = episode.trial
        self.belief = grid.GridState(cubes=tuple((r, c, 0) for r, c in trial.cubes), ee=grid.HOME, held=-1,
                                     goal_cells=trial.goal_cells)
        home = self.pose(grid.HOME, False)
        self.ops = deque([("goto", home, self.params["reach_tolerance_m"]), ("done",)])
        self.last_target = home
        self.gripper = 0.0
        self.cubes_seen: np.ndarray | None = None
        self._started: float | None = None
        self._sent = self._done_at = 0.0
        self._gripper_wait = False
        return {"target": home.astype(np.float32), "gripper": np.array([0.0], dtype=np.float32)}

    def step(self, t: float, inputs: dict[str, np.ndarray], new: frozenset[str]) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        tcp = inputs.get("tcp_position")
        if "cube_positions" in inputs:
            self.cubes_seen = np.asarray(inputs["cube_positions"], dtype=float).reshape(-1, 3)
        if "action" in new:
            # A new decision replaces whatever is left of the last one (the high level should wait for
            # step_done, but a replan must not leave stale waypoints behind).
            first = self._sync(tcp)
            self.ops = deque([*first, *self._plan(int(np.asarray(inputs["action"]).reshape(-1)[0])), ("done",)])
            self._started = None
        while self.ops:
            op = self.ops[0]
            if self._started is None:
                self._started = self._sent = t
                if op[0] == "aim":  # aimed when it starts: at the cube as it is now
                    op = self.ops[0] = ("goto", self.aimed(op[1], op[2], op[3]), op[4])
                elif op[0] == "lift":
                    op = self.ops[0] = ("goto", self.last_target + [0.0, 0.0, op[1]], op[2])
                if op[0] == "goto":
                    self.last_target = op[1]
                    out["target"] = op[1].astype(np.float32)
                elif op[0] == "gripper":
                    self.gripper = op[1]
                    out["gripper"] = np.array([op[1]], dtype=np.float32)
                # the waits after a gripper command re-send it (the fingers must have been told)
                self._gripper_wait = op[0] == "gripper" or (op[0] == "wait" and self._gripper_wait)
            if op[0] == "goto":
                if tcp is None or np.linalg.norm(np.asarray(tcp, dtype=float) - op[1]) > op[2]:
                    timeout = self.params["reach_timeout_s"]
                    if t - self._started > timeout + 1e-9:
                        raise EpisodeFailure(f"low level did not reach {format_point(op[1])} within {timeout:.1f} s")
                    if t - self._sent >= self.params["resend_s"] - 1e-9:  # the target may have been lost
                        out["target"], self._sent = op[1].astype(np.float32), t
                    return out
            elif op[0] == "wait" and t - self._started < op[1] - 1e-9:
                if self._gripper_wait and t - self._sent >= self.params["resend_s"] - 1e-9:  # it may be lost
                    out["gripper"], self._sent = np.array([self.gripper], dtype=np.float32), t
                return out
            elif op[0] == "done":
                out["step_done"] = np.array([1.0], dtype=np.float32)
                self._done_at = t
            self.ops.popleft()
            self._started = None
        if t - self._done_at >= self.params["done_resend_s"] - 1e-9:  # no decision came: ask again
            out["step_done"], self._done_at = np.array([1.0], dtype=np.float32), t
        return out


def make(context: NodeContext) -> StackingMiddle:
    return StackingMiddle(context)
