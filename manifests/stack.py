"""The stack file (`stack.toml`), its lock file and trial files, as pydantic models.

A stack names its task (a plugin, `runtime.tasks`: "stacking" unless it says otherwise), the world
(a world kind by entry-point name: PyBullet with a robot, the discrete grid, ...), the nodes
(registry agents with version requirements, or logic nodes by entry-point name), their rates and
parameters, the task's workspace table, and the wires between ports (`from = "middle.target"`,
`to = "low.goal"`). Errors read like the manifest's: file, field, what is wrong, did you mean.

The task's tables (`[workspace]`, a trials file's `[[trial]]`) are opaque here, bounded only: the
task validates them with its own models (`runtime.tasks.TaskInfo`). World kinds and tasks are open
registries (entry points): a name is checked against what is installed, never against a list here.
"""
from __future__ import annotations

from importlib.metadata import entry_points
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, BeforeValidator, ConfigDict, Field, field_validator, model_validator

from agentpkg.manifests.base import BoundedData, Hz, StrictModel, one_of, validate_or_raise
from agentpkg.manifests.composite import (
    MAX_EXPOSED,
    Expose,
    NodePort,
    PackageSpec,
    Sha256,
    Version,
    expose_problems,
    node_port,
)
from agentpkg.manifests.errors import ManifestError, StackError, did_you_mean
from agentpkg.manifests.evaluators import EVALUATORS, FRACTION_METRICS
from agentpkg.manifests.identifiers import (
    Identifier,
    LogicName,
    NodeName,
    ShortText,
    Text,
)
from agentpkg.manifests.problems import Problem, ProblemsFound, Where
from agentpkg.manifests.semver import Requirement
from agentpkg.manifests.toml_safe import load_toml_file

# Limits (docs/manifest.md, "Limits"): how much one stack may declare
MAX_NODES = 256
MAX_WIRES = 4096
MAX_TRIALS = 10_000


def at_most(limit: int, items: str, holder: str) -> BeforeValidator:
    """Refuses a list or table of more than `limit` entries before any entry is validated.

    pydantic's own `max_length` counts after validating every entry: a 20,000-node stack was
    20,000 node validations (and a problem for each) before the limit was said."""
    def check(value: object) -> object:
        if isinstance(value, (list, dict)) and len(value) > limit:
            raise ValueError(f"{len(value):,} {items}, over the limit of {limit:,} {holder}")
        return value
    return BeforeValidator(check)


def registered(group: str, what: str):
    """A validator: the value is an entry-point name in `group` (what is installed, read from the
    packages' metadata without importing them), else a did-you-mean and the known names."""
    def check(value: str) -> str:
        names = sorted(ep.name for ep in entry_points(group=group))
        if value not in names:
            raise ValueError(f"no {what} named '{value}'{did_you_mean(value, names)}; known: {', '.join(names)} "
                             f"(packages add more under the entry-point group '{group}')")
        return value
    return AfterValidator(check)


WorldKind = Annotated[Identifier, registered("agentpkg.worlds", "world")]
TaskName = Annotated[Identifier, registered("agentpkg.tasks", "task")]

WORLD = "world"
DEFAULT_TASK = "stacking"  # the task of a stack that names none (every stack written before tasks were plugins)


class WorldSpec(StrictModel):
    """The world: its kind (an `agentpkg.worlds` entry point), its robot if it has one (the world
    itself refuses to be built without one it needs), its rates and parameters."""

    kind: WorldKind
    robot: Identifier | None = None
    physics_hz: Hz = 240.0
    sensor_hz: Hz | None = Field(default=None, description="state published this often (default: fastest node)")
    params: BoundedData = Field(default_factory=dict)


