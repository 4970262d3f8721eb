"""Loading, checking and running a stack: what `runtime check`, `lock`, `run` and `make demo` share."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from manifests.errors import InterfaceMismatch
from manifests.stack import StackFile, load_stack
from runtime.checks import check_all
from runtime.graph import BuiltStack, build_stack
from runtime.lock import lock_summary, resolve_agents
from runtime.nodes.agent_node import ResolvedAgent


@dataclass
class LoadedStack:
    path: Path
    stack: StackFile
    text: str
    agents: dict[str, ResolvedAgent]
    used_lock: bool
    built: BuiltStack

    @property
    def lock(self) -> dict:
        return lock_summary(self.agents)


def load(stack_path: str | Path, gui: bool = False, use_lock: bool = True) -> LoadedStack:
    path = Path(stack_path)
    stack, text = load_stack(path)
    agents, used_lock = resolve_agents(stack, text, path, use_lock=use_lock)
    return LoadedStack(path, stack, text, agents, used_lock, build_stack(stack, agents, gui=gui))


def check(loaded: LoadedStack) -> None:
    """Raises InterfaceMismatch listing every problem, or returns quietly."""
    problems = check_all(loaded.built)
    if problems:
        raise InterfaceMismatch(
            f"{loaded.path}: {len(problems)} problem{'s' if len(problems) != 1 else ''} found before running:",
            problems=problems, hint="Nothing was started. Fix the stack (or the agents) and check again.")
