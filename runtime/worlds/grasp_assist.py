"""The grasp assist of the PyBullet world: a fixed constraint on a cube pinched by both fingers.

Friction does the grasp; the constraint only stops the slow slip that PyBullet's soft contacts let
a held cube have (docs/physics.md, "The grasp"). It knows the robot's fingers and the cubes' bodies,
nothing of the task: the world calls `update` at every publish and `let_go` when the gripper opens.
"""
from __future__ import annotations

from agentpkg.runtime.robots.sim import RobotSim, p


class GraspAssist:
    """Holds at most one cube; `enabled = False` makes every call a no-op (`holding` stays None)."""

    def __init__(self, client: int, sim: RobotSim, cubes: list[int], finger_force: float, enabled: bool):
        self.client = client
        self.sim = sim
        self.cubes = cubes
        self.finger_force = finger_force
        self.enabled = enabled
        self.grasp: tuple[int, int] | None = None  # (cube index, constraint id) while it holds a cube

    @property
    def holding(self) -> int | None:
        """The cube the assist holds, if any."""
        return None if self.grasp is None else self.grasp[0]

    def touching(self, cube: int) -> bool:
        """Whether both fingers are in contact with `cube` now."""
        body, c = self.sim.body, self.client
        return all(p.getContactPoints(body, self.cubes[cube], linkIndexA=f, physicsClientId=c) for f in self.sim.fingers)

    def update(self, closed: bool) -> None:
        """Engages the constraint on a cube pinched by both fingers while the gripper is `closed`; drops
        it as soon as either finger loses contact."""
        if not self.enabled:
            return
        if self.grasp is not None:
            if not closed or not self.touching(self.grasp[0]):
                self.let_go()
            return
        if not closed:
            return
        for i in range(len(self.cubes)):
            if self.touching(i):
                c, body = self.client, self.sim.body
                tcp = p.getLinkState(body, self.sim.tcp_index, computeForwardKinematics=True, physicsClientId=c)
                cube_pos, cube_orn = p.getBasePositionAndOrientation(self.cubes[i], physicsClientId=c)
                inv = p.invertTransform(tcp[4], tcp[5])
                rel_pos, rel_orn = p.multiplyTransforms(*inv, cube_pos, cube_orn)
                cid = p.createConstraint(body, self.sim.tcp_index, self.cubes[i], -1, p.JOINT_FIXED, [0, 0, 0],
                                         rel_pos, [0, 0, 0], rel_orn, physicsClientId=c)
                # About what the pads' friction could hold: it keeps the cube, it cannot lift the table.
                p.changeConstraint(cid, maxForce=2 * self.finger_force, physicsClientId=c)
                self.grasp = (i, cid)
                return

    def let_go(self) -> None:
        if self.grasp is not None:
            p.removeConstraint(self.grasp[1], physicsClientId=self.client)
            self.grasp = None