class NodeSpec(StrictModel):
    agent: ShortText | None = Field(default=None, description="a registry requirement, e.g. high_stacking@^1")
    logic: LogicName | None = Field(default=None, description="a logic node's entry-point name, e.g. ik")
    rate_hz: Hz | None = None
    trigger: NodePort | None = Field(default=None, description="event-driven: run when this output says 1")
    params: BoundedData = Field(default_factory=dict)
    host: ShortText | None = Field(default=None, description="placement for multi-process runs")
    endpoint: ShortText | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> "NodeSpec":
        if (self.agent is None) == (self.logic is None):
            raise ValueError("give exactly one of agent = \"name@req\" or logic = \"entry_point\"")
        if self.agent is not None:
            try:
                Requirement.parse(self.agent)
            except ManifestError as error:  # a validation problem like the others, listed with them
                raise ValueError(error.message) from None
        # an agent node may be a composite, whose nodes keep their own rates: said once it is resolved
        # (runtime/composite/expand.py:rate_problems)
        if self.rate_hz is None and self.trigger is None and self.agent is None:
            raise ValueError("give rate_hz (periodic) or trigger = \"node.port\" (event-driven)")
        if self.trigger is not None and "." not in self.trigger:
            raise ValueError(f"trigger '{self.trigger}' must be 'node.port'")
        return self

    @property
    def requirement(self) -> Requirement | None:
        return Requirement.parse(self.agent) if self.agent else None


class Wire(StrictModel):
    from_: str = Field(alias="from")
    to: str

    @field_validator("from_", "to")
    @classmethod
    def _node_dot_port(cls, value: str) -> str:
        return node_port(value)

    @property
    def src(self) -> tuple[str, str]:
        node, _, port = self.from_.partition(".")
        return node, port

    @property
    def dst(self) -> tuple[str, str]:
        node, _, port = self.to.partition(".")
        return node, port


CERTIFIED_METRICS = tuple(m for metrics in EVALUATORS.values() for m in metrics)
MAX_BARS = 16
Bar = Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)]


class Requirements(StrictModel):
    """What the stack demands of its agents beyond fitting together (docs/certificates.md).

    `certified = true` (or `runtime check --require-certified`): every registry agent has a
    certificate the registry signed, for its archive, that supports its claims. `certified_min.M` /
    `certified_max.M` also bar a certified figure (`certified_min.within_5mm = 0.95`); a bar applies
    to the agents whose certificate measures M, and implies `certified`.
    """

    model_config = ConfigDict(**StrictModel.model_config, strict=True)  # "yes" is not true, "0.9" not a number

    certified: bool = False
    certified_min: Annotated[dict[str, Bar], at_most(MAX_BARS, "bars", "a stack may set")] = \
        Field(default_factory=dict, max_length=MAX_BARS)
    certified_max: Annotated[dict[str, Bar], at_most(MAX_BARS, "bars", "a stack may set")] = \
        Field(default_factory=dict, max_length=MAX_BARS)
    # "warn": a robot description changed since an agent was trained in harmless ways only (runtime/robots/
    # pin.py HARMLESS: meshes, colours, inertials within tolerance, description text) is run with a warning
    robot_changes: Literal["refuse", "warn"] = "refuse"

    @field_validator("certified_min", "certified_max")
    @classmethod
    def _known_metrics(cls, bars: dict[str, float]) -> dict[str, float]:
        for metric, bar in bars.items():
            one_of(metric, CERTIFIED_METRICS, "certified metric")
            if metric in FRACTION_METRICS and bar > 1:
                raise ValueError(f"{metric} is a fraction (0 to 1), so a bar of {bar:g} can never be met")
        return bars

    @property
    def wants_certificates(self) -> bool:
        return self.certified or bool(self.certified_min) or bool(self.certified_max)


