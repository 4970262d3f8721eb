"""The environment an agent acts in: named on a command line, recorded in `[environment]`, made with Gymnasium.

One implementation for `agentpkg init`, `agentpkg export` and `agentpkg eval` (`client.evaluate`).
An environment is named one of three ways, each recorded whole in the manifest's `[environment]`
table (`manifests.manifest.Environment`) so that a later `agentpkg eval` in a fresh process makes
the same one:

| command line | `[environment]` | made by |
|---|---|---|
| `--env Pendulum-v1` | `id = "Pendulum-v1"` | `gymnasium.make(id)` |
| `--env my_envs:Corridor-v0` (gymnasium's syntax) | `id = "Corridor-v0"`, `module = "my_envs"` | `import my_envs` (which registers it), then `gymnasium.make(id)` |
| `--env-entry-point my_envs:Corridor` (registered nowhere) | `id = "Corridor"`, `entry_point = "my_envs:Corridor"` | `gymnasium.make(EnvSpec(id, entry_point))`: calls `my_envs.Corridor()` |

A module is named, never shipped: a package holds no code, and only a module installed where the
command runs (site-packages, PYTHONPATH) can be imported. Every failure (no such module, nothing
registered under the id, a constructor that raises) is a project error naming the environment as
it was given and how to fix it.
"""
from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from agentpkg.manifests.base import validate_or_raise
from agentpkg.manifests.errors import ConfigError, NotFound, RuntimeFailure
from agentpkg.manifests.identifiers import show
from agentpkg.manifests.manifest import ENTRY_POINT_RE, ENV_ID_RE, ENV_TEXT_MAX, MODULE_RE, Environment

if TYPE_CHECKING:
    import gymnasium

_VERSION_RE = re.compile(r"-v(\d+)$")
ENV_HINT = ("Give a registered Gymnasium id (e.g. Pendulum-v1; `python -c \"import gymnasium; "
            "gymnasium.pprint_registry()\"` lists them), MODULE:EnvId for an id a module of yours registers, "
            "or --env-entry-point MODULE:Class for an env registered nowhere.")


@dataclass(frozen=True)
class EnvFacts:
    """What making the environment once tells: the `[environment]` table to record, its spaces and rate."""

    environment: Environment
    observation_space: Any
    action_space: Any
    render_fps: float | None

    @property
    def id(self) -> str:
        return self.environment.id

    @property
    def version(self) -> str | None:
        return self.environment.version


def env_version(env_id: str) -> str | None:
    """`Pendulum-v1` -> "1"; None for an unversioned id."""
    match = _VERSION_RE.search(env_id)
    return match.group(1) if match else None


def describe(environment: Environment) -> str:
    """The environment as a command line names it: `Pendulum-v1`, `my_envs:Corridor-v0`, `my_envs:Corridor`."""
    if environment.entry_point is not None:
        return environment.entry_point
    return f"{environment.module}:{environment.id}" if environment.module else environment.id


def env_options(environment: Environment) -> str:
    """The command-line options that name it: `--env Pendulum-v1`, `--env-entry-point my_envs:Corridor`."""
    if environment.entry_point is not None:
        return f"--env-entry-point {environment.entry_point}"
    return f"--env {describe(environment)}"


def as_table(environment: Environment) -> dict[str, str]:
    """The manifest's `[environment]` table (only the fields that are set)."""
    return environment.model_dump(exclude_none=True)


