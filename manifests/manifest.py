"""The agent manifest (`agent.toml`) as a pydantic model, with loading and writing.

The manifest declares what an agent is (name, semver version, level), how to run its policy (the
ONNX file, which ports feed which ONNX inputs, how the output becomes the action), its typed ports,
its control rate, the robot it is bound to, and the facts of its training and evaluation. Training
scripts write the last two; nobody types them by hand.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import tomli_w
from pydantic import AfterValidator, Field, field_validator, model_validator

from agentpkg.manifests.base import BoundedData, Finite, Hz, StrictModel, one_of, validate_or_raise
from agentpkg.manifests.errors import ManifestError, did_you_mean
from agentpkg.manifests.evaluators import EVALUATORS, FRACTION_METRICS, MAX_METRIC, METRICS  # noqa: F401 (read from here)
from agentpkg.manifests.goals import GOAL_KINDS
from agentpkg.manifests.identifiers import (
    FilePath,
    Identifier,
    MetricName,
    RobotName,
    ShortText,
    Text,
    check_agent_name,
    show,
)
from agentpkg.manifests.kinds import DEFAULT_KIND, KINDS, check_kind
from agentpkg.manifests.ports import MAX_JOINTS, MAX_PORT_ELEMENTS, Port
from agentpkg.manifests.problems import FieldPath, Problem, ProblemsFound, Where
from agentpkg.manifests.runner_plan import TRANSFORMS  # noqa: F401 (read from here too)
from agentpkg.manifests.semver import version_problem
from agentpkg.manifests.toml_safe import load_toml, load_toml_file

# Limits beyond those of identifiers, ports and versions (see docs/manifest.md, "Limits")
MAX_PORTS = 64
MAX_TOTAL_ELEMENTS = 2**22  # over all ports: what one policy call may allocate
MAX_LIST = 64  # authors, tags, files, policy inputs, versions
MAX_EVALUATIONS = 256
MAX_STEPS = 10**13
MAX_WALL_TIME_S = 10**9
MAX_SEED = 2**32 - 1
MAX_EPISODES = 10**9

MANIFEST_FILE = "agent.toml"


class Rate(StrictModel):
    """The control rate the agent was trained for."""

    hz: Hz
    tolerance: float = Field(default=0.05, ge=0, lt=1, description="allowed relative deviation")
    mode: Literal["periodic", "event"] = "periodic"

    def accepts(self, hz: float) -> bool:
        return abs(hz - self.hz) <= self.tolerance * self.hz + 1e-9


def check_sha256_hex(value: str) -> str:
    if not (len(value) == 64 and all(c in "0123456789abcdef" for c in value)):
        raise ValueError("not a sha256 digest (64 lowercase hex digits)")
    return value


class Embodiment(StrictModel):
    """The robot a low-level agent drives; with the digest of the robot description it was trained on
    (`runtime/robots/pin.py`), whose canonical form the package carries in `description_file`.
    Packages made before descriptions were pinned have neither, and are accepted with a note."""

    robot: RobotName  # looked up by name (shipped, then user folders; certification: shipped only), never a path
    joints: list[Identifier] = Field(max_length=MAX_JOINTS)
    dof: int = Field(gt=0, le=MAX_JOINTS)
    description_sha256: Annotated[str, AfterValidator(check_sha256_hex)] | None = None
    description_file: FilePath | None = None

    @model_validator(mode="after")
    def _dof_matches(self) -> "Embodiment":
        if len(self.joints) != self.dof:
            raise ValueError(f"dof = {self.dof} but {len(self.joints)} joints are listed")
        return self


# A Gymnasium id: optional namespace, name, optional -vN. No ':': the module to import, if any, is a
# field of its own (`module`), never part of the id.
ENV_ID_RE = re.compile(r"^(?:[A-Za-z0-9_.\-]+/)?[A-Za-z0-9_.\-]+?(?:-v(?P<version>\d+))?\Z")
# A Python module as `import` names it (dotted ASCII identifiers): never a path, never a file.
MODULE_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*")
# `module:Class`, gymnasium's entry point form (one attribute of the module, as gymnasium looks it up).
ENTRY_POINT_RE = re.compile(rf"(?P<module>{MODULE_RE.pattern}):(?P<attr>[A-Za-z_][A-Za-z0-9_]*)")
ENV_TEXT_MAX = 200
ENV_VERSION_RE = re.compile(r"[0-9]{1,9}")


class Environment(StrictModel):
    """The (Gymnasium) environment an agent acts in when it drives no robot, recorded whole so that
    `agentpkg eval` makes the same one: a registered `id`; or an `id` that importing `module` registers
    (gymnasium's `module:EnvId`); or an env registered nowhere, made from `entry_point` (`module:Class`)
    under the name `id`. The module is named, never shipped: a package holds no code, and eval imports
    only a module installed where it runs (client/environments.py)."""

    id: str = Field(min_length=1, max_length=ENV_TEXT_MAX)
    version: str | None = None
    module: str | None = Field(default=None, max_length=ENV_TEXT_MAX,
                               description="imported before `id` is made, to register it (gymnasium's module:EnvId)")
    entry_point: str | None = Field(default=None, max_length=ENV_TEXT_MAX,
                                    description="module:Class, for an env registered nowhere: made by calling it")

    @model_validator(mode="after")
    def _plain_id(self) -> "Environment":
        match = ENV_ID_RE.match(self.id)
        if match is None:
            raise ValueError(
                f"'{show(self.id)}' is not a Gymnasium environment id (e.g. Pendulum-v1 or ALE/Pong-v5); "
                "a module to import goes in `module`, a class to make it from in `entry_point`"
            )
        if self.version is not None and ENV_VERSION_RE.fullmatch(self.version) is None:
            raise ValueError(f"version = '{show(self.version)}' is not a version number (the N of the id's -vN)")
        suffix = match.group("version")
        if self.version is not None and suffix is not None and self.version != suffix:
            raise ValueError(f"version = '{self.version}' but the id '{self.id}' says v{suffix}")
        if self.module is not None and MODULE_RE.fullmatch(self.module) is None:
            raise ValueError(f"module = '{show(self.module)}' is not a Python module name (dotted identifiers, "
                             "e.g. my_envs or my_pkg.envs): never a path or a file")
        if self.entry_point is not None and ENTRY_POINT_RE.fullmatch(self.entry_point) is None:
            raise ValueError(f"entry_point = '{show(self.entry_point)}' is not module:Class (e.g. my_envs:Corridor)")
        if self.module is not None and self.entry_point is not None:
            raise ValueError("give module (it registers id) or entry_point (the class id is made from), not both")
        return self


class PolicyInput(StrictModel):
    """One ONNX input, fed by one port or by several ports concatenated (flattened) in order."""

    name: Identifier
    ports: list[Identifier] = Field(min_length=1, max_length=MAX_PORTS)
    mean: list[Finite] | None = Field(default=None, max_length=MAX_PORT_ELEMENTS)
    std: list[Finite] | None = Field(default=None, max_length=MAX_PORT_ELEMENTS)

    @model_validator(mode="after")
    def _normalisation_pairs(self) -> "PolicyInput":
        if (self.mean is None) != (self.std is None):
            raise ValueError("give both mean and std, or neither")
        if self.std is not None and any(s <= 0 for s in self.std):
            raise ValueError("std values must be positive")
        return self




class StateBinding(StrictModel):
    """A recurrent state port: the ONNX input it feeds and the ONNX output that gives its next value."""

    port: Identifier
    input: Identifier
    output: Identifier


class Policy(StrictModel):
    file: FilePath
    format: Literal["onnx"] = "onnx"
    inputs: list[PolicyInput] = Field(min_length=1, max_length=MAX_LIST)
    output: Identifier
    action: Identifier
    transform: str = "identity"
    scale: list[Finite] | None = Field(default=None, max_length=MAX_PORT_ELEMENTS)
    state: list[StateBinding] | None = Field(default=None, max_length=MAX_LIST,
                                             description="recurrent states carried from one call to the next")

    @field_validator("transform")
    @classmethod
    def _known_transform(cls, value: str) -> str:
        return one_of(value, TRANSFORMS, "transform")

    @field_validator("file")
    @classmethod
    def _onnx_file(cls, value: str) -> str:
        if not value.endswith(".onnx"):
            raise ValueError(
                f"policy file '{value}' is not an .onnx file: agents ship ONNX policies only "
                "(export with torch.onnx.export); pickled models are never loaded"
            )
        return value


def transform_range_problems(policy: Policy, action: Port) -> list[str]:
    """A transform that cannot keep the actions inside the action port's declared range.

    `clip` clips (after `scale`) to the declared range, so it needs one; `tanh` times `scale`
    reaches +-|scale|, which must lie inside it. `identity` is checked on sampled outputs by verify.
    """
    if policy.transform == "clip" and action.range is None:
        return [f"policy.transform: 'clip' clips to the action port's declared range, but port '{action.name}' "
                "declares none (give it range = [low, high], or use identity)"]
    if policy.transform != "tanh" or action.range is None:
        return []
    low, high = action.range
    # loop over the lists the TOML spells out, never over a declared size (which may be huge)
    count = max([len(b) for b in (low, high, policy.scale) if isinstance(b, list)], default=1)
    outside = []
    for i in range(count):
        reach = abs(policy.scale[i]) if policy.scale is not None else 1.0
        lo, hi = (b[i] if isinstance(b, list) else b for b in (low, high))
        if -reach < lo or reach > hi:
            outside.append((i, reach, lo, hi))
    if not outside:
        return []
    i, reach, lo, hi = outside[0]
    more = f" (and {len(outside) - 1} more elements)" if len(outside) > 1 else ""
    return [f"policy.transform: tanh x scale reaches +-{reach:g} for element {i} of '{action.name}', outside its "
            f"declared range [{lo:g}, {hi:g}]{more}; lower scale to fit the range, widen the range, or use clip"]


# What a policy learned from (`training.method`): the environment's reward by trial and error, recorded
# demonstrations, or values computed from known rules (value iteration, a planner) and distilled.
TRAINING_METHODS = ("reward", "demonstrations", "computed-values")


class Training(StrictModel):
    algorithm: ShortText
    library: ShortText
    library_version: ShortText
    method: str | None = Field(default=None, description="what it learned from: reward, demonstrations or "
                                                          "computed-values (omitted in older manifests)")
    method_detail: ShortText = ""
    config: ShortText = "default"
    steps: int | None = Field(default=None, ge=0, le=MAX_STEPS, description="environment steps trained; omitted "
                                                                        "where unknown (a TorchScript file's)")
    wall_time_s: float | None = Field(default=None, ge=0, le=MAX_WALL_TIME_S, description="omitted where unknown")
    cpu_time_s: float | None = Field(default=None, ge=0, le=MAX_WALL_TIME_S,
                                     description="the training process's CPU time, every thread (omitted where unknown)")
    hardware: ShortText
    seed: int | None = Field(default=None, ge=0, le=MAX_SEED)
    hyperparameters: BoundedData = Field(default_factory=dict)
    versions: dict[Identifier, ShortText] = Field(default_factory=dict, max_length=MAX_LIST)
    notes: Text = ""

    @field_validator("method")
    @classmethod
    def _known_method(cls, value: str | None) -> str | None:
        return None if value is None else one_of(value, TRAINING_METHODS, "training method")


def metric_range(metric: str) -> tuple[float, float]:
    """The values a claimed `metric` may take: a metric an evaluator measures has its registered range
    (`manifests.evaluators`: fractions 0 .. 1, times and ratios 0 .. MAX_METRIC); a metric of the
    publisher's own (a reward) -MAX_METRIC .. MAX_METRIC."""
    known = METRICS.get(metric)
    return (known.low, known.high) if known is not None else (-MAX_METRIC, MAX_METRIC)


class Evaluation(StrictModel):
    metric: MetricName
    value: float = Field(description="finite, within `metric_range(metric)` (checked with the metric's name)")
    episodes: int = Field(description=f"1 .. {MAX_EPISODES:,}")
    where: ShortText
    evaluator: str | None = Field(default=None, description="the registry evaluation this entry claims "
                                                             "(reach_pybullet, grid_standard_starts, "
                                                             "grid_arrange_starts)")
    details: BoundedData = Field(default_factory=dict)

    @field_validator("evaluator")
    @classmethod
    def _known_evaluator(cls, value: str | None) -> str | None:
        return None if value is None else one_of(value, tuple(EVALUATORS), "evaluator")

    @model_validator(mode="after")
    def _measured_metric(self) -> "Evaluation":
        if self.evaluator is not None and self.metric not in EVALUATORS[self.evaluator]:
            raise ValueError(f"evaluator '{self.evaluator}' measures {', '.join(EVALUATORS[self.evaluator])}, "
                             f"not '{self.metric}' (drop evaluator from this entry, or claim a metric it measures)")
        return self

    @model_validator(mode="after")
    def _in_range(self) -> "Evaluation":
        low, high = metric_range(self.metric)
        if not low <= self.value <= high:
            kind = " (a fraction)" if self.metric in FRACTION_METRICS else ""
            raise ValueError(f"{self.metric} = {self.value:g} is outside its range {low:g} .. {high:g}{kind}")
        if not 1 <= self.episodes <= MAX_EPISODES:
            raise ValueError(f"{self.metric}: episodes = {self.episodes:,} is outside 1 .. {MAX_EPISODES:,} (a claim "
                             "is measured on at least one episode)")
        return self


class AgentManifest(StrictModel):
    kind: str = Field(default=DEFAULT_KIND, description="the package kind (manifests.kinds): agent; omitted in older "
                                                         "manifests, which are agents")
    name: str
    version: str
    level: Literal["high", "low"]
    description: Text
    license: ShortText
    authors: list[ShortText] = Field(min_length=1, max_length=MAX_LIST)
    tags: list[Identifier] = Field(default_factory=list, max_length=MAX_LIST)
    files: list[FilePath] = Field(default_factory=list, max_length=MAX_LIST,
                                  description="files packed besides agent.toml and the policy")
    goal_kinds: list[str] | None = Field(default=None, max_length=MAX_LIST, description="a high level's goal kinds it solves "
                                                                   f"({', '.join(GOAL_KINDS)}); omitted in older manifests")
    rate: Rate
    policy: Policy
    ports: list[Port] = Field(min_length=1, max_length=MAX_PORTS)
    embodiment: Embodiment | None = None
    environment: Environment | None = None
    training: Training | None = None
    evaluation: list[Evaluation] = Field(default_factory=list, max_length=MAX_EVALUATIONS)

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, value: str) -> str:
        kind = KINDS[check_kind(value)]
        if kind.manifest_file != MANIFEST_FILE:  # another kind's manifest is its own file and model
            raise ValueError(f"a {kind.name} package's manifest is {kind.manifest_file}, not {MANIFEST_FILE}; "
                             f"an {MANIFEST_FILE} describes an agent (leave `kind` out, or write kind = \"agent\")")
        return value

    @field_validator("name")
    @classmethod
    def _valid_name(cls, value: str) -> str:
        return check_agent_name(value, "name")

    @field_validator("version")
    @classmethod
    def _valid_version(cls, value: str) -> str:
        problem = version_problem(value)
        if problem is not None:
            raise ValueError(problem)
        return value

    @field_validator("goal_kinds")
    @classmethod
    def _known_goal_kinds(cls, value: list[str] | None) -> list[str] | None:
        if value is None:
            return None
        if not value:
            raise ValueError(f"goal_kinds is empty: name the goal kinds the agent solves ({', '.join(GOAL_KINDS)}), "
                             "or leave the field out")
        kinds = [one_of(kind, GOAL_KINDS, "goal kind") for kind in value[:len(GOAL_KINDS) + 1]]
        repeated = sorted({k for k in kinds if kinds.count(k) > 1})
        if repeated or len(value) > len(GOAL_KINDS):
            raise ValueError(f"goal_kinds names {', '.join(repeated) or 'a kind'} more than once")
        return kinds

    @field_validator("ports")
    @classmethod
    def _bounded_total_size(cls, value: list[Port]) -> list[Port]:
        total = sum(p.size for p in value)
        if total > MAX_TOTAL_ELEMENTS:
            raise ValueError(f"the ports declare {total} elements in all, over the limit of {MAX_TOTAL_ELEMENTS}")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> "AgentManifest":
        problems: list[Problem] = []

        def at(field: FieldPath, label: str, message: str, port: str | None = None) -> None:
            problems.append(Problem(Where(field=field, port=port, label=label), message))

        names = [p.name for p in self.ports]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            at(("ports",), "ports", f"names repeat: {', '.join(duplicates)}")
        by_name = {p.name: p for p in self.ports}
        for i, policy_input in enumerate(self.policy.inputs):
            field, label = ("policy", "inputs", i), f"policy.inputs[{i}] ({policy_input.name})"
            for port_name in policy_input.ports:
                if port_name not in by_name:
                    at(field, label, f"no port named '{port_name}'{did_you_mean(port_name, by_name)}", port_name)
                elif by_name[port_name].role == "action":
                    at(field, label, f"port '{port_name}' is an action, not an input", port_name)
                else:
                    problems += _input_port_problems(Where(field=field, port=port_name, label=label), policy_input,
                                                     by_name[port_name])
            if policy_input.mean is not None:
                size = sum(by_name[p].size for p in policy_input.ports if p in by_name)
                if len(policy_input.mean) != size or len(policy_input.std or []) != size:
                    at(field, label, f"mean/std need {size} values")
        problems += _state_problems(self.policy, by_name)
        problems += _history_problems(by_name)
        action = by_name.get(self.policy.action)
        if action is None:
            at(("policy", "action"), "policy.action",
               f"no port named '{self.policy.action}'{did_you_mean(self.policy.action, by_name)}")
        elif action.role != "action":
            at(("policy", "action"), "policy.action", f"port '{action.name}' has role '{action.role}', not 'action'",
               action.name)
        else:
            if (self.policy.transform == "argmax") != (action.type == "discrete_action"):
                at(("policy", "transform"), "policy.transform",
                   f"'{self.policy.transform}' does not fit a {action.type} action "
                   "(use argmax for discrete_action, identity/clip/tanh for continuous actions)")
            elif action.type != "discrete_action" and action.dtype.startswith("int") \
                    and (self.policy.transform != "identity" or self.policy.scale):
                at(("policy", "transform"), "policy.transform",
                   f"a {action.type} action of {action.dtype} is chosen by the graph itself: transform = "
                   "\"identity\" without scale")
            if self.policy.scale is not None and len(self.policy.scale) != action.size:
                at(("policy", "scale"), "policy.scale",
                   f"{len(self.policy.scale)} values for an action of size {action.size}")
            else:
                problems += [Problem(Where(field=("policy",), port=action.name), line)
                             for line in transform_range_problems(self.policy, action)]
        fed = {p for i in self.policy.inputs for p in i.ports}
        for port in self.ports:
            if port.role not in ("action", "state") and port.name not in fed:
                at(("ports",), f"ports ({port.name})", "an input port that feeds no policy input", port.name)
        if sum(p.role == "action" for p in self.ports) != 1:
            at(("ports",), "ports", "declare exactly one action port")
        if self.goal_kinds is not None and self.level != "high":
            at(("goal_kinds",), "goal_kinds", "only a high-level agent declares the goal kinds it solves; "
               f"this one is {self.level}-level (leave the field out)")
        if self.level == "low" and self.embodiment is None and self.environment is None:
            at(("embodiment",), "embodiment", "a low-level agent must declare the robot it drives ([embodiment]) "
               "or the environment it acts in ([environment] id = \"Pendulum-v1\")")
        for i, entry in enumerate(self.evaluation):
            if entry.evaluator == "reach_pybullet" and (self.level != "low" or self.embodiment is None):
                at(("evaluation", i), f"evaluation[{i}]", "evaluator 'reach_pybullet' runs a low-level agent on the "
                   "robot of its [embodiment]; this agent declares none")
            elif entry.evaluator in ("grid_standard_starts", "grid_arrange_starts") and self.level != "high":
                at(("evaluation", i), f"evaluation[{i}]", f"evaluator '{entry.evaluator}' runs a high-level agent; "
                   f"this one is {self.level}-level")
        if self.embodiment is not None:
            body = self.embodiment
            if body.description_file is not None and body.description_file not in self.files:
                at(("embodiment", "description_file"), "embodiment.description_file",
                   f"'{show(body.description_file)}' is not in files: list it there so that it is packed")
            if (body.description_file is None) != (body.description_sha256 is None):
                at(("embodiment",), "embodiment", "description_sha256 and description_file go together (the digest "
                   "of the robot description and the file holding its canonical form)")
            for port in self.ports:
                if port.joints is not None and port.joints != self.embodiment.joints:
                    at(("ports",), f"ports ({port.name})",
                       f"joints {port.joints} differ from embodiment.joints {self.embodiment.joints}", port.name)
        if problems:
            raise ProblemsFound(problems)  # each its own line, in its own place (format_validation_error)
        return self

    # Convenience views -------------------------------------------------------------------------
    def port(self, name: str) -> Port:
        for port in self.ports:
            if port.name == name:
                return port
        raise KeyError(name)

    @property
    def action_port(self) -> Port:
        return self.port(self.policy.action)

    @property
    def input_ports(self) -> list[Port]:
        """The observations and goals: what a caller passes (recurrent states are the policy's own)."""
        return [p for p in self.ports if p.role not in ("action", "state")]

    @property
    def state_ports(self) -> list[Port]:
        """The recurrent states, in `policy.state`'s order."""
        return [self.port(binding.port) for binding in self.policy.state or []]

    def packed_files(self) -> list[str]:
        """Every file an archive of this agent holds, in a stable order."""
        return sorted({MANIFEST_FILE, self.policy.file, *self.files})

    def to_toml(self) -> str:
        data = self.model_dump(mode="json", exclude_none=True)
        return tomli_w.dumps(_drop_empty(data))


