"""What the environment gives against what the policy sees: one `Observed` per observation port.

SB3 changes an observation on its way to the policy in two ways a zip does not record:

- `VecTransposeImage` turns a channels-last image (HWC, as environments and cameras give it) into
  the channels-first one its CNN takes (CHW). The zip keeps only the transposed space.
- `VecFrameStack` keeps the last n observations and stacks them along the channel axis of an
  image (the last for HWC, the first for CHW) or the last axis of a vector. The zip keeps only the
  stacked space, with each bound repeated n times in place (np.repeat), which is not the order of
  the stacked data (n whole copies one after another).

An agent's port takes what the environment gives: one frame, channels where the environment has
them. `observed_ports` works that out from the environment's space (`--env`, exact) or from the
model's space with `--frame-stack N` and `--image-layout` (channels last unless told otherwise,
since SB3 transposes every channels-last image it trains on), and says what it assumed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from agentpkg.client.export.base import ExportError
from agentpkg.client.spaces import IMAGE_CHANNELS, OBSERVATION_PORT, image_layout


@dataclass
class Observed:
    """One observation port: the environment's space for it (`port_space`, one frame), the policy's."""

    name: str
    key: str | None  # its Dict key; None for a single observation
    port_space: spaces.Space
    model_space: spaces.Space
    frames: int = 1
    axis: int = 0  # the stacking axis of the port's shape
    transpose: bool = False  # port HWC -> policy CHW

    @property
    def port_shape(self) -> tuple[int, ...]:
        return tuple(int(d) for d in self.port_space.shape or ())

    @property
    def stacked_shape(self) -> list[int]:
        shape = list(self.port_shape)
        shape[self.axis] *= self.frames
        return shape


def _stack_axis(space: spaces.Box) -> int:
    """Where VecFrameStack stacks a space's copies: the first axis of a channels-first image, else the last."""
    from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first

    first = is_image_space(space) and is_image_space_channels_first(space)
    return 0 if first else len(space.shape) - 1


def _unstacked(space: spaces.Box, frames: int, axis: int, what: str) -> spaces.Box:
    """One frame of a VecFrameStack space: every frames-th bound along `axis` (np.repeat wrote each n times)."""
    if space.shape[axis] % frames:
        raise ExportError(f"{what}: {frames} frames do not divide axis {axis} of shape {list(space.shape)}",
                          hint="--frame-stack is the n_stack the model was trained with (VecFrameStack(env, n)).")
    take = np.arange(0, space.shape[axis], frames)
    low, high = (np.take(np.broadcast_to(b, space.shape), take, axis=axis) for b in (space.low, space.high))
    return spaces.Box(low=low, high=high, dtype=space.dtype)


def _transposed_back(space: spaces.Box) -> spaces.Box:
    """A CHW image space as the channels-last environment SB3 transposed it from gave it."""
    low, high = (np.transpose(np.broadcast_to(b, space.shape), (1, 2, 0)) for b in (space.low, space.high))
    return spaces.Box(low=low, high=high, dtype=space.dtype)


