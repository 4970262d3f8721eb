"""`camera_aruco`: an RGB-D camera's images -> the cube centres in base_link, as the world's ground truth gives them.

The node acts on each new colour frame (its rate, twice the camera's, only sets how soon it looks): OpenCV's ArUco detector
and square-marker pose solver fused with the aligned depth image (runtime/vision/detect.py), with
the camera file's intrinsics and extrinsics (`params.camera`: a shipped camera's name or a camera
file; `params.calibration` may name another file for the extrinsics only, as `runtime calibrate`
writes them). What it does when it cannot see:

- a cube it has never seen: nothing is published (no `cube_positions` before every cube was seen
  once), so nobody downstream acts on a guess;
- the cube in the hand: when the gripper closes, the cube nearest the TCP within `held_radius_m`
  (seen now, or remembered there) is carried, and is reported at the TCP, seen or hidden, between
  frames too, until the gripper opens (where it was set down) or a sighting shows it away from the
  fingers (a grasp that missed);
- a cube hidden now (the arm in front, its tags edge-on): its last seen centre is kept, and
  `cube_ages` says for how long that centre has not been confirmed. It is confirmed by a sighting,
  and also while the gripper stays open (`gripper_state` under `closed_threshold`): an open
  gripper carries nothing, so a cube the hovering arm hides is where it was last seen. While
  the gripper is closed, a hidden cube within `disturb_radius_m` of the TCP (the fingers or the
  carried cube may touch it: the tower a cube is set down on) ages until it is seen again. Perception wired to `cube_ages`
  withholds the occupancy while any age is over its `max_age_s`, so the high level never decides
  on a grid it has not confirmed (runtime/tasks/stacking/perception.py). A cube pushed while hidden
  (a collision, `runtime perturb`'s push) is the case this cannot see until it is in view again;
- a cube hidden under another (the bottom of a tower shows no top face, and its sides may be edge-on)
  is taken as seen while a cube seen in this frame rests on its remembered place: nothing can have
  moved it without moving the one on top;
- a sighting that jumps more than `max_jump_m` from the last one within a frame's time is
  treated as a misdetection once and accepted if the next frame confirms it.

Its input ports are the camera file's: a colour image of another size (the world's camera is not
this file's), or a depth image wired to `rgb`, is refused by `runtime check` before anything runs.
"""
from __future__ import annotations

import numpy as np

from agentpkg.manifests.errors import ConfigError
from agentpkg.manifests.ports import Port
from agentpkg.manifests.problems import Where
from agentpkg.runtime.nodes.base import Episode, Node, NodeContext
from agentpkg.runtime.robots.reach_policy import tcp_position_port
from agentpkg.runtime.tasks.stacking.schema import WorkspaceSpec
from agentpkg.runtime.worlds.pybullet_world import cube_positions_port, gripper_state_port
from agentpkg.runtime.worlds.scene import CUBE_COLORS, params_with_defaults

DEFAULTS = {
    "camera": "",  # required: the camera's name or file (its intrinsics, its pose in base_link)
    "calibration": "",  # optional: a camera file whose [pose] replaces the camera's (runtime calibrate)
    "max_jump_m": 0.08,
    "closed_threshold": 0.1,  # gripper_state at or over this: the gripper may be carrying a cube (perception's)
    "held_radius_m": 0.03,  # a hidden cube this near the closed gripper's TCP is in the hand (perception's)
    "disturb_radius_m": 0.08,  # hidden cubes this near the closed gripper's TCP may have been touched
}
CUBES = len(CUBE_COLORS)


def cube_ages_port() -> dict:
    return {"name": "cube_ages", "type": "vector", "shape": [CUBES], "dtype": "float32", "unit": "s",
            "range": [0.0, 1e6], "description": "seconds since each cube's position was last confirmed: seen, under "
                                                "a seen cube, or hidden while the gripper stayed open (0: now)"}