def _input_port_problems(where: Where, policy_input: PolicyInput, port: Port) -> list[Problem]:
    """What a port may not do as (part of) an ONNX input: states are bound in policy.state, an image is an
    input of its own, and mean/std normalise float values only."""
    if port.role == "state":
        return [Problem(where, f"port '{port.name}' is a recurrent state: bind it in policy.state (port, input, "
                               "output), not in inputs")]
    problems = []
    if port.type == "image" and len(policy_input.ports) > 1:
        problems.append(Problem(where, f"port '{port.name}' is an image: it feeds an ONNX input of its own, never "
                        "concatenated with other ports"))
    if policy_input.mean is not None and port.dtype not in ("float32", "float64"):
        problems.append(Problem(where, f"mean/std normalise float inputs, and port '{port.name}' is {port.dtype}: "
                        "normalise inside the graph instead"))
    return problems


def _state_problems(policy: Policy, by_name: dict[str, Port]) -> list[Problem]:
    """Every recurrent state port bound once, to an ONNX input and an output of its own."""
    problems = []
    bound: list[str] = []
    inputs = [i.name for i in policy.inputs]
    outputs = [policy.output]
    for i, binding in enumerate(policy.state or []):
        where = Where(field=("policy", "state", i), port=binding.port, label=f"policy.state[{i}] ({binding.port})")
        port = by_name.get(binding.port)
        if port is None:
            problems.append(Problem(where, f"no port named '{binding.port}'{did_you_mean(binding.port, by_name)}"))
        elif port.role != "state":
            problems.append(Problem(where, f"port '{binding.port}' has role '{port.role}'; a recurrent state is a "
                            "recurrent_state or observation_history port with role 'state'"))
        if binding.port in bound:
            problems.append(Problem(where, f"port '{binding.port}' is bound twice"))
        if binding.input in inputs:
            problems.append(Problem(where, f"ONNX input '{binding.input}' is fed by another entry already"))
        if binding.output in outputs:
            problems.append(Problem(where, f"ONNX output '{binding.output}' is read already (the action, or another state)"))
        bound.append(binding.port)
        inputs.append(binding.input)
        outputs.append(binding.output)
    for port in by_name.values():
        if port.role == "state" and port.name not in bound:
            problems.append(Problem(Where(field=("ports",), port=port.name, label=f"ports ({port.name})"),
                                    "a recurrent state that policy.state does not bind (give [[policy.state]] port, "
                                    "input and output)"))
    return problems


