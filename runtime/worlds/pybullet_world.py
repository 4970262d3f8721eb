"""The physics world: PyBullet with a table, three 5 cm cubes and the stack's robot (a robot file with a gripper).

One PyBullet client per world, opened at the first `reset` (building the node only declares its
ports, which `runtime check` reads). Each `step` is one physics tick at `physics_hz`; the robot
state is read and published only every physics_hz / sensor_hz ticks, because reading it at
240 Hz would cost more than the physics (the benchmark wants the full stack within 1.25x of bare
stepping). This module is the physics only (robot, scene, stepping, what is published): the grasp
assist is `runtime.worlds.grasp_assist.GraspAssist`, and `status()` is the stacking task's judge
(`runtime.tasks.stacking.judge.StackingJudge`) fed at every publish. docs/physics.md describes the
scene and the grasp.
"""
from __future__ import annotations

import functools

import numpy as np

from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.ports import Port
from agentpkg.manifests.problems import Where
from agentpkg.runtime.nodes.base import Episode, Layout, NodeContext, WorldNode
from agentpkg.runtime.registry_nodes import WorldInfo
from agentpkg.runtime.robots.ik_solver import solve_ik
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.robots.models import RobotModel
from agentpkg.runtime.robots.reach_policy import action_port, reach_ports
from agentpkg.runtime.robots.sim import RobotSim, connect, p  # pybullet without its build-time banner on stdout
from agentpkg.runtime.tasks.stacking import grid
from agentpkg.runtime.tasks.stacking.high_ports import GOAL_CELLS
from agentpkg.runtime.tasks.stacking.judge import JUDGE_DEFAULTS, StackingJudge
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.worlds import scene
from agentpkg.runtime.worlds.grasp_assist import GraspAssist

DEFAULTS = {
    "sensor_hz": 40.0,
    "cube_mass": 0.0,  # 0: from the size and a hardwood density (87.5 g for 5 cm)
    "cube_friction": scene.CUBE_FRICTION,
    "cube_jitter_m": 0.0,  # uniform xy offset of each cube from its cell centre, seeded per episode
    **JUDGE_DEFAULTS,  # time_limit_s, settle_s and the success test's tolerances
    "grasp_assist": True,
    "state_noise": 0.0,  # Gaussian std added to joint positions (rad) and velocities (rad/s)
    "frame_width": 200,
    "frame_height": 150,
    # Load the robot's visual meshes into the physics client (slow: ~85% of the Panda's load time) and
    # take frames from them; by default frames come from a low-polygon Mirror and physics loads none.
    "visual_meshes": False,
    # An RGB-D camera (a shipped camera's name or a camera file, runtime/vision/camera_file.py): the world then
    # renders and publishes camera_rgb and camera_depth at the camera's rate_hz; "" for none
    "camera": "",
}
ROBOT_STATE = ("joint_positions", "joint_velocities", "tcp_position", "tcp_z_axis", "dt")


def gripper_port() -> dict:
    return {"name": "gripper", "type": "gripper_command", "shape": [1], "dtype": "float32", "unit": "1",
            "range": [0.0, 1.0], "description": "0 = open, 1 = closed; >= 0.5 closes"}


def cube_positions_port() -> dict:
    return {"name": "cube_positions", "type": "vector", "shape": [3, 3], "dtype": "float32", "unit": "m",
            "frame": "base_link", "range": [-2.0, 2.0],
            "description": "cube centres, one row per cube (0, 1, 2), columns x, y, z"}


def gripper_state_port() -> dict:
    return {**gripper_port(), "name": "gripper_state",
            "description": "measured closure from the finger joints: 0 open .. 1 fully closed"}


@functools.lru_cache(maxsize=32)
def home_configuration(model: RobotModel, home: tuple[float, float, float]) -> tuple[float, ...]:
    """Gripper-down joints with the TCP at travel height above the home cell, from the ready pose.

    A robot file's ready pose may put the TCP elsewhere (the Panda's at x = 0.31 m); starting above
    the home cell lets the middle level's first move be a plain descent. Cached per model (models
    are compared by identity, and `get_robot` gives one per robot file).
    """
    q, err, _ = solve_ik(model, np.array(home), model.ready, iterations=200, tol=1e-6)
    if err > 1e-3:  # unreachable home: fall back to the ready pose rather than a bad one
        return tuple(float(v) for v in model.ready)
    return tuple(float(v) for v in q)