class StackFile(StrictModel):
    name: Identifier
    description: Text = ""
    task: TaskName = DEFAULT_TASK
    world: WorldSpec
    workspace: BoundedData = Field(default_factory=dict, description="the task's workspace table (its own model)")
    nodes: Annotated[dict[NodeName, NodeSpec], at_most(MAX_NODES, "nodes", "a stack may have")] = \
        Field(min_length=1, max_length=MAX_NODES)
    wires: Annotated[list[Wire], at_most(MAX_WIRES, "wires", "a stack may have")] = \
        Field(min_length=1, max_length=MAX_WIRES)
    episode: BoundedData = Field(default_factory=dict, description="time_limit_s, settle_s, ...")
    requirements: Requirements = Field(default_factory=Requirements)
    # a composite (manifests/composite.py): publishable as a package, with the ports it leaves open
    package: PackageSpec | None = None
    expose: Annotated[list[Expose], at_most(MAX_EXPOSED, "exposed ports", "a stack may have")] = \
        Field(default_factory=list, max_length=MAX_EXPOSED)

    @model_validator(mode="after")
    def _names(self) -> "StackFile":
        if WORLD in self.nodes:
            raise ValueError(f"'{WORLD}' is the world's name; give the node another name")
        if self.expose and self.package is None:
            raise ValueError("[[expose]] declares a composite's open ports, and a composite is a package: add a "
                             "[package] table (name, version, description, license)")
        problems = name_problems(self.wires, self.nodes, [WORLD, *self.nodes]) + expose_problems(self.expose,
                                                                                                 self.nodes)
        if problems:
            raise ProblemsFound(problems)
        return self

    def agent_nodes(self) -> dict[str, NodeSpec]:
        return {n: s for n, s in self.nodes.items() if s.agent}


def name_problems(wires: list[Wire], nodes: dict[str, NodeSpec], known: list[str]) -> list[Problem]:
    """Every wire end and trigger that names no node in `known`."""
    problems = []
    for i, wire in enumerate(wires):
        for end, (node, _) in (("from", wire.src), ("to", wire.dst)):
            if node not in known:
                problems.append(Problem(Where(field=("wires", i, end), label=f"wires[{i}].{end}"),
                                        f"no node named '{node}'{did_you_mean(node, known)}"))
    for name, spec in nodes.items():
        trigger_node = (spec.trigger or "").partition(".")[0]
        if spec.trigger and trigger_node not in known:
            problems.append(Problem(Where(node=name, field=("nodes", name, "trigger"), label=f"nodes.{name}.trigger"),
                                    f"no node named '{trigger_node}'{did_you_mean(trigger_node, known)}"))
    return problems


def load_stack(path: str | Path) -> tuple[StackFile, str]:
    """The parsed stack and its text (the lock records a digest of the text)."""
    path = Path(path)
    if not path.is_file():
        raise StackError(f"{path}: no such stack file", hint="Give a stack.toml; see examples/ for some.")
    data, text = load_toml_file(path, "stack file", StackError)
    return validate_or_raise(StackFile, data, str(path), "stack file", StackError), text


def _signer(value: str) -> str:
    from agentpkg.manifests.signatures import KEY_ID_RE  # here: parsing a stack need not load cryptography

    if value != "unsigned" and not KEY_ID_RE.match(value):
        raise ValueError(f"'{value[:40]}' is not a signer: a key id (16 hex digits) or 'unsigned'")
    return value


class LockedAgent(StrictModel):
    """One node's package as locked: an agent, or a composite (`kind = "stack"`, manifests/composite.py)
    whose own lock pins its nodes'."""

    requirement: ShortText
    version: Version
    sha256: Sha256
    # the trusted key that signed the archive when it was locked (docs/signing.md); older locks lack it
    signer: Annotated[str, AfterValidator(_signer)] = "unsigned"
    kind: Literal["agent", "stack"] = "agent"  # older locks pin agents only


class LockedRobot(StrictModel):
    """A robot description as locked: its digest (runtime/robots/pin.py), and the trained-on digests of
    agents that `runtime lock --repin` accepted it for although it differs from them."""

    sha256: Sha256
    file: ShortText = ""  # where it was found when locked, for the reader
    accepted: Annotated[list[Sha256], at_most(MAX_NODES, "digests", "a lock may accept")] = \
        Field(default_factory=list, max_length=MAX_NODES)


class LockFile(StrictModel):
    """`stack.lock`: the exact version and archive sha256 of every agent a stack uses, and the digest
    of its robot's description (older locks lack it)."""

    stack_sha256: Sha256
    agents: Annotated[dict[NodeName, LockedAgent], at_most(MAX_NODES, "agents", "a lock may pin")] = \
        Field(default_factory=dict, max_length=MAX_NODES)
    robots: Annotated[dict[Identifier, LockedRobot], at_most(MAX_NODES, "robots", "a lock may pin")] = \
        Field(default_factory=dict, max_length=MAX_NODES)
