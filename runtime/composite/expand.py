"""Expanding composites: a stack node whose package is a stack becomes that stack's nodes.

`agent = "panda_stacker@^1"` on node `stacker` resolves to a composite (kind "stack"). Before
anything is built, `expand` replaces the node by the composite's own nodes, named with the node's
name as a prefix (`stacker-high`, `stacker-low`), with their rates, triggers and parameters as the
composite wrote them, each agent pinned exactly as the composite's lock pins it (version and
sha256, checked at install). The composite's wires between its nodes are kept; its wires to the
world are its stand-alone harness and are dropped: the embedding stack's wires to `stacker.X`
take their place, through the exposed port X (an input fans out to every inner port it feeds).
Nesting is recursive (a composite of composites), and a composite that contains itself is refused.

What is wrong at the boundary is said from the embedding stack's side, naming both sides: a wire
to a port the composite does not expose, an output used as an input, an exposed input left
unwired, a workspace or task that differs from the composite's. The checks of the expanded stack
(wiring, types, rates, embodiment) then run as for any stack; `relabel` says which of their
problems are about a wire across a boundary, and names the wire as the embedding stack wrote it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from pydantic import ValidationError

from agentpkg.manifests.composite import MAX_NESTING, CompositeManifest, installed_files
from agentpkg.manifests.composite_verify import verify_composite
from agentpkg.manifests.errors import AgentpkgError, did_you_mean
from agentpkg.manifests.identifiers import check_node_name
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.stack import MAX_NODES, MAX_WIRES, WORLD, NodeSpec, StackFile, Wire
from agentpkg.runtime.nodes.agent_node import ResolvedAgent

SEPARATOR = "-"  # between a composite node's name and its inner nodes' (node names may hold '-', never '.')

Install = Callable[[str, tuple[str, ...]], "object"]  # (requirement, kinds) -> client.store.InstalledAgent


@dataclass(frozen=True)
class BoundaryWire:
    """A wire of the expanded stack that crosses a composite's boundary, as the embedding stack wrote it."""

    index: int  # in the embedding stack's wires
    text: str  # "high.goal -> stacker.goal_cells"
    node: str  # the composite node
    package: str  # "panda_stacker 1.0.0"
    inner: str  # the inner port, as the composite names it ("perception.goal_cells")


@dataclass
class Expanded:
    stack: StackFile  # the expanded stack: what is built, checked and run
    agents: dict[str, ResolvedAgent]  # every agent node of it (expanded names)
    composites: dict[str, ResolvedAgent] = field(default_factory=dict)  # expanded node path -> the composite
    crossing: dict[int, BoundaryWire] = field(default_factory=dict)  # expanded wire index -> its boundary
    hidden: set[tuple[str, str]] = field(default_factory=set)  # inner inputs whose unwired exposed port is said
    ports: dict[str, list[str]] = field(default_factory=dict)  # "stacker.goal_cells" -> its expanded inner ports

    def relabel(self, problems: list[Problem]) -> list[Problem]:
        """The expanded stack's check problems, those about a wire across a boundary said from the
        embedding stack's side (its wire's index and text, the composite, the inner port), and the
        inner inputs of unwired exposed ports (already said at the boundary) left out."""
        shown = []
        for problem in problems:
            where = problem.where
            if where.node is not None and (where.node, where.port) in self.hidden and not where.field:
                continue
            index = where.field[1] if len(where.field) > 1 and where.field[0] == "wires" else None
            crossing = self.crossing.get(index) if isinstance(index, int) else None
            if crossing is None:
                shown.append(problem)
                continue
            place = Where(node=crossing.node, port=where.port, field=("wires", crossing.index),
                          label=f"wires[{crossing.index}] ({crossing.text})")
            shown.append(Problem(place, f"across the boundary of {crossing.node} ({crossing.package}, inside: "
                                        f"{crossing.inner}): {problem.message}", problem.hint))
        return shown


@dataclass
class _Composite:
    """One composite node at one level: its package and where its exposed ports lead after expansion."""

    node: str
    resolved: ResolvedAgent
    manifest: CompositeManifest
    inputs: dict[str, list[str]]  # exposed input -> the expanded inner inputs ("stacker-low.dt")
    outputs: dict[str, str]  # exposed output -> the expanded inner output


def read_composite(path: Path, source: str) -> tuple[CompositeManifest, StackFile]:
    """An installed composite's manifest and stack, verified to hold together
    (`manifests.composite_verify.verify_composite`: the same check as at publish)."""
    verified = verify_composite(installed_files(path, source), source)
    return verified.manifest, verified.stack


