"""Evaluating a packaged agent in a Gymnasium environment, and recording the result in its manifest.

`evaluate(agent, "Pendulum-v1", episodes=20, seed=0)` runs the package's ONNX policy (an
`agentpkg.load`ed `Agent`, never a training-library model) after checking the env's spaces against
the manifest, episode i reset with seed `seed + i` so a run is reproducible. The environment is an
id (`Pendulum-v1`, `my_envs:Corridor-v0`), a manifest's `[environment]` (`environment_of`, made by
client/environments.py, module and entry point included), a `gymnasium.Env`, or a callable that
makes one; anything else is refused saying what it takes. It reports the mean
and std of the return, the mean length and, where the env reports one at the end of an episode
(`info["is_success"]` or `info["success"]`), the success rate. `write_evaluation` appends the
result to an agent folder's `agent.toml` as an `[[evaluation]]` entry, keeping the rest of the file
as the author wrote it.
"""
from __future__ import annotations

import statistics
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import tomli_w

from agentpkg.client.agent import Agent
from agentpkg.client.environments import environment_option, make_env
from agentpkg.client.gym_policy import as_gymnasium_policy
from agentpkg.manifests.errors import AgentpkgError, ConfigError, RuntimeFailure
from agentpkg.manifests.manifest import MANIFEST_FILE, Environment, Evaluation, load_manifest, parse_manifest
from agentpkg.manifests.package_io.files import write_atomic

MAX_EPISODES = 100_000
MAX_STEPS = 1_000_000  # the largest --max-steps accepted
DEFAULT_MAX_STEPS = 10_000  # the cap for an env without a TimeLimit of its own

Progress = Callable[[int, int], None]


@dataclass
class EvalResult:
    agent: str
    version: str
    sha256: str
    policy_sha256: str
    env_id: str
    env_version: int | None
    gymnasium_version: str
    seed: int
    max_steps: int
    returns: list[float]
    lengths: list[int]
    successes: list[bool] = field(default_factory=list)  # only the episodes whose env reported one
    date: str = ""
    env_module: str | None = None  # imported to register env_id (gymnasium's module:EnvId)
    env_entry_point: str | None = None  # module:Class env_id was made from (an env registered nowhere)

    @property
    def episodes(self) -> int:
        return len(self.returns)

    @property
    def mean_return(self) -> float:
        return statistics.fmean(self.returns)

    @property
    def std_return(self) -> float:
        return statistics.pstdev(self.returns)

    @property
    def mean_length(self) -> float:
        return statistics.fmean(self.lengths)

    @property
    def success_rate(self) -> float | None:
        return statistics.fmean(self.successes) if self.successes else None

    @property
    def env(self) -> str:
        """The environment as a command line names it (`Pendulum-v1`, `my_envs:Corridor-v0`, `my_envs:Corridor`)."""
        if self.env_entry_point:
            return self.env_entry_point
        return f"{self.env_module}:{self.env_id}" if self.env_module else self.env_id

    @property
    def where(self) -> str:
        return f"{self.env} (gymnasium {self.gymnasium_version})"

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data.update(episodes=self.episodes, mean_return=self.mean_return, std_return=self.std_return,
                    mean_length=self.mean_length, success_rate=self.success_rate, where=self.where)
        return data

    def to_evaluation(self) -> Evaluation:
        details = {"env_id": self.env_id, "env_module": self.env_module, "env_entry_point": self.env_entry_point,
                   "env_version": self.env_version, "gymnasium": self.gymnasium_version,
                   "seed": self.seed, "seeds": f"{self.seed}..{self.seed + self.episodes - 1} (episode i: seed + i)",
                   "date": self.date, "package_sha256": self.sha256, "policy_sha256": self.policy_sha256,
                   "std_return": round(self.std_return, 6),
                   "mean_length": round(self.mean_length, 3), "max_steps": self.max_steps,
                   "success_rate": self.success_rate, "policy": "packaged ONNX via agentpkg.load"}
        return Evaluation(metric="mean_return", value=round(self.mean_return, 6), episodes=self.episodes,
                          where=self.where, details={k: v for k, v in details.items() if v is not None})


def check_bounds(episodes: int, max_steps: int | None, seed: int = 0) -> None:
    if seed < 0:
        raise ConfigError(f"--seed {seed}: seeds are non-negative integers (episode i uses seed + i)")
    if not 1 <= episodes <= MAX_EPISODES:
        raise ConfigError(f"--episodes {episodes}: give between 1 and {MAX_EPISODES:,} episodes")
    if max_steps is not None and not 1 <= max_steps <= MAX_STEPS:
        raise ConfigError(f"--max-steps {max_steps}: give between 1 and {MAX_STEPS:,} steps per episode")


def environment_of(agent: Agent) -> Environment | None:
    """The environment the manifest declares (`[environment]`: id, and the module or entry point that makes it)."""
    return agent.manifest.environment


EnvLike = str | Environment | Any  # an id, a manifest's [environment], a gymnasium.Env, or a callable making one