def _from_env(name: str, key: str | None, model: spaces.Space, env: spaces.Space, frames: int | None) -> Observed:
    """Compares the environment's space with the model's: equal, transposed, stacked, or both."""
    if not isinstance(model, spaces.Box) or not isinstance(env, spaces.Box) or model.shape == env.shape:
        if frames not in (None, 1) and isinstance(model, spaces.Box) and model.shape == getattr(env, "shape", None):
            raise ExportError(f"{name}: the environment's observation already has the model's shape "
                              f"{list(model.shape)}, so it was not frame-stacked; drop --frame-stack")
        return Observed(name, key, env, model)
    env_shape, model_shape = tuple(env.shape), tuple(model.shape)
    from stable_baselines3.common.preprocessing import is_image_space

    transpose = is_image_space(env) and image_layout(env_shape) == "HWC" and model_shape[1:] == env_shape[:2]
    seen = (model_shape[1], model_shape[2], model_shape[0]) if transpose else model_shape
    axis = _stack_axis(env)
    found = seen[axis] // env_shape[axis] if len(seen) == len(env_shape) and env_shape[axis] else 0
    fits = found >= 1 and seen[axis] == found * env_shape[axis] and all(
        s == e for i, (s, e) in enumerate(zip(seen, env_shape)) if i != axis)
    if not fits and frames is None:
        return Observed(name, key, model, model)  # not a stack: the manifest follows the model, and export warns
    if not fits or (frames is not None and frames != found):
        said = f" and --frame-stack {frames}" if frames is not None else ""
        raise ExportError(f"{name}: the model observes {list(model_shape)}, the environment gives {list(env_shape)}"
                          f"{said}: that is not {'a transposed image or ' if len(env_shape) == 3 else ''}copies of "
                          f"it stacked along axis {axis}",
                          hint="Give --env the environment the model was trained on, with the same wrappers up to "
                               "VecFrameStack (which export declares as a frame history).")
    return Observed(name, key, env, model, frames=found, axis=axis, transpose=transpose)


def _from_model(name: str, key: str | None, model: spaces.Space, frames: int, layout: str | None) -> Observed:
    """The port from the model's space alone: SB3 transposed a channels-last image unless `layout` = CHW."""
    if not isinstance(model, spaces.Box):
        if frames != 1:
            raise ExportError(f"{name}: {model} is not a Box; VecFrameStack stacks Box observations only")
        return Observed(name, key, model, model)
    from stable_baselines3.common.preprocessing import is_image_space

    transpose = is_image_space(model) and layout != "CHW" and model.shape[0] % frames == 0 \
        and (model.shape[0] // frames) in IMAGE_CHANNELS
    seen = _transposed_back(model) if transpose else model
    axis = len(seen.shape) - 1 if transpose else _stack_axis(model) if frames > 1 else 0
    port = _unstacked(seen, frames, axis, name) if frames > 1 else seen
    return Observed(name, key, port, model, frames=frames, axis=axis, transpose=transpose)


def observed_ports(model_space: spaces.Space, env_space: spaces.Space | None, *, frames: int | None = None,
                   layout: str | None = None) -> tuple[list[Observed], list[str]]:
    """(one Observed per observation port, notes on what was assumed), in the ports' order (Dict keys sorted)."""
    if frames is not None and not 1 <= frames <= 64:
        raise ExportError(f"--frame-stack is 1 to 64, not {frames}")
    if isinstance(model_space, spaces.Dict):
        keys = sorted(model_space.spaces)
        if env_space is not None and (not isinstance(env_space, spaces.Dict) or sorted(env_space.spaces) != keys):
            raise ExportError(f"the model observes a Dict of {', '.join(keys)}, the environment {env_space}")
        parts: list[tuple[str, str | None, spaces.Space, spaces.Space | None]] = [
            (str(k), k, model_space.spaces[k], env_space.spaces[k] if env_space is not None else None) for k in keys]
    else:
        parts = [(OBSERVATION_PORT, None, model_space, env_space)]
    observed = [_from_env(n, k, m, e, frames) if e is not None else _from_model(n, k, m, frames or 1, layout)
                for n, k, m, e in parts]
    notes = []
    for o in observed:
        if o.transpose and env_space is None:
            notes.append(f"'{o.name}': the model sees channels-first images {list(o.model_space.shape or ())}; the "
                         f"port takes them channels last, {list(o.port_shape)} (HWC), as SB3's VecTransposeImage was given "
                         "them; --image-layout CHW if the environment gives them channels first")
        if o.frames > 1 and env_space is not None and frames is None:
            notes.append(f"'{o.name}': the model observes {o.frames} stacked copies of the environment's observation "
                         f"(VecFrameStack): declared as the history '{o.name}_history', kept by the agent")
    return observed, notes
