"""Loading, checking and running a stack: what `runtime check`, `lock`, `run` and `make demo` share.

`load` refuses a stack with every problem of every stage at once: the stack file's fields, the
agent of every node, the construction (parameters) of every node, then the checks (wiring, port
types, embodiment, rates, triggers, installed archives) on whatever could be built. A stage that
cannot run for a node because an earlier stage failed for it is skipped for that node only, so
the list names causes, not their consequences.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError

from agentpkg.manifests.base import BoundedData, format_validation_error
from agentpkg.manifests.errors import AgentpkgError, InterfaceMismatch, StackError, did_you_mean
from agentpkg.manifests.problems import Problem, Where, counted, problems_of
from agentpkg.manifests.stack import (
    MAX_NODES,
    MAX_WIRES,
    WORLD,
    NodeSpec,
    StackFile,
    Wire,
    WorldSpec,
    load_stack,
    name_problems,
)
from agentpkg.manifests.toml_safe import load_toml_file
from agentpkg.runtime.checks import check_all
from agentpkg.runtime.graph import BuiltStack, build_stack
from agentpkg.runtime.lock import lock_summary, resolve_agents
from agentpkg.runtime.nodes.agent_node import ResolvedAgent

NOTHING_STARTED = "Nothing was started. Fix the stack (or the agents) and check again."


@dataclass
class LoadedStack:
    path: Path
    stack: StackFile
    text: str
    agents: dict[str, ResolvedAgent]
    used_lock: bool
    built: BuiltStack
    certificate_problems: list[Problem] = field(default_factory=list)  # `check` raises them with its own
    pin_problems: list[Problem] = field(default_factory=list)  # the robot description vs the agents' (runtime/pins.py)
    notes: list[str] = field(default_factory=list)  # said, not refused: unpinned agents, accepted changes
    expanded: Any = None  # runtime.composite.expand.Expanded when the stack nests composites
    top_agents: dict[str, ResolvedAgent] = field(default_factory=dict)  # the stack's own nodes' packages (the lock's)

    def relabel(self, problems: list[Problem]) -> list[Problem]:
        return self.expanded.relabel(problems) if self.expanded is not None else problems

    @property
    def lock(self) -> dict:
        """The report's pins: every agent that runs, and each composite they came in (with its kind)."""
        composites = {a.name: {"version": a.version, "sha256": a.sha256, "kind": a.kind}
                      for a in (self.expanded.composites.values() if self.expanded is not None else ())}
        return {**lock_summary(self.agents), **composites}


def load(stack_path: str | Path, gui: bool = False, use_lock: bool = True, registry: str | None = None,
         require_certified: bool = False, require_signed: bool = False) -> LoadedStack:
    """The stack resolved and built; or one error naming every problem found in any stage.

    A single problem is raised as its own error (a missing agent stays `NotFound`); several
    become one `StackError` listing them all. `require_certified` (or the stack's `[requirements]`)
    adds the certificate stage: every agent's certificate, checked (docs/certificates.md).
    """
    path = Path(stack_path)
    stack, text, stack_error, lines = _stack_or_partial(path)
    stack_error, lines = _task_tables(path, stack, stack_error, lines)
    failed: list[tuple[str, AgentpkgError]] = []
    top_agents, used_lock = resolve_agents(stack, text, path, use_lock=use_lock, problems=failed, registry=registry,
                                           require_signed=require_signed)
    resolved = len(failed)
    from agentpkg.runtime.composite.expand import rate_problems

    written, agents, expanded = stack, top_agents, None
    boundary = rate_problems(stack, top_agents)
    if boundary:
        lines = lines + boundary
    elif any(agent.kind == "stack" for agent in top_agents.values()):
        expanded = _expand(stack, top_agents, registry, require_signed, boundary)
        stack, agents = expanded.stack, expanded.agents
        lines = lines + boundary
    built = build_stack(stack, agents, gui=gui, problems=failed) if stack.world is not None else None
    certified = _certificate_stage(stack, agents, registry, require_certified)
    pins = _pin_stage(stack, path, agents, built, used_lock)
    if stack_error is None and not failed and not boundary:
        return LoadedStack(path, stack, text, agents, used_lock, built, certified, pins.problems, pins.notes,
                           expanded, top_agents)
    checked = (check_all(built) if built is not None else []) + certified + pins.problems
    if expanded is not None:
        checked = expanded.relabel(checked)
    if built is not None:
        built.close()
    _refuse(path, written, stack_error, lines, failed, resolved, checked)


