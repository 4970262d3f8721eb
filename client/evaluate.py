"""Evaluating a packaged agent in a Gymnasium environment, and recording the result in its manifest.

`evaluate(agent, "Pendulum-v1", episodes=20, seed=0)` runs the package's ONNX policy (an
`agentpkg.load`ed `Agent`, never a training-library model) after checking the env's spaces against
the manifest, episode i reset with seed `seed + i` so a run is reproducible. It reports the mean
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
from agentpkg.client.gym_policy import as_gymnasium_policy
from agentpkg.manifests.errors import AgentpkgError, ConfigError, NotFound, RuntimeFailure
from agentpkg.manifests.manifest import MANIFEST_FILE, Evaluation, load_manifest, parse_manifest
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
    def where(self) -> str:
        return f"{self.env_id} (gymnasium {self.gymnasium_version})"

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data.update(episodes=self.episodes, mean_return=self.mean_return, std_return=self.std_return,
                    mean_length=self.mean_length, success_rate=self.success_rate, where=self.where)
        return data

    def to_evaluation(self) -> Evaluation:
        details = {"env_id": self.env_id, "env_version": self.env_version, "gymnasium": self.gymnasium_version,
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


def make_env(env_id: str, max_steps: int | None = None):
    """`gymnasium.make(env_id)` with its errors as project errors."""
    import gymnasium

    try:
        return gymnasium.make(env_id, max_episode_steps=max_steps) if max_steps else gymnasium.make(env_id)
    except gymnasium.error.DependencyNotInstalled as error:
        raise ConfigError(f"environment {env_id} needs a package that is not installed: {error}") from None
    except gymnasium.error.Error as error:
        raise NotFound(f"environment {env_id}: {error}",
                       hint="Give a registered Gymnasium id such as Pendulum-v1 or CartPole-v1 "
                            "(`python -c \"import gymnasium; gymnasium.pprint_registry()\"` lists them).") from None
    except ImportError as error:
        raise NotFound(f"environment {env_id}: {error}") from None


def environment_of(agent: Agent) -> str | None:
    """The env id the manifest declares (`[environment] id`), if any. The manifest only holds registered
    ids (no `module:Class`, which would import a module named by package data): see `Environment`."""
    declared = agent.manifest.environment
    return declared.id if declared is not None else None


def evaluate(agent: Agent, env_id: str, *, episodes: int = 10, seed: int = 0, max_steps: int | None = None,
             progress: Progress | None = None) -> EvalResult:
    """Runs `episodes` episodes of the agent's packaged policy in `env_id`; episode i is reset with `seed + i`."""
    import gymnasium

    check_bounds(episodes, max_steps, seed)
    env = make_env(env_id, max_steps)
    try:
        policy = as_gymnasium_policy(agent, env)
        limit = max_steps or (env.spec.max_episode_steps if env.spec else None) or DEFAULT_MAX_STEPS
        result = EvalResult(agent.name, agent.version, agent.sha256, agent.policy_sha256,
                            env.spec.id if env.spec else env_id,
                            env.spec.version if env.spec else None, gymnasium.__version__, seed, limit, [], [],
                            date=datetime.now(timezone.utc).isoformat(timespec="seconds"))
        for i in range(episodes):
            total, length, info = _episode(agent, env, policy, seed + i, limit, env_id, i)
            result.returns.append(total)
            result.lengths.append(length)
            success = info.get("is_success", info.get("success"))
            if success is not None:
                result.successes.append(bool(success))
            if progress:
                progress(i + 1, episodes)
        return result
    finally:
        env.close()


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
