"""Small environments of a user's own, for the bring-any-policy tests: importing this module registers them.

They are made by id as `tests.byo_envs:Pixels-v0` (Gymnasium imports the module first), the way a
user's own package is named to `agentpkg export --env` and `agentpkg eval --env`.

- `Pixels-v0`: a 36 x 36 RGB image (uint8, channels last, as a camera gives it) with a red dot to
  steer onto a green one; Discrete(5) moves (stay, up, down, left, right).
- `PixelsMono-v0`: the same as one grey channel (mono8), for frame stacks of images.
- `PixelsDict-v0`: a Dict of the RGB image (`camera`) and the dot's position (`position`).
- `Switches-v0`: a vector observation and a MultiDiscrete action (one choice per switch).
- `Lamps-v0`: a vector observation and a MultiBinary action (each lamp on or off).
- `PointGoal-v0`: a goal-conditioned point (observation, achieved_goal, desired_goal), for HER.
"""
from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

SIDE = 36
MOVES = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])


class Pixels(gymnasium.Env):
    metadata = {"render_fps": 10, "render_modes": ["rgb_array"]}

    def __init__(self, channels: int = 3, render_mode: str | None = None):
        self.channels, self.render_mode = channels, render_mode
        self.observation_space = spaces.Box(0, 255, (SIDE, SIDE, channels), np.uint8)
        self.action_space = spaces.Discrete(5)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.agent, self.target = self.np_random.integers(2, SIDE - 2, size=(2, 2))
        return self._image(), {}

    def _image(self) -> np.ndarray:
        image = np.zeros((SIDE, SIDE, 3), np.uint8)
        (ar, ac), (tr, tc) = self.agent, self.target
        image[tr - 1:tr + 2, tc - 1:tc + 2, 1] = 255
        image[ar - 1:ar + 2, ac - 1:ac + 2, 0] = 255
        return image if self.channels == 3 else image.max(axis=2, keepdims=True)

    def render(self) -> np.ndarray:
        return self._image()

    def step(self, action):
        self.agent = np.clip(self.agent + 2 * MOVES[int(action)], 1, SIDE - 2)
        distance = float(np.abs(self.agent - self.target).sum())
        reached = distance <= 2
        return self._image(), -distance / SIDE, reached, False, {"is_success": reached}


class PixelsAndPosition(Pixels):
    """A Dict observation with an image key: the camera's RGB image and the agent's position (SB3's
    MultiInputPolicy runs NatureCNN on the image and flattens the rest)."""

    def __init__(self, render_mode: str | None = None):
        super().__init__(3, render_mode)
        self.observation_space = spaces.Dict({"camera": spaces.Box(0, 255, (SIDE, SIDE, 3), np.uint8),
                                              "position": spaces.Box(0.0, 1.0, (2,), np.float32)})

    def _image(self):  # the observation: Pixels returns it from reset and step
        return {"camera": Pixels._image(self), "position": (self.agent / SIDE).astype(np.float32)}

    def render(self) -> np.ndarray:
        return Pixels._image(self)


class Switches(gymnasium.Env):
    metadata = {"render_fps": 20, "render_modes": []}

    def __init__(self, binary: bool = False):
        self.observation_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.action_space = spaces.MultiBinary(3) if binary else spaces.MultiDiscrete([3, 2, 4])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.uniform(-1, 1, 4).astype(np.float32), {}

    def step(self, action):
        self.t += 1
        assert self.action_space.contains(np.asarray(action, dtype=self.action_space.dtype)), action
        reward = float(np.asarray(action).sum())
        return self.np_random.uniform(-1, 1, 4).astype(np.float32), reward, False, self.t >= 10, {}


class PointGoal(gymnasium.Env):
    metadata = {"render_fps": 20, "render_modes": []}
    observation_space = spaces.Dict({k: spaces.Box(-1.0, 1.0, (2,), np.float32)
                                     for k in ("observation", "achieved_goal", "desired_goal")})
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.goal = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self._obs(), {}

    def _obs(self):
        return {"observation": self.position.copy(), "achieved_goal": self.position.copy(),
                "desired_goal": self.goal.copy()}

    def compute_reward(self, achieved_goal, desired_goal, info):
        return -(np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1) > 0.1).astype(np.float32)

    def step(self, action):
        self.position = np.clip(self.position + 0.1 * np.asarray(action, np.float32), -1, 1).astype(np.float32)
        reward = float(self.compute_reward(self.position, self.goal, {}))
        return self._obs(), reward, reward == 0.0, False, {"is_success": reward == 0.0}


gymnasium.register("Pixels-v0", entry_point=Pixels, max_episode_steps=40)
gymnasium.register("PixelsMono-v0", entry_point=Pixels, kwargs={"channels": 1}, max_episode_steps=40)
gymnasium.register("PixelsDict-v0", entry_point=PixelsAndPosition, max_episode_steps=40)
gymnasium.register("Switches-v0", entry_point=Switches)
gymnasium.register("Lamps-v0", entry_point=Switches, kwargs={"binary": True})
gymnasium.register("PointGoal-v0", entry_point=PointGoal, max_episode_steps=30)
