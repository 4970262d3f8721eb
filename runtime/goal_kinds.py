"""The goal kinds a stack can solve: what `runtime run --episodes` draws, and which trials are refused.

A high-level agent declares the goal kinds it solves (`goal_kinds` in its manifest: tower, column,
table; `manifests/goals.py`). A stack solves the kinds that every agent in it that declares any
solves; agents from before the field (no declaration) and logic nodes (the planner solves every
kind) do not narrow it. `runtime run --episodes N` draws only those kinds unless `--shapes` names
others, and `--shapes`, `--trials` and `--from-report` outside them are refused before anything
moves, naming the node, the agent and the kind (`runtime check --trials` says the same).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from agentpkg.manifests.errors import ConfigError, InterfaceMismatch
from agentpkg.manifests.goals import GOAL_KINDS
from agentpkg.manifests.problems import Problem, Where

if TYPE_CHECKING:
    from agentpkg.runtime.nodes.agent_node import ResolvedAgent
    from agentpkg.runtime.tasks.stacking.trial import Trial

FIX = ("or use a high level whose manifest declares those kinds (`agentpkg info NAME` shows its goal kinds; "
       "high_arrange solves tower, column and table goals).")


@dataclass(frozen=True)
class Declared:
    """One agent node's declared goal kinds."""

    node: str
    agent: str
    version: str
    kinds: tuple[str, ...]

    def says(self) -> str:
        return f"{self.node} ({self.agent} {self.version}) solves {_kinds(self.kinds)} goals only"


def declarations(agents: dict[str, ResolvedAgent]) -> list[Declared]:
    """The nodes whose agent declares goal kinds, in stack order."""
    found = []
    for node, agent in agents.items():
        kinds = agent.manifest.goal_kinds
        if kinds is not None:
            found.append(Declared(node, agent.name, agent.version, tuple(kinds)))
    return found


def solvable(declared: list[Declared]) -> tuple[str, ...]:
    """The goal kinds every declaring agent solves (every kind when none declares)."""
    return tuple(kind for kind in GOAL_KINDS if all(kind in d.kinds for d in declared))


def _kinds(kinds) -> str:
    return ", ".join(kinds) if len(kinds) < 3 else ", ".join(kinds[:-1]) + " and " + kinds[-1]


def _refusers(kind: str, declared: list[Declared]) -> list[Declared]:
    return [d for d in declared if kind not in d.kinds]


def check_shapes(shapes: tuple[str, ...], declared: list[Declared]) -> None:
    """`--shapes` names only kinds the stack solves (in every phase of a sequence, `tower>table>back`);
    else one ConfigError naming agent and kind."""
    from agentpkg.runtime.tasks.stacking.trials import phase_shapes

    kinds = dict.fromkeys(kind for entry in shapes for kind in phase_shapes(entry))
    problems = [f"--shapes {kind}: {d.says()} (goal_kinds in its manifest)"
                for kind in kinds for d in _refusers(kind, declared)]
    if problems:
        raise ConfigError("--shapes names goal kinds the stack's high level does not solve:", problems=problems,
                          hint=f"Leave --shapes out to draw {_kinds(solvable(declared))} goals, " + FIX)


def trial_problems(trials: list[Trial], declared: list[Declared]) -> list[Problem]:
    """One line per trial goal (any phase's) whose goal kind a declaring agent does not solve."""
    problems = []
    for i, trial in enumerate(trials):
        for goal, shape in zip(trial.goals, trial.shapes):
            for d in _refusers(shape, declared):
                cells = " ".join(str(list(c)) for c in goal)
                problems.append(Problem(Where(field=("trial", i), node=d.node, label=f"trial[{i}]"),
                                        f"a {shape} goal ({cells}), but {d.says()} (goal_kinds in its manifest)"))
    return problems


def check_trials(trials: list[Trial], agents: dict[str, ResolvedAgent], source: str) -> None:
    """Refuses trials of goal kinds the stack does not solve, every one at once (InterfaceMismatch)."""
    declared = declarations(agents)
    problems = trial_problems(trials, declared)
    if problems:
        raise InterfaceMismatch(f"{source}: {len(problems)} trial{'s' if len(problems) != 1 else ''} of goal kinds "
                                "the stack's high level does not solve:", problems=problems,
                                hint=f"Nothing was started. Keep to {_kinds(solvable(declared))} goals, " + FIX)