def environment_option(env: str | None, entry_point: str | None = None) -> Environment | None:
    """`--env ID` / `--env MODULE:ID` / `--env-entry-point MODULE:Class` as an `[environment]`; None for neither."""
    if env is not None and entry_point is not None:
        raise ConfigError(f"--env {show(env)} and --env-entry-point {show(entry_point)} both name the environment: "
                          "give one", hint="--env for a registered id (or MODULE:EnvId), --env-entry-point "
                                           "MODULE:Class for an env registered nowhere.")
    if entry_point is not None:
        if len(entry_point) > ENV_TEXT_MAX or ENTRY_POINT_RE.fullmatch(entry_point) is None:
            raise ConfigError(f"--env-entry-point '{show(entry_point)}' is not MODULE:Class",
                              hint="Name the class by its module as `import` spells it and its name in that module, "
                                   "e.g. --env-entry-point my_envs:Corridor (my_envs.py on PYTHONPATH).")
        return _environment({"id": entry_point.partition(":")[2], "entry_point": entry_point}, "--env-entry-point")
    if env is None:
        return None
    module, colon, env_id = env.partition(":") if ":" in env else ("", "", env)
    if len(env) > ENV_TEXT_MAX:
        raise ConfigError(f"--env '{show(env)}' is longer than {ENV_TEXT_MAX} characters", hint=ENV_HINT)
    if colon and MODULE_RE.fullmatch(module) is None:
        raise ConfigError(f"--env '{show(env)}': '{show(module)}' is not a Python module name (dotted identifiers, "
                          "e.g. my_envs or my_pkg.envs)", hint=ENV_HINT)
    if ENV_ID_RE.match(env_id) is None:
        raise ConfigError(f"--env '{show(env)}': '{show(env_id)}' is not a Gymnasium environment id", hint=ENV_HINT)
    version = env_version(env_id)
    return _environment({"id": env_id, **({"version": version} if version else {}),
                         **({"module": module} if colon else {})}, "--env")


def _environment(data: dict, source: str) -> Environment:
    return validate_or_raise(Environment, data, source, "environment", ConfigError)


def make_env(environment: Environment, max_steps: int | None = None) -> gymnasium.Env:
    """The environment `environment` names, made with gymnasium (importing its module first, if it names one)."""
    import gymnasium
    from gymnasium.envs.registration import EnvSpec

    text = describe(environment)
    options: dict[str, Any] = {"max_episode_steps": max_steps} if max_steps else {}
    if environment.module is not None:
        _import(environment.module, text)
    if environment.entry_point is not None:
        _import(environment.entry_point.partition(":")[0], text)
        target: str | EnvSpec = EnvSpec(id=environment.id, entry_point=environment.entry_point)
    else:
        target = environment.id
    try:
        return gymnasium.make(target, **options)
    except gymnasium.error.DependencyNotInstalled as error:
        raise ConfigError(f"environment {text} needs a package that is not installed: {error}") from None
    except gymnasium.error.Error as error:
        registers = f" (importing {environment.module} did not register it)" if environment.module else ""
        raise NotFound(f"environment {text}: gymnasium cannot make it{registers}: {error}", hint=ENV_HINT) from None
    except AttributeError as error:
        if environment.entry_point is not None and not _has_attribute(environment.entry_point):
            module, _, name = environment.entry_point.partition(":")
            raise NotFound(f"environment {text}: the module {module} has no attribute '{name}'",
                           hint="Give the class's name as the module defines it (--env-entry-point MODULE:Class).") \
                from None
        raise _constructor_failed(text, error) from None
    except Exception as error:  # the env's constructor is third-party code: whatever it raises, say where
        raise _constructor_failed(text, error) from None


def _constructor_failed(text: str, error: Exception) -> RuntimeFailure:
    return RuntimeFailure(f"environment {text}: making it failed: {type(error).__name__}: {error}",
                          hint="The error comes from the environment's own code; run it alone to see where.")


def _has_attribute(entry_point: str) -> bool:
    module, _, name = entry_point.partition(":")
    return hasattr(importlib.import_module(module), name)  # imported already by make_env


def _import(module: str, text: str) -> None:
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as error:
        raise NotFound(f"environment {text}: {error}",
                       hint=f"Install the package that provides {module}, or put the folder holding it on "
                            "PYTHONPATH: a module is named by the manifest or the command line, never shipped in "
                            "a package.") from None
    except Exception as error:  # the module is third-party code: whatever it raises, say where
        raise RuntimeFailure(f"environment {text}: importing {module} failed: {type(error).__name__}: {error}",
                             hint="The error comes from the module's own code; `python -c 'import "
                                  f"{module}'` shows where.") from None


def env_facts(environment: Environment) -> EnvFacts:
    """Makes the environment once to read its spaces and metadata (render_fps), then closes it."""
    env = make_env(environment)
    try:
        fps = env.metadata.get("render_fps")
        made = env.spec.id if env.spec is not None and environment.entry_point is None else environment.id
        recorded = environment if made == environment.id else _environment(
            {**as_table(environment), "id": made, "version": env_version(made)}, describe(environment))
        return EnvFacts(recorded, env.observation_space, env.action_space,
                        float(fps) if isinstance(fps, (int, float)) and not isinstance(fps, bool) and fps > 0
                        else None)
    finally:
        env.close()
