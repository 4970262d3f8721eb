"""The stacking task's judge in a physics world: is every goal cell filled, and is the episode over.

Pure Python on what the world measured at a publish (cube centres in base_link, the gripper's
closure, whether it is commanded closed or holds a cube, the cubes' speeds): no simulator here, so
any world that can say those things can be judged the same way. Success once a cube sits in every
goal cell, the gripper has let go and everything has been still for `settle_s`; failure when a cube
falls off the table or the time runs out (docs/physics.md, "Success"). A trial with a goal sequence
is judged phase by phase: a phase is done as the success above, then the next phase's goal is
judged, and the episode succeeds after the last; a failure names the phase it stopped in
(docs/tasks.md, "Goal sequences").
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

JUDGE_DEFAULTS = {
    "time_limit_s": 120.0,
    "settle_s": 1.0,
    "xy_tolerance_m": 0.015,
    "z_tolerance_m": 0.010,
    "still_speed_m_s": 0.01,
}
OPEN_CLOSURE = 0.1  # measured closure below which the gripper counts as open for the success test
_MATCHINGS = tuple(itertools.permutations(range(3)))  # goal cell i holds cube perm[i]

Verdict = tuple[bool, "str | None"]


def fell_off(xyz_base) -> bool:
    """A cube centre below the table top can only be over the edge (on its way to the floor, or there)."""
    return xyz_base[2] < 0.0


Centres = Sequence[tuple[float, float, float]]


class StackingJudge:
    """One episode's verdict: `observe` at every publish, `status` None until the episode is over.

    `goal_centres`: each goal cell's centre (x, y, z) in base_link; `params` holds `JUDGE_DEFAULTS`'
    names (the world's node params). `then`: the centres of each later phase's goal, and `shapes`
    every phase's goal shape (for the failure reason of a sequence). `phase` is the phase being
    judged (0 first), `in_place` whether the last publish found its goal cells filled."""

    def __init__(self, params: dict, goal_centres: Centres, then: Sequence[Centres] = (),
                 shapes: Sequence[str] = ()):
        self.params = params
        self.phases = [list(goal_centres), *(list(c) for c in then)]
        self.shapes = list(shapes)
        self.phase = 0
        self.goal_centres = self.phases[0]
        self.status: Verdict | None = None
        self.in_place = False
        self._ok_since: float | None = None

    @property
    def last_phase(self) -> bool:
        return self.phase == len(self.phases) - 1

    def observe(self, now: float, cubes, closure: float, closed: bool, holding: bool,
                speeds: Callable[[], list[float]]) -> None:
        """Judges the state at simulated time `now` unless the episode is already over. `speeds` gives
        the cubes' linear speeds (m/s), asked for only when the cubes are in place and let go."""
        if self.status is None:
            self.status = self._verdict(now, cubes, closure, closed, holding, speeds)

    def completing(self, closed: bool) -> bool:
        """The cubes fill the last phase's goal cells and the gripper was told to let go: the settle
        time that ends the episode runs. Never in an earlier phase: the stack decides on after it."""
        return self.status is None and self.in_place is True and not closed and self.last_phase

    def _verdict(self, now, cubes, closure, closed, holding, speeds) -> Verdict | None:
        for i, xyz in enumerate(cubes):
            if fell_off(xyz):
                return self._failed(f"cube {i} fell off the table")
        if self._done(cubes, closure, closed, holding, speeds):
            if self._ok_since is None:
                self._ok_since = now
            if now - self._ok_since >= self.params["settle_s"] - 1e-9:
                if self.last_phase:
                    return True, None
                self.phase += 1  # judged from the next publish on, as if the episode began with it
                self.goal_centres, self.in_place, self._ok_since = self.phases[self.phase], False, None
        else:
            self._ok_since = None
        limit = self.params["time_limit_s"]
        if now >= limit - 1e-9:
            return self._failed(f"episode time limit {limit:g} s")
        return None

    def _failed(self, reason: str) -> Verdict:
        """A failure; in a sequence, said with the phase it stopped in ("phase 2 of 3 (table) not done: ...")."""
        if len(self.phases) == 1:
            return False, reason
        shape = f" ({self.shapes[self.phase]})" if self.phase < len(self.shapes) else ""
        return False, f"phase {self.phase + 1} of {len(self.phases)}{shape} not done: {reason}"

    def cubes_in_place(self, cubes) -> bool:
        """Every goal cell holds its own cube within xy_tolerance_m horizontally and z_tolerance_m
        vertically of its centre (one cube per cell, whatever the tolerances). `cubes`: three (x, y, z)
        in base_link. Plain floats: this runs at every publish, and 9 distances are cheaper in Python
        than numpy's broadcasting of 3x3 arrays."""
        xy, z = self.params["xy_tolerance_m"], self.params["z_tolerance_m"]
        near = []
        for cx, cy, cz in self.goal_centres:
            row = [math.hypot(x - cx, y - cy) <= xy and abs(h - cz) <= z for x, y, h in cubes]
            if not any(row):
                return False  # a goal cell no cube is near: no matching (most publishes end here)
            near.append(row)
        return any(near[0][a] and near[1][b] and near[2][c] for a, b, c in _MATCHINGS)

    def _done(self, cubes, closure, closed, holding, speeds) -> bool:
        self.in_place = self.cubes_in_place(cubes)
        if not self.in_place:
            return False
        if closed or holding or closure > OPEN_CLOSURE:
            return False
        return max(speeds()) < self.params["still_speed_m_s"]