def _history_problems(by_name: dict[str, Port]) -> list[Problem]:
    """Each observation_history keeps an input port's values: its shape is that port's with `frames` copies
    along `axis`, in that port's dtype."""
    problems = []
    for port in by_name.values():
        if port.type != "observation_history" or port.stacks is None or port.frames is None or port.axis is None:
            continue
        where = Where(field=("ports",), port=port.name, label=f"ports ({port.name})")
        kept = by_name.get(port.stacks)
        if kept is None or kept.role not in ("observation", "goal"):
            problems.append(Problem(where, f"stacks = '{port.stacks}' names no observation or goal port"
                                    f"{did_you_mean(port.stacks, by_name)}"))
            continue
        expected = list(kept.shape)
        if port.axis >= len(expected):
            problems.append(Problem(where, f"axis {port.axis} is not an axis of '{kept.name}' (shape {kept.shape})"))
            continue
        expected[port.axis] *= port.frames
        if list(port.shape) != expected or port.dtype != kept.dtype:
            problems.append(Problem(where, f"{port.frames} values of '{kept.name}' ({kept.dtype} {kept.shape}) stacked "
                                    f"along axis {port.axis} are {kept.dtype} {expected}, not {port.dtype} {port.shape}"))
    return problems


def _drop_empty(data: Any) -> Any:
    """TOML has no null; empty tables and lists of defaults only add noise."""
    if isinstance(data, dict):
        return {k: _drop_empty(v) for k, v in data.items() if v not in ({}, "", None) or k in ("description",)}
    if isinstance(data, list):
        return [_drop_empty(v) for v in data]
    return data


def parse_manifest(text: str, source: str = MANIFEST_FILE) -> AgentManifest:
    data = load_toml(text, source, "agent manifest")
    return validate_or_raise(AgentManifest, data, source, "agent manifest")


def load_manifest(path: str | os.PathLike) -> AgentManifest:
    """Reads `agent.toml` (or a folder holding one) with clear errors."""
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST_FILE
    if not path.is_file():
        raise ManifestError(
            f"{path}: no such manifest",
            hint=f"An agent folder holds an {MANIFEST_FILE}; see docs/manifest.md for its fields.",
        )
    data, _ = load_toml_file(path, "agent manifest")  # reads no more than the size limit
    return validate_or_raise(AgentManifest, data, str(path), "agent manifest")


def dump_manifest(manifest: AgentManifest, path: str | os.PathLike) -> None:
    """Writes the manifest atomically (temp file in the same folder, fsync, rename)."""
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST_FILE
    from agentpkg.manifests.package_io.files import write_atomic

    write_atomic(path, manifest.to_toml().encode())