class PyBulletWorld(WorldNode):
    def __init__(self, context: NodeContext):
        super().__init__(context)
        if not context.robot:
            raise ConfigError(f"{context.name}: a PyBullet world needs a robot (robot = a robot name or a "
                              "robot.toml path; `runtime robot list` shows the names)", where=Where(node=context.name))
        self.model: RobotModel = get_robot(context.robot)
        if not self.model.has_gripper:
            raise ConfigError(
                f"{context.name}: the robot '{self.model.name}' has no gripper ({self.model.source} has no "
                "[gripper] table), and the PyBullet world is the stacking scene: its grasp needs one",
                hint="Add a [gripper] table to the robot file (docs/robots.md); a robot without a gripper is for "
                     "reach only (`runtime reach`).", where=Where(node=context.name))
        self.workspace = context.workspace or WorkspaceSpec()
        self.params = scene.params_with_defaults(context.name, context.params, DEFAULTS)
        if not 0 < self.params["sensor_hz"] <= context.physics_hz:
            raise ConfigError(f"{context.name}.params.sensor_hz must be in (0, physics_hz = {context.physics_hz:g}], "
                              f"not {self.params['sensor_hz']}", where=Where(node=context.name))
        self.every = max(1, round(context.physics_hz / self.params["sensor_hz"]))
        self.dt = self.every / context.physics_hz
        ports = {d["name"]: d for d in reach_ports(self.model)}
        self.outputs = {n: Port(**ports[n]) for n in ROBOT_STATE}
        self.outputs["cube_positions"] = Port(**cube_positions_port())
        self.outputs["gripper_state"] = Port(**gripper_state_port())
        self._layout = Layout({name: tuple(port.shape) for name, port in self.outputs.items()})
        # published once, at reset (the trial's first goal): outside the packed buffer every publish sends
        self.outputs["goal_cells"] = GOAL_CELLS
        self.camera = self._camera_model()
        self.camera_every = 0  # physics ticks per camera frame; 0: no camera
        if self.camera is not None:
            self.outputs["camera_rgb"] = Port(**self.camera.colour_port("camera_rgb"))
            self.outputs["camera_depth"] = Port(**self.camera.depth_port("camera_depth"))
            self.camera_every = max(self.every, round(context.physics_hz / self.camera.rate_hz / self.every) * self.every)
        self.rig = None  # runtime.vision.render.CameraRig, made at the first reset
        # What a camera perturbation (runtime.perturb) sets before each reset: the light and image noise
        # (runtime.vision.render.Look), and the camera as mounted (a CameraModel off its file's pose, while
        # the camera node keeps the file's); None: the plain lab and the camera where its file says
        self.look = None
        self.mounted = None
        self.inputs = {"joint_velocity_targets": Port(**action_port(self.model)), "gripper": Port(**gripper_port())}
        self.client: int | None = None
        self.sim: RobotSim | None = None
        self.episode: Episode | None = None
        self.judge: StackingJudge | None = None
        self.assist: GraspAssist | None = None
        self._mirror: scene.Mirror | None = None
        self.push = None  # runtime.perturb.Push, called at the sensor rate when a run pushes a cube

    def _camera_model(self):
        spec = self.params["camera"]
        if not spec:
            return None
        if not isinstance(spec, str):
            raise ConfigError(f"{self.context.name}.params.camera is a camera's name or a camera file's path, not "
                              f"{spec!r}", where=Where(node=self.context.name))
        from agentpkg.runtime.vision.camera_file import load_camera

        return load_camera(spec)

    # ---- lifecycle -------------------------------------------------------------------------
    def _build(self) -> None:
        """(Re)creates the scene from scratch, so every episode starts from the same solver state."""
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1.0 / self.context.physics_hz, physicsClientId=c)
        frames = scene.Frames(self.model.base_position, self.model.base_orientation)
        self.frames = frames
        self.table = scene.build_table(c, frames)
        size = self.workspace.cube_size
        mass = self.params["cube_mass"] or scene.cube_mass(size)
        self.cubes = scene.build_cubes(c, size, mass, self.params["cube_friction"])
        # Visual meshes only where someone looks at this client (the GUI): pictures come from a Mirror.
        self.sim = RobotSim(self.model, client=c, visuals="full" if self._own_frames else "none")
        for j in self.sim.fingers:
            p.changeDynamics(self.sim.body, j, lateralFriction=scene.FINGER_FRICTION, physicsClientId=c)
        # Both grippers are mechanically coupled (PyBullet ignores <mimic>): without the gear the two
        # force-limited finger motors let a held cube slide sideways between them under inertia.
        for a, b in zip(self.sim.fingers, self.sim.fingers[1:2]):  # a two-finger gripper (the usual kind)
            gear = p.createConstraint(self.sim.body, a, self.sim.body, b, p.JOINT_GEAR,
                                      [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=c)
            p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=5 * self.model.finger_force, physicsClientId=c)
        self._camera = scene.camera_matrices(self.params["frame_width"], self.params["frame_height"], frames)

    def reset(self, episode: Episode) -> dict[str, np.ndarray]:
        if self.client is None:
            self.client = connect(p.GUI if self.context.gui else p.DIRECT)
        self._build()
        self.episode = episode
        self.rng = np.random.default_rng(episode.seed)
        jitter = self.params["cube_jitter_m"]
        for body, (r, c) in zip(self.cubes, episode.trial.cubes):
            x, y, z = self.workspace.cell_position(r, c, 0)
            dx, dy = self.rng.uniform(-jitter, jitter, 2) if jitter else (0.0, 0.0)
            p.resetBasePositionAndOrientation(body, self.frames.to_world((x + dx, y + dy, z)), self.frames.base[1],
                                              physicsClientId=self.client)
        x, y, _ = self.workspace.cell_position(1, 1, 2)
        home = home_configuration(self.model, (x, y, self.workspace.travel_height))
        self.sim.reset(np.array(home), gripper_open=True)
        # What every publish reads and judges against, computed once per episode (plain floats: the
        # publish runs at the sensor rate between physics steps, where numpy's small-array calls cost most)
        self._joint_ids = self.sim.arm + self.sim.fingers
        centres = [[tuple(float(v) for v in self.workspace.cell_position(*cell)) for cell in goal]
                   for goal in episode.trial.goals]
        self.judge = StackingJudge(self.params, centres[0], centres[1:], episode.trial.shapes)
        self.assist = GraspAssist(self.client, self.sim, self.cubes, self.model.finger_force, self.params["grasp_assist"])
        self.ticks = 0
        self.closed = False
        first = {**self._publish(), "goal_cells": grid.goal_grid(episode.trial.goal_cells)}
        if self.camera is not None:
            from agentpkg.runtime.vision.render import CameraRig, Look

            if self.rig is None:
                self.rig = CameraRig(self.model, self.workspace.cube_size, self.camera)
            self.rig.look = self.look or Look()
            self.rig.aim(self.mounted or self.camera)
            self.rig.seed(episode.seed)
            first.update(self._camera_frame())
        return first

    def _camera_frame(self) -> dict[str, np.ndarray]:
        rgb, depth = self.rig.render(self.pose())
        return {"camera_rgb": rgb, "camera_depth": depth}

    def close(self) -> None:
        if self._mirror is not None:
            self._mirror.close()
            self._mirror = None
        if self.rig is not None:
            self.rig.close()
            self.rig = None
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    # ---- the tick --------------------------------------------------------------------------
    def step(self, t: float, inputs: dict[str, np.ndarray], new: frozenset[str]) -> dict[str, np.ndarray]:
        return self.advance(0, self.context.physics_hz, inputs, new, 1)[1]

    def advance(self, tick: int, hz: float, inputs: dict[str, np.ndarray], new: frozenset[str],
                ticks: int) -> tuple[int, dict[str, np.ndarray]]:
        """`step` up to `ticks` times on the same commands, stopping at the first tick that publishes
        (the judging happens there too): a run of quiet ticks without a Python round trip per tick."""
        if "joint_velocity_targets" in new:
            self.sim.set_joint_velocity_targets(inputs["joint_velocity_targets"])
        if "gripper" in new:
            closed = bool(inputs["gripper"][0] >= 0.5)
            if closed != self.closed:
                self.closed = closed
                self.sim.set_gripper(not closed)
                if not closed:
                    self.assist.let_go()
        c, every = self.client, self.every
        for done in range(1, ticks + 1):
            p.stepSimulation(physicsClientId=c)
            self.ticks += 1
            if self.ticks % every == 0:
                if self.push is not None:
                    self.push(self)
                if self.camera_every and self.ticks % self.camera_every == 0:
                    return done, {**self._publish(), **self._camera_frame()}
                return done, self._publish()
        return ticks, {}

    @property
    def time(self) -> float:
        return self.ticks / self.context.physics_hz

    def _publish(self) -> dict[str, np.ndarray]:
        c, m = self.client, self.model
        dof = m.dof
        states = p.getJointStates(self.sim.body, self._joint_ids, physicsClientId=c)
        q = [s[0] for s in states[:dof]]
        qd = [s[1] for s in states[:dof]]
        noise = self.params["state_noise"]
        if noise:
            q = (np.array(q) + self.rng.normal(0.0, noise, dof)).tolist()
            qd = (np.array(qd) + self.rng.normal(0.0, noise, dof)).tolist()
        mean = sum(s[0] for s in states[dof:]) / len(self.sim.fingers)
        closure = min(1.0, max(0.0, (m.finger_open - mean) / (m.finger_open - m.finger_closed)))
        tcp, z_axis = self.sim.tcp_position_and_z()
        to_base = self.frames.to_base
        cubes = [to_base(p.getBasePositionAndOrientation(b, physicsClientId=c)[0]) for b in self.cubes]
        self.assist.update(self.closed)
        self.judge.observe(self.time, cubes, closure, self.closed, self.assist.grasp is not None, self._cube_speeds)
        # One float32 buffer per publish, the ports its views (in `outputs` order): one conversion and
        # one range check (runtime.nodes.base.Packed); a new buffer each time, since a node may keep
        # what it read.
        buffer = np.array([*q, *qd, *tcp, *z_axis, self.dt, *cubes[0], *cubes[1], *cubes[2], closure],
                          dtype=np.float32)
        return self._layout.pack(buffer)

    def _cube_speeds(self) -> list[float]:
        return [np.linalg.norm(p.getBaseVelocity(b, physicsClientId=self.client)[0]) for b in self.cubes]

    @property
    def holding(self) -> int | None:
        """The cube the grasp assist holds, if any (None without the assist)."""
        return None if self.assist is None else self.assist.holding

    # ---- the task's verdict ----------------------------------------------------------------
    def status(self) -> tuple[bool, str | None] | None:
        return None if self.judge is None else self.judge.status

    def completing(self) -> bool:
        """The cubes fill the goal cells and the gripper was told to let go: no more decisions
        while the settle time runs (the episode ends here in the grid world too)."""
        return self.judge is not None and self.judge.completing(self.closed)

    @property
    def _in_place(self) -> bool:
        """Whether the last publish found every goal cell filled (the judge's `in_place`)."""
        return self.judge is not None and self.judge.in_place

    def pose(self) -> scene.Pose:
        """What a picture needs: every robot joint's position and each cube's pose (world frame)."""
        c, body = self.client, self.sim.body
        q = [s[0] for s in p.getJointStates(body, range(p.getNumJoints(body, physicsClientId=c)), physicsClientId=c)]
        return q, [p.getBasePositionAndOrientation(b, physicsClientId=c) for b in self.cubes]

    @property
    def _own_frames(self) -> bool:
        return self.context.gui or self.params["visual_meshes"]

    def mirror_spec(self) -> tuple | None:
        """`scene.Mirror`'s arguments for pictures of this world drawn apart from it (the GIF recorder
        draws them after the run, from recorded poses), or None when it draws its own (GUI, visual meshes)."""
        if self._own_frames:
            return None
        return self.model, self.workspace.cube_size, self.params["frame_width"], self.params["frame_height"]

    def frame(self) -> np.ndarray | None:
        if self.client is None:
            return None
        if self._own_frames:
            return scene.render(self.client, self.params["frame_width"], self.params["frame_height"], *self._camera,
                                gui=self.context.gui)
        if self._mirror is None:
            self._mirror = scene.Mirror(*self.mirror_spec())
        return self._mirror.render(self.pose())


def make(context: NodeContext) -> PyBulletWorld:
    return PyBulletWorld(context)


# a drop, a cube's mass and friction, a push: runtime.perturb applies them to this world's bodies; the
# camera's light, image noise and mounting to its camera (a world with one)
WORLD = WorldInfo(make, perturbations=frozenset({"drop", "cube_mass", "cube_friction", "push", "light",
                                                 "light_elevation_deg", "image_noise", "camera_offset_mm",
                                                 "camera_tilt_deg"}))