class _Expander:
    """One expansion: the nodes, wires and agents of the expanded stack as they are found, level by level
    (`level` for a stack's own nodes, `composite` for a composite node's, recursively)."""

    def __init__(self, top: StackFile, install: Install, problems: list[Problem]):
        self.top, self.install, self.problems = top, install, problems
        self.nodes: dict[str, NodeSpec] = {}
        self.wires: list[Wire] = []
        self.agents: dict[str, ResolvedAgent] = {}
        self.composites: dict[str, ResolvedAgent] = {}
        self.crossing: dict[int, BoundaryWire] = {}
        self.hidden: set[tuple[str, str]] = set()
        self.ports: dict[str, list[str]] = {}
        self.requirements = top.requirements
        self.workspace = dict(top.workspace)

    # ---- one level: a stack's nodes and wires, under a prefix ---------------------------------------
    def level(self, stack: StackFile, prefix: str, resolved: dict[str, ResolvedAgent], chain: tuple[str, ...],
              label: str) -> dict[str, _Composite]:
        composites: dict[str, _Composite] = {}
        placed: list[tuple[str, str, NodeSpec]] = []
        for name, spec in stack.nodes.items():  # in the stack's order: a composite's nodes where it stood
            agent = resolved.get(name)
            if agent is not None and agent.kind == "stack":
                inner = self.composite(name, agent, prefix, chain, label)
                if inner is not None:
                    composites[name] = inner
                continue
            flat = self.name(prefix, name, label)
            self.nodes[flat] = spec  # its trigger is renamed below, once every composite of this level is known
            placed.append((flat, name, spec))
            if name in resolved:
                self.agents[flat] = resolved[name]
        for flat, name, spec in placed:
            trigger = None
            if spec.trigger:
                found = composites.get(spec.trigger.partition(".")[0])
                problem = _boundary_problem(found, spec.trigger.partition(".")[2], "out") \
                    if found is not None else None
                if problem:
                    self.problems.append(Problem(Where(node=name, field=("nodes", name, "trigger"),
                                                       label=f"{label}nodes.{name}.trigger"), problem))
                else:
                    trigger = self.endpoint(spec.trigger, prefix, composites, "out")[0]
            self.nodes[flat] = spec.model_copy(update={"trigger": trigger})
        for index, wire in enumerate(stack.wires):
            self.wire(index, wire, prefix, composites, label, inner=bool(prefix))
        if not prefix:
            for name, inner in composites.items():
                self.ports.update({f"{name}.{p}": targets for p, targets in inner.inputs.items()})
                self.ports.update({f"{name}.{p}": [source] for p, source in inner.outputs.items()})
        for name, inner in composites.items():
            for exposed, targets in inner.inputs.items():
                if not any(w.dst == (name, exposed) for w in stack.wires):
                    feeds = ", ".join(t for t in self.inner_names(inner, exposed))
                    self.problems.append(Problem(
                        Where(node=name, port=exposed, label=label),
                        f"{name}.{exposed} (an input {inner.manifest.name} exposes, feeding {feeds}) is not wired: "
                        f"add a wire to = \"{name}.{exposed}\""))
                    self.hidden.update(tuple(t.split(".", 1)) for t in targets)  # type: ignore[misc]
        return composites

    def composite(self, name: str, agent: ResolvedAgent, prefix: str, chain: tuple[str, ...],
                  label: str) -> _Composite | None:
        where = Where(node=name, field=("nodes", name, "agent"), label=f"{label}nodes.{name}.agent")
        if agent.name in chain:
            cycle = " -> ".join([*chain, agent.name])
            self.problems.append(Problem(where, f"{agent.name} contains itself ({cycle}): a composite cannot nest "
                                                "itself"))
            return None
        if len(chain) >= MAX_NESTING:
            self.problems.append(Problem(where, f"composites nested more than {MAX_NESTING} deep "
                                                f"({' -> '.join(chain)})"))
            return None
        try:
            manifest, stack = read_composite(agent.path, f"{agent.name} {agent.version}")
        except AgentpkgError as error:  # each of its problems, under this node
            self.problems += [Problem(where, str(line), error.hint) for line in error.as_problems()]
            return None
        self.composites[prefix + name] = agent
        self.check_tables(name, manifest, stack, where)
        self.requirements = merged_requirements(self.requirements, stack.requirements)
        inner_resolved: dict[str, ResolvedAgent] = {}
        for dependency in manifest.dependencies:
            try:
                installed = self.install(f"{dependency.name}@{dependency.version}", (dependency.kind,))
            except AgentpkgError as error:
                self.problems.append(Problem(where, f"{dependency.name} {dependency.version}, which "
                                                    f"{manifest.name} {manifest.version} pins for its node "
                                                    f"{dependency.node}: {error.message}", error.hint))
                continue
            if installed.sha256 != dependency.sha256:
                self.problems.append(Problem(where, f"{dependency.name} {dependency.version} has sha256 "
                                                    f"{installed.sha256[:12]}..., but {manifest.name} "
                                                    f"{manifest.version} pins {dependency.sha256[:12]}... for its "
                                                    f"node {dependency.node}"))
                continue
            inner_resolved[dependency.node] = ResolvedAgent(
                requirement=dependency.requirement, name=installed.name, version=installed.version,
                sha256=installed.sha256, path=Path(installed.path), signer=installed.signer, kind=dependency.kind)
        missing = [n for n in stack.agent_nodes() if n not in inner_resolved]
        if missing:
            return None  # said above, per dependency
        inner_prefix = prefix + name + SEPARATOR
        nested = self.level(stack, inner_prefix, inner_resolved, (*chain, agent.name), f"{label}{name}: ")
        inputs, outputs = {}, {}
        for entry in stack.expose:
            if entry.to is not None:
                inputs[entry.name] = [t for target in entry.to
                                      for t in self.endpoint(target, inner_prefix, nested, "in")]
            else:
                outputs[entry.name] = self.endpoint(str(entry.from_), inner_prefix, nested, "out")[0]
        return _Composite(name, agent, manifest, inputs, outputs)

    def check_tables(self, name: str, manifest: CompositeManifest, inner: StackFile, where: Where) -> None:
        """One world, one task and one workspace: the composite's must be the embedding stack's."""
        from agentpkg.runtime.tasks import task_of

        package = f"{manifest.name} {manifest.version}"
        if inner.task != self.top.task:
            self.problems.append(Problem(where, f"{package} does the task '{inner.task}', this stack "
                                                f"'{self.top.task}'"))
            return
        if not self.workspace:
            self.workspace = dict(inner.workspace)  # the embedding stack takes its composite's grid
            return
        task = task_of(self.top)
        try:
            ours, theirs = task.workspace_of(self.top), task.workspace_of(inner, package)
        except AgentpkgError:
            return  # the stack file's own stage reports its table
        if ours != theirs:
            self.problems.append(Problem(
                Where(field=("workspace",), label="workspace"),
                f"this stack's [workspace] ({_table(ours)}) differs from the one {name} ({package}) was built for "
                f"({_table(theirs)}): there is one world, so one workspace",
                "Leave [workspace] out to take the composite's, or use a composite built for this workspace."))

    # ---- names and wires ----------------------------------------------------------------------------
    def name(self, prefix: str, name: str, label: str) -> str:
        flat = prefix + name
        try:
            check_node_name(flat, "expanded node name")
        except ValueError as error:
            self.problems.append(Problem(Where(node=name, label=f"{label}nodes.{name}"), str(error),
                                         "Give the composite node a shorter name."))
        if flat in self.nodes:
            self.problems.append(Problem(Where(node=flat, label=f"{label}nodes.{name}"),
                                         f"two nodes are named {flat} once composites are expanded",
                                         "Rename the node, or the composite node whose prefix it collides with."))
        return flat

    @staticmethod
    def inner_names(inner: _Composite, exposed: str) -> list[str]:
        prefix = inner.node + SEPARATOR
        return [t.removeprefix(prefix) for t in inner.inputs.get(exposed, [])]

    def endpoint(self, value: str, prefix: str, composites: dict[str, _Composite], direction: str) -> list[str]:
        """`node.port` of one level as expanded `node.port`s (an exposed input is several)."""
        node, _, port = value.partition(".")
        if node == WORLD:
            return [value]
        inner = composites.get(node)
        if inner is None:
            return [f"{prefix}{node}.{port}"]
        if direction == "in":
            return inner.inputs.get(port, [])
        return [inner.outputs[port]] if port in inner.outputs else []

    def wire(self, index: int, wire: Wire, prefix: str, composites: dict[str, _Composite], label: str,
             inner: bool) -> None:
        (sn, sp), (dn, dp) = wire.src, wire.dst
        if inner and WORLD in (sn, dn):
            return  # the composite's stand-alone harness: the embedding stack's wires replace it
        text = f"{wire.from_} -> {wire.to}"
        where = Where(node=dn, port=dp, field=("wires", index), label=f"{label}wires[{index}] ({text})")
        for node, port, direction in ((sn, sp, "out"), (dn, dp, "in")):
            found = composites.get(node)
            if found is not None:
                problem = _boundary_problem(found, port, direction)
                if problem:
                    self.problems.append(Problem(where, problem))
                    return
        sources = self.endpoint(wire.from_, prefix, composites, "out")
        targets = self.endpoint(wire.to, prefix, composites, "in")
        crossing_node = sn if sn in composites else dn if dn in composites else None
        for source in sources:
            for target in targets:
                if crossing_node is not None and not inner:
                    found = composites[crossing_node]
                    side = sp if crossing_node == sn else dp
                    shown = found.outputs.get(side) if crossing_node == sn else target
                    self.crossing[len(self.wires)] = BoundaryWire(
                        index, text, crossing_node, f"{found.manifest.name} {found.manifest.version}",
                        str(shown).removeprefix(crossing_node + SEPARATOR))
                try:
                    self.wires.append(Wire.model_validate({"from": source, "to": target}))
                except ValidationError:
                    continue  # an expanded name past the limit: said once, for its node (`name`)