def _expand(stack: StackFile, agents: dict[str, ResolvedAgent], registry: str | None, require_signed: bool,
            problems: list[Problem]):
    """The stack with its composite nodes expanded (runtime/composite/expand.py), each composite's
    pinned packages installed exactly as its lock pins them."""
    from agentpkg.client.registry import open_registry
    from agentpkg.runtime.composite.expand import expand

    with open_registry(registry=registry) as opened:
        return expand(stack, agents, lambda requirement, kinds: opened.install(
            requirement, require_signed=require_signed or None, kinds=kinds), problems)


def resolve_all(stack: StackFile, text: str, path: Path, use_lock: bool = True,
                registry: str | None = None, require_signed: bool = False) -> dict[str, ResolvedAgent]:
    """Every agent node's agent (`runtime lock`), or one error naming every node that has none."""
    failed: list[tuple[str, AgentpkgError]] = []
    agents, _ = resolve_agents(stack, text, path, use_lock=use_lock, problems=failed, registry=registry,
                               require_signed=require_signed)
    if failed:
        _refuse(path, stack, None, [], failed, len(failed), [])
    return agents


def _refuse(path: Path, stack: StackFile, stack_error: AgentpkgError | None, lines: list[Problem],
            failed: list[tuple[str, AgentpkgError]], resolved: int, checked: list[Problem]) -> None:
    """Raises the one error: the stack file's lines, then each failed node's (the first `resolved`
    of `failed` are resolution failures, the rest construction failures), then the checks'."""
    seen: set[str] = set()  # one cause (an unknown robot) can fail several nodes: said once
    found = list(lines)
    for index, (node, error) in enumerate(failed):
        if index < resolved:
            where = Where(node=node, field=("nodes", node, "agent"),
                          label=f"nodes.{node}.agent ({stack.nodes[node].agent})")
        elif node == WORLD:
            where = Where(node=node, field=(WORLD,), label=WORLD)
        else:
            where = Where(node=node, field=("nodes", node), label=f"nodes.{node}")
        for raw, shown in _placed(where, error):
            if raw not in seen:
                seen.add(raw)
                found.append(shown)
    errors = ([stack_error] if stack_error else []) + [error for _, error in failed]
    if len(errors) == 1 and not checked and (stack_error is not None or not lines):
        raise errors[0]
    problems = found + checked
    hints = dict.fromkeys([NOTHING_STARTED] + [error.hint for _, error in failed if error.hint])
    raise StackError(f"{path}: {counted(len(problems))} found before running:", problems=problems,
                     hint="\n".join(hints))


def check(loaded: LoadedStack) -> None:
    """Raises InterfaceMismatch listing every problem, or returns quietly."""
    problems = loaded.relabel(check_all(loaded.built)) + loaded.certificate_problems + loaded.pin_problems
    if problems:
        raise InterfaceMismatch(
            f"{loaded.path}: {counted(len(problems))} found before running:",
            problems=problems, hint=NOTHING_STARTED)


