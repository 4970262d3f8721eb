"""`as_gymnasium_policy(agent, env)`: an agent as a callable `obs -> action` in a Gymnasium env's own format.

The env's spaces are checked against the manifest first (`client.spaces.check_spaces`, every
mismatch listed); then a `Dict` observation is passed to the ports by key, any other observation to
the agent's one input port, and the action comes back as the action space wants it: an `int` for
`Discrete`, an array of the space's dtype and shape for `Box`, `MultiDiscrete` and `MultiBinary`.

It costs about what `agent.act` costs on arrays given exactly as declared: the spaces are known
once, so each observation is brought to its port's dtype and shape by a converter chosen up front
(a `Discrete` index -> int64 `[1]`, `MultiBinary` / `MultiDiscrete` integers -> the port's float32,
a float64 `Box` value -> a float32 port), which puts it on the policy runner's fast path
(`manifests/policy_runner.py`); a Box observation of the declared dtype passes untouched. A value
the runner refuses is given to `act` again as the env produced it, so the error names what came
from the env, not the conversion (`bench/bench_api.py` measures both against `act`).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from agentpkg.client.agent import Agent
from agentpkg.manifests.errors import InterfaceMismatch

Convert = Callable[[Any], Any]


def check_env_fits(agent: Agent, env: Any, env_name: str | None = None) -> None:
    """Raises InterfaceMismatch listing every way the env's spaces differ from the agent's ports."""
    from agentpkg.client.spaces import check_spaces

    problems = check_spaces(agent.manifest, env.observation_space, env.action_space)
    if problems:
        name = env_name or getattr(getattr(env, "spec", None), "id", None) or type(env).__name__
        raise InterfaceMismatch(
            f"{agent.name} {agent.version} does not fit {name} ({len(problems)} problem"
            f"{'s' if len(problems) != 1 else ''}):", problems=problems,
            hint="Use the environment the agent was exported for (see `agentpkg info`), or export it again "
                 "for this one.")


def as_gymnasium_policy(agent: Agent, env: Any) -> Callable[[Any], Any]:
    """`policy(obs) -> action` for `env` (a `gymnasium.Env`), after checking its spaces fit the agent."""
    import gymnasium.spaces as spaces

    check_env_fits(agent, env)
    act, to_action = agent.act, _action_converter(agent, env.action_space)
    space = env.observation_space
    if isinstance(space, spaces.Dict):
        converters = [(name, _observation_converter(sub, np.dtype(agent.ports[name].dtype)))
                      for name, sub in space.spaces.items()]

        def observe(obs: Any) -> Any:
            return {name: convert(obs[name]) for name, convert in converters}

        def as_given(obs: Any) -> Any:
            return dict(obs)
    else:
        convert = _observation_converter(space, np.dtype(next(iter(agent.ports.values())).dtype))

        def observe(obs: Any) -> Any:
            return convert(obs)

        def as_given(obs: Any) -> Any:
            return obs

    def policy(obs: Any) -> Any:
        try:
            return to_action(act(observe(obs)))
        except InterfaceMismatch:  # refused: again as the env gave it, so the message shows the env's values
            return to_action(act(as_given(obs)))

    policy.__doc__ = f"{agent.name} {agent.version} acting in {getattr(env, 'spec', None) and env.spec.id}"
    return policy


def _observation_converter(space: Any, dtype: np.dtype) -> Convert:
    """One observation of `space` -> an array of the port's dtype and shape, where that is exact; anything
    unexpected (a float for a Discrete, a list) passes as it is, for the runner's checked path to judge."""
    import gymnasium.spaces as spaces

    if isinstance(space, spaces.Discrete):
        def index(x: Any) -> Any:
            return np.array([x], dtype=np.int64) if isinstance(x, (int, np.integer)) else x
        return index
    if dtype.kind != "f":  # an integer port (an image): a cast could wrap a value the checked path refuses
        def same(x: Any) -> Any:
            return x
        return same

    def cast(x: Any) -> Any:  # Box (an env may give float64 for a float32 space), MultiBinary, MultiDiscrete
        if type(x) is not np.ndarray or x.dtype is dtype:
            return x
        if x.dtype.kind in "biu":  # whole numbers: the same cast the checked path makes
            return x.astype(dtype)
        if x.dtype.kind == "f":
            with np.errstate(over="ignore"):  # a float64 past float32's range becomes inf: refused, then re-told
                return x.astype(dtype)
        return x
    return cast


def _action_converter(agent: Agent, space: Any) -> Convert:
    """The runner's action -> what `env.step` takes: an int for Discrete; the space's dtype and shape otherwise
    (nothing to do when the port's already are)."""
    import gymnasium.spaces as spaces

    if isinstance(space, spaces.Discrete):
        start = int(space.start)

        def index(a: np.ndarray) -> Any:
            return start + int(a[0])
        return index
    dtype, shape = space.dtype, tuple(space.shape)
    port = agent.action_port
    if np.dtype(port.dtype) == dtype and tuple(port.shape) == shape:
        def same(a: np.ndarray) -> Any:
            return a
        return same

    def reshaped(a: np.ndarray) -> Any:
        return np.asarray(a, dtype=dtype).reshape(shape)
    return reshaped