def merged_requirements(ours, theirs):
    """What the embedding stack demands of its agents, and what a composite demanded of its own: both
    hold for the expanded stack (certified if either says so; of two bars on one metric, the stricter)."""
    if not theirs.wants_certificates and theirs.robot_changes == "refuse" == ours.robot_changes:
        return ours
    low = {**theirs.certified_min, **{m: max(v, theirs.certified_min.get(m, v)) for m, v in ours.certified_min.items()}}
    high = {**theirs.certified_max, **{m: min(v, theirs.certified_max.get(m, v)) for m, v in ours.certified_max.items()}}
    changes = "refuse" if "refuse" in (ours.robot_changes, theirs.robot_changes) else "warn"
    return ours.model_copy(update={"certified": ours.certified or theirs.certified, "certified_min": low,
                                   "certified_max": high, "robot_changes": changes})


def rate_problems(stack: StackFile, resolved: dict[str, ResolvedAgent]) -> list[Problem]:
    """An agent node runs at the rate the stack gives it; a composite node's nodes run at their own."""
    problems = []
    for name, spec in stack.agent_nodes().items():
        agent = resolved.get(name)
        if agent is None:
            continue  # its resolution failed, and says why
        where = Where(node=name, field=("nodes", name), label=f"nodes.{name}")
        timed = spec.rate_hz is not None or spec.trigger is not None
        if agent.kind == "stack" and timed:
            problems.append(Problem(where, f"{agent.name} is a composite: its nodes keep the rates it gives them, "
                                           "so the node takes no rate_hz or trigger", "Remove them from the node."))
        elif agent.kind != "stack" and not timed:
            problems.append(Problem(where, "give rate_hz (periodic) or trigger = \"node.port\" (event-driven)"))
    return problems