def pin_agents(stack: StackFile, agents: dict[str, ResolvedAgent], registry: str | None = None,
               require_signed: bool = False) -> dict[str, ResolvedAgent]:
    """The agents whose robot descriptions a lock pins: the stack's own, and its composites' (expanded)."""
    if not any(agent.kind == "stack" for agent in agents.values()):
        return agents
    problems: list[Problem] = []
    expanded = _expand(stack, agents, registry, require_signed, problems)
    if problems:
        raise StackError(f"stack '{stack.name}': its composites do not fit ({counted(len(problems))}):",
                         problems=problems, hint=NOTHING_STARTED)
    return expanded.agents


def _certificate_stage(stack: StackFile, agents: dict[str, ResolvedAgent], registry: str | None,
                       required: bool) -> list[Problem]:
    """Every certificate problem of the agents that resolved, when the stack or the caller requires them."""
    wanted = getattr(stack, "requirements", None)  # a partial (broken) stack may not have it
    if not agents or not (required or (wanted is not None and wanted.wants_certificates)):
        return []
    from agentpkg.client.certificates import certificate_problems
    from agentpkg.client.registry import open_registry

    try:
        with open_registry(registry=registry) as opened:
            return problems_of(certificate_problems(opened, agents, wanted.certified_min if wanted else None,
                                                    wanted.certified_max if wanted else None))
    except AgentpkgError as error:  # offline, unreachable: the certificates cannot be checked
        return [Problem(Where(label="certificates"), error.message)]


def _pin_stage(stack: StackFile, path: Path, agents: dict[str, ResolvedAgent], built: BuiltStack | None,
               used_lock: bool):
    """The world's robot description against the agents' and the lock's (runtime/pins.py)."""
    from agentpkg.runtime.lock import lock_path, read_lock
    from agentpkg.runtime.pins import PinReport, pin_report

    model = getattr(built.world, "model", None) if built is not None else None
    try:
        return pin_report(stack, path, agents, model, read_lock(lock_path(path)) if used_lock else None)
    except AgentpkgError as error:
        return PinReport(problems=[Problem(Where(node=WORLD, field=("world", "robot"), label=WORLD),
                                           f"the robot description cannot be pinned: {error.message}")])


def lock_pins(stack: StackFile, path: Path, agents: dict[str, ResolvedAgent], repin: bool = False):
    """What `runtime lock` records of the world's robot; its problems refuse the lock (runtime/pins.py).

    The lock being replaced is consulted even when the stack text changed since: a change that
    `--repin` accepted for the same description and agents stays accepted."""
    from agentpkg.runtime.lock import lock_path, read_lock
    from agentpkg.runtime.pins import pin_report
    from agentpkg.runtime.robots.lookup import get_robot

    model = get_robot(stack.world.robot) if stack.world is not None and stack.world.robot else None
    return pin_report(stack, path, agents, model, read_lock(lock_path(path)), repin=repin)


def stack_error_hint(path: Path) -> str:
    return f"Fix the fields above in {path} and try again."  # validate_or_raise's hint, replaced by ours


def _placed(where: Where, error: AgentpkgError) -> list[tuple[Problem, Problem]]:
    """(raw, shown) for each of a node's error's problems (or its message): a problem that names its
    node (`where.node`) is shown as it is, any other is shown under the stage's place for the node."""
    return [(p, p if p.where.node == where.node else Problem(where, p)) for p in error.as_problems()]


# ---- stage 1: the stack file, and what of a broken one can still be checked ------------------------

def _stack_or_partial(path: Path) -> tuple[StackFile, str, AgentpkgError | None, list[Problem]]:
    """(stack, text, None, []) for a valid file; else the usable part of it, the error and its lines.

    A file that cannot be read or parsed at all is raised at once: nothing else can be checked. So
    is one with more nodes or wires than a stack may have (its error says so, in one line): the
    partial stack would otherwise be built, and checked, node by node.
    """
    try:
        stack, text = load_stack(path)
        return stack, text, None, []
    except AgentpkgError as error:
        original = error
    if not path.is_file():
        raise original
    try:
        data, text = load_toml_file(path, "stack file", StackError)
    except AgentpkgError:
        raise original from None
    if _oversized(data.get("nodes"), MAX_NODES) or _oversized(data.get("wires"), MAX_WIRES):
        raise original
    lines, partial = _document_problems(data)
    error = StackError(f"{path}: invalid stack file ({counted(len(lines))}):",
                       problems=lines, hint=stack_error_hint(path))
    return partial, text, error, lines