class CameraAruco(Node):
    def __init__(self, context: NodeContext):
        super().__init__(context)
        self.params = params_with_defaults(context.name, context.params, DEFAULTS)
        spec = self.params["camera"]
        if not spec or not isinstance(spec, str):
            raise ConfigError(f"{context.name}: camera_aruco needs params.camera, the camera's name or camera file "
                              "(its intrinsics and its pose in base_link)", where=Where(node=context.name),
                              hint="e.g. camera = \"realsense_d435\", the camera the world renders with.")
        from agentpkg.runtime.vision.camera_file import load_camera

        self.camera = load_camera(spec)
        if self.params["calibration"]:
            calibrated = load_camera(str(self.params["calibration"]))
            self.camera = self.camera.moved(calibrated.spec.pose.position, calibrated.spec.pose.look_at)
        self.workspace = context.workspace or WorkspaceSpec()
        self.inputs = {"rgb": Port(**self.camera.colour_port("rgb")), "depth": Port(**self.camera.depth_port("depth")),
                       "gripper_state": Port(**gripper_state_port()), "tcp_position": Port(**tcp_position_port())}
        self.outputs = {"cube_positions": Port(**cube_positions_port()), "cube_ages": Port(**cube_ages_port())}
        self.detector = None
        self._reset_memory()

    def _reset_memory(self) -> None:
        self.seen = np.zeros((CUBES, 3))
        self.when = np.full(CUBES, -np.inf)
        self.disturbed = np.zeros(CUBES, dtype=bool)  # the gripper closed since the cube was last confirmed
        self.held: int | None = None  # the cube the closed gripper carries
        self.doubt: dict[int, np.ndarray] = {}  # a jump not yet confirmed by a second frame

    def reset(self, episode: Episode) -> dict[str, np.ndarray]:
        if self.detector is None:
            from agentpkg.runtime.vision.detect import CubeDetector

            self.detector = CubeDetector(self.camera, self.workspace.cube_size, CUBES)
        self._reset_memory()
        return {}

    def step(self, t: float, inputs: dict[str, np.ndarray], new: frozenset[str]) -> dict[str, np.ndarray]:
        closed = float(np.asarray(inputs.get("gripper_state", [1.0])).reshape(-1)[0]) >= self.params["closed_threshold"]
        tcp = np.asarray(inputs["tcp_position"], dtype=float).reshape(3) if "tcp_position" in inputs else None
        if not closed:
            self.held = None
        if "rgb" not in new:  # between frames only the carried cube moves: with the fingers
            if self.held is None or tcp is None:
                return {}
            self.seen[self.held], self.when[self.held] = tcp, t
            return self._published(t)
        sightings = self.detector.detect(inputs["rgb"], inputs.get("depth"))
        if closed and tcp is not None and self.held is None:
            self.held = self._closed_on(sightings, tcp)
        if closed:  # what the fingers or the carried cube may have touched (all of them, without a TCP)
            near = np.ones(CUBES, dtype=bool) if tcp is None else \
                np.linalg.norm(self.seen - tcp, axis=1) <= self.params["disturb_radius_m"]
            self.disturbed |= near
        for cube, sighting in sightings.items():
            position = sighting.position
            if cube == self.held and tcp is not None:
                if np.linalg.norm(position - tcp) <= self.params["held_radius_m"]:
                    continue  # carried: at the TCP (below)
                self.held = None  # seen away from the fingers: not carried (a grasp that missed)
            elif np.isfinite(self.when[cube]) and np.linalg.norm(position - self.seen[cube]) > self.params["max_jump_m"]:
                earlier = self.doubt.pop(cube, None)
                if earlier is None or np.linalg.norm(position - earlier) > self.params["max_jump_m"]:
                    self.doubt[cube] = position  # one frame is not enough for a jump
                    continue
            self.doubt.pop(cube, None)
            self.seen[cube], self.when[cube], self.disturbed[cube] = position, t, False
        if self.held is not None and tcp is not None:
            self.seen[self.held], self.when[self.held], self.disturbed[self.held] = tcp, t, False
        self._covered(t, set(sightings))
        undisturbed = ~self.disturbed & np.isfinite(self.when)
        self.when[undisturbed] = t  # hidden with the gripper open since: where it was seen
        return self._published(t)

    def _published(self, t: float) -> dict[str, np.ndarray]:
        if not np.all(np.isfinite(self.when)):
            return {}  # a cube never seen: no guess
        return {"cube_positions": self.seen.astype(np.float32),
                "cube_ages": np.maximum(t - self.when, 0.0).astype(np.float32)}

    def _closed_on(self, sightings: dict, tcp: np.ndarray) -> int | None:
        """The cube the gripper has just closed on: the nearest to the TCP, seen now or remembered, within
        held_radius_m; None if none is that near (the fingers closed on nothing)."""
        places = {c: sightings[c].position if c in sightings else self.seen[c]
                  for c in range(CUBES) if c in sightings or np.isfinite(self.when[c])}
        if not places:
            return None
        nearest = min(places, key=lambda c: float(np.linalg.norm(places[c] - tcp)))
        return nearest if np.linalg.norm(places[nearest] - tcp) <= self.params["held_radius_m"] else None

    def _covered(self, t: float, seen_now: set[int]) -> None:
        """A cube unseen now but under one seen now (resting on its remembered place) counts as seen."""
        size = self.workspace.cube_size
        for cube in range(CUBES):
            if cube in seen_now or not np.isfinite(self.when[cube]):
                continue
            for top in seen_now:
                offset = self.seen[top] - self.seen[cube]
                if np.hypot(offset[0], offset[1]) < 0.5 * size and 0.5 * size < offset[2] < 1.5 * size:
                    self.when[cube], self.disturbed[cube] = t, False
                    break


def make(context: NodeContext) -> CameraAruco:
    return CameraAruco(context)