def _boundary_problem(inner: _Composite, port: str, direction: str) -> str | None:
    """What is wrong with using `inner.node`.`port` as a wire's source ("out") or target ("in")."""
    package = f"{inner.manifest.name} {inner.manifest.version}"
    if direction == "out" and port in inner.outputs or direction == "in" and port in inner.inputs:
        return None
    if direction == "out" and port in inner.inputs:
        return (f"{inner.node}.{port} is an input {package} exposes (the composite's side), so it cannot be this "
                f"wire's source (this stack's side): wire something to it instead")
    if direction == "in" and port in inner.outputs:
        return (f"{inner.node}.{port} is an output {package} exposes (the composite's side), so it cannot be this "
                f"wire's target (this stack's side): read from it instead")
    names = [*inner.inputs, *inner.outputs]
    return (f"{package} (node {inner.node}) exposes no port '{port}'{did_you_mean(port, names)}; it exposes "
            f"inputs {', '.join(inner.inputs) or 'none'} and outputs {', '.join(inner.outputs) or 'none'}")


def _table(workspace) -> str:
    data = workspace.model_dump() if hasattr(workspace, "model_dump") else dict(workspace)
    return ", ".join(f"{k} = {v}" for k, v in data.items())


def expand(stack: StackFile, resolved: dict[str, ResolvedAgent], install: Install,
           problems: list[Problem]) -> Expanded:
    """`stack` with every composite node replaced by its nodes (see the module's docstring).

    `resolved`: the stack's own agent nodes as resolved (composites have kind "stack"); `install`
    installs a pinned package of the given kinds. What is wrong is appended to `problems`; the
    expansion goes on around it, so one refusal names everything."""
    expander = _Expander(stack, install, problems)
    expander.level(stack, "", resolved, (stack.package.name,) if stack.package else (), "")
    nodes, wires = expander.nodes, expander.wires
    if len(nodes) > MAX_NODES or len(wires) > MAX_WIRES:
        problems.append(Problem(Where(label=stack.name), f"expanded, the stack has {len(nodes):,} nodes and "
                                                         f"{len(wires):,} wires, over the limits of {MAX_NODES:,} "
                                                         f"and {MAX_WIRES:,}"))
    flat = StackFile.model_construct(**{**dict(stack), "nodes": nodes, "wires": wires, "workspace": expander.workspace,
                                        "expose": [], "package": stack.package,
                                        "requirements": expander.requirements})
    return Expanded(flat, expander.agents, expander.composites, expander.crossing, expander.hidden, expander.ports)