def _task_tables(path: Path, stack: StackFile, stack_error: AgentpkgError | None,
                 lines: list[Problem]) -> tuple[AgentpkgError | None, list[Problem]]:
    """The stack file's stage with its task's tables (the workspace) checked by the task's own model:
    their problems are the stack file's, beside the fields' (`runtime.tasks.TaskInfo.workspace_of`)."""
    from agentpkg.runtime.tasks import task_of

    try:
        task_of(stack).workspace_of(stack, str(path))
        return stack_error, lines
    except AgentpkgError as error:
        lines = lines + error.as_problems()
    return StackError(f"{path}: invalid stack file ({counted(len(lines))}):", problems=lines,
                      hint=stack_error_hint(path)), lines


def _oversized(value: object, limit: int) -> bool:
    return isinstance(value, (list, dict)) and len(value) > limit


def _document_problems(data: dict[str, Any]) -> tuple[list[Problem], StackFile]:
    """Every problem of a stack document that failed validation, and a stack of its valid parts.

    pydantic stops at an unknown top-level key, and never runs the cross-checks (wire and trigger
    node names) once any field is wrong; both are done here so that nothing is left unsaid.
    """
    known = set(StackFile.model_fields) | {f.alias for f in StackFile.model_fields.values() if f.alias}
    lines = [Problem(Where(field=(str(key),)), f"unknown field '{key}'{did_you_mean(str(key), known)}; "
                     f"allowed: {', '.join(sorted(known))}") for key in data if key not in known]
    document = {key: value for key, value in data.items() if key in known}
    try:
        StackFile.model_validate(document)
    except ValidationError as error:
        lines += format_validation_error(error, document)
    except AgentpkgError as error:
        lines += error.as_problems()
    raw_nodes = document.get("nodes") if isinstance(document.get("nodes"), dict) else {}
    raw_wires = document.get("wires") if isinstance(document.get("wires"), list) else []
    nodes = {name: spec for name, raw in raw_nodes.items()
             if name != WORLD and (spec := _valid(NodeSpec, raw)) is not None}
    wires = [wire for raw in raw_wires if (wire := _valid(Wire, raw)) is not None]
    partial = StackFile.model_construct(
        name=document.get("name") if isinstance(document.get("name"), str) else "stack", description="",
        world=_valid(WorldSpec, document.get("world")),
        workspace=_valid(TypeAdapter(BoundedData), document.get("workspace", {})) or {},
        nodes=nodes, wires=wires, episode=_valid(TypeAdapter(BoundedData), document.get("episode", {})) or {})
    names = [WORLD, *(str(name) for name in raw_nodes)]
    # pydantic skipped StackFile's cross-check if any field was wrong; when it ran, it said these already
    lines += [line for line in _name_problems(partial, names, WORLD in raw_nodes) if line not in lines]
    return lines, partial


def _valid(model, value):
    """`value` validated as `model`, or None; its problems are reported by the whole-file validation."""
    try:
        return model.validate_python(value) if isinstance(model, TypeAdapter) else model.model_validate(value)
    except (ValidationError, AgentpkgError):
        return None


def _name_problems(stack: StackFile, known: list[str], world_named: bool) -> list[Problem]:
    # StackFile's own cross-check (manifests/stack.py), which pydantic skipped
    named = [Problem(Where(node=WORLD, field=("nodes", WORLD)), f"'{WORLD}' is the world's name; give the node "
                     "another name")] if world_named else []
    return named + name_problems(stack.wires, stack.nodes, known)
