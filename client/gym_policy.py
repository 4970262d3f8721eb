"""`as_gymnasium_policy(agent, env)`: an agent as a callable `obs -> action` in a Gymnasium env's own format.

The env's spaces are checked against the manifest first (`client.spaces.check_spaces`, every
mismatch listed); then a `Dict` observation is passed to the ports by key, any other observation to
the agent's one input port, and the action comes back as the action space wants it: an `int` for
`Discrete`, an array of the space's dtype and shape for `Box`, `MultiDiscrete` and `MultiBinary`.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from agentpkg.client.agent import Agent
from agentpkg.manifests.errors import InterfaceMismatch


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
    act = agent.act
    space = env.action_space
    if isinstance(space, spaces.Discrete):
        start = int(space.start)

        def to_action(a: np.ndarray) -> Any:
            return start + int(a[0])
    else:
        dtype, shape = space.dtype, space.shape

        def to_action(a: np.ndarray) -> Any:
            return np.asarray(a, dtype=dtype).reshape(shape)

    if isinstance(env.observation_space, spaces.Dict):
        def policy(obs: Any) -> Any:
            return to_action(act(dict(obs)))
    else:
        def policy(obs: Any) -> Any:
            return to_action(act(obs))
    policy.__doc__ = f"{agent.name} {agent.version} acting in {getattr(env, 'spec', None) and env.spec.id}"
    return policy