def evaluate(agent: Agent, env: EnvLike, *, episodes: int = 10, seed: int = 0, max_steps: int | None = None,
             progress: Progress | None = None) -> EvalResult:
    """Runs `episodes` episodes of the agent's packaged policy in `env`; episode i is reset with `seed + i`.

    `env` is an id (`Pendulum-v1`, `my_envs:Corridor-v0`), an `Environment` (a manifest's), a
    `gymnasium.Env` (used as it is and left open: it is the caller's), or a callable returning one
    (closed at the end)."""
    import gymnasium

    check_bounds(episodes, max_steps, seed)
    made, environment = _opened(env, max_steps)
    try:
        policy = as_gymnasium_policy(agent, made)
        limit = max_steps or (made.spec.max_episode_steps if made.spec else None) or DEFAULT_MAX_STEPS
        env_id = made.spec.id if made.spec else environment.id if environment else type(made).__name__
        result = EvalResult(agent.name, agent.version, agent.sha256, agent.policy_sha256, env_id,
                            made.spec.version if made.spec else None, gymnasium.__version__, seed, limit, [], [],
                            date=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                            env_module=environment.module if environment else None,
                            env_entry_point=environment.entry_point if environment else None)
        text = result.env
        for i in range(episodes):
            total, length, info = _episode(agent, made, policy, seed + i, limit, text, i)
            result.returns.append(total)
            result.lengths.append(length)
            success = info.get("is_success", info.get("success"))
            if success is not None:
                result.successes.append(bool(success))
            if progress:
                progress(i + 1, episodes)
        return result
    finally:
        if not _is_env(env):  # one made here is closed here; the caller's own stays open
            made.close()


def _is_env(value: object) -> bool:
    import gymnasium

    return isinstance(value, gymnasium.Env)


def _opened(env: EnvLike, max_steps: int | None) -> tuple[Any, Environment | None]:
    """(the gymnasium env to run, the `[environment]` it was made from, None for an env object given)."""
    if isinstance(env, str):
        env = environment_option(env)  # a string always names one (or is refused)
    if isinstance(env, Environment):
        return make_env(env, max_steps), env
    if _is_env(env):
        return env, None
    if hasattr(env, "num_envs") and hasattr(env, "step_async"):
        raise ConfigError(f"evaluate() got a vectorized environment ({type(env).__name__}): it runs one env, "
                          "episode by episode, with seeds seed + i",
                          hint="Give one gymnasium.Env (or its id); for a VecEnv, Stable-Baselines3's "
                               "evaluate_policy(agent, vec_env) runs agent.predict (docs/python-api.md).")
    if callable(env):
        try:
            made = env()
        except Exception as error:  # the caller's factory is their code: whatever it raises, say where
            raise RuntimeFailure(f"evaluate(): the callable given as env ({_named(env)}) raised "
                                 f"{type(error).__name__}: {error}") from None
        if _is_env(made):
            return made, None
        raise ConfigError(f"evaluate(): the callable given as env ({_named(env)}) returned a "
                          f"{type(made).__name__}, not a gymnasium.Env", hint=_ENV_TAKES)
    raise ConfigError(f"evaluate() got a {type(env).__name__} as its env", hint=_ENV_TAKES)


_ENV_TAKES = ("Give an environment id ('Pendulum-v1', or 'my_envs:Corridor-v0' to import my_envs first), a "
              "gymnasium.Env, or a callable returning one (e.g. lambda: gymnasium.make('Pendulum-v1')).")


def _named(fn: object) -> str:
    return getattr(fn, "__qualname__", None) or type(fn).__name__


def _episode(agent: Agent, env, policy, seed: int, limit: int, env_id: str, index: int) -> tuple[float, int, dict]:
    agent.reset()
    try:
        obs, info = env.reset(seed=seed)
    except Exception as error:  # third-party code, as in step below
        raise RuntimeFailure(f"{env_id}, episode {index} (seed {seed}): the environment failed to reset: "
                             f"{type(error).__name__}: {error}") from None
    total, length = 0.0, 0
    while length < limit:
        try:
            action = policy(obs)
        except AgentpkgError as error:  # e.g. the env produced a NaN observation
            raise RuntimeFailure(f"{env_id}, episode {index} (seed {seed}), step {length}: {error.message}",
                                 problems=error.problems) from None
        try:
            obs, reward, terminated, truncated, info = env.step(action)
        except Exception as error:  # the env is third-party code: whatever it raises, say where
            raise RuntimeFailure(f"{env_id}, episode {index} (seed {seed}), step {length}: the environment "
                                 f"failed on action {action!r}: {type(error).__name__}: {error}") from None
        total += float(reward)
        length += 1
        if terminated or truncated:
            break
    return total, length, info


def write_evaluation(folder: str | Path, result: EvalResult) -> Path:
    """Appends `result` to the folder's agent.toml as an `[[evaluation]]` entry (atomically; the rest of
    the file, comments included, stays as it was). Returns the manifest's path."""
    path = Path(folder) / MANIFEST_FILE
    before = load_manifest(path)
    entry = result.to_evaluation()
    text = path.read_text(encoding="utf-8")
    appended = text.rstrip("\n") + "\n\n" + tomli_w.dumps({"evaluation": [entry.model_dump(mode="json", exclude_none=True)]})
    try:
        after = parse_manifest(appended, str(path))
        fits = after.model_dump(exclude={"evaluation"}) == before.model_dump(exclude={"evaluation"}) and \
            after.evaluation == [*before.evaluation, entry]
    except AgentpkgError:
        fits = False
    if not fits:  # e.g. an inline `evaluation = [...]` array: rewrite the whole manifest instead
        appended = before.model_copy(update={"evaluation": [*before.evaluation, entry]}).to_toml()
    write_atomic(path, appended.encode())
    return path
