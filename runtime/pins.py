"""Robot descriptions pinned: the world's robot compared with the one each agent was trained on.

An agent's `[embodiment]` records the digest of the robot description it was trained on and packs
its canonical form (`runtime/robots/pin.py`); `stack.lock` records the digest of the world's robot
when it was locked. `pin_report` says, for `runtime check`, `run` and `lock`:

- an agent trained on another description of its robot is refused, naming what changed (the
  structured diff of the two canonical forms), unless `runtime lock --repin` accepted exactly that
  pair (a note) or the stack says `[requirements] robot_changes = "warn"` and every change is a
  harmless one (`pin.HARMLESS`: a warning);
- a robot that differs from the lock's, with an agent that records no digest of its own, is
  refused: the lock is then the only pin;
- an agent packaged before descriptions were pinned is accepted with a note.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from agentpkg.manifests.errors import AgentpkgError
from agentpkg.manifests.manifest import MANIFEST_FILE, load_manifest
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.stack import WORLD, LockedRobot, LockFile, StackFile
from agentpkg.runtime.nodes.agent_node import ResolvedAgent
from agentpkg.runtime.robots.pin import (
    Change,
    canonical_description,
    description_changes,
    form_digest,
    is_canonical_form,
)

MAX_CHANGES_SHOWN = 8
FORM_MAX_BYTES = 4 * 1024 ** 2  # a canonical form is tens of kilobytes
FILE_SHOWN_MAX = 256


@dataclass
class PinReport:
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # each begins "note: " or "warning: "
    robots: dict[str, LockedRobot] = field(default_factory=dict)  # what a lock written now records


def trained_form(agent: ResolvedAgent, body) -> tuple[dict | None, str]:
    """The canonical form the agent's package carries, checked against its digest; else (None, why not)."""
    if body.description_file is None:
        return None, "its package carries no canonical form"
    path = Path(agent.path) / body.description_file
    try:
        with path.open("rb") as handle:
            raw = handle.read(FORM_MAX_BYTES + 1)
        if len(raw) > FORM_MAX_BYTES:
            return None, f"its {body.description_file} is over {FORM_MAX_BYTES // 1024 ** 2} MiB"
        form = json.loads(raw.decode("utf-8"))
    except (OSError, ValueError, RecursionError) as error:
        return None, f"its {body.description_file} cannot be read ({type(error).__name__})"
    if not is_canonical_form(form):
        return None, f"its {body.description_file} is not a canonical robot description"
    if form_digest(form) != body.description_sha256:
        return None, f"its {body.description_file} does not match the digest in its manifest"
    return form, ""


def _listed(changes: list[Change]) -> str:
    shown = "; ".join(c.text() for c in changes[:MAX_CHANGES_SHOWN])
    more = len(changes) - MAX_CHANGES_SHOWN
    return shown + (f"; and {more} more" if more > 0 else "")


def _who(node: str, agent: ResolvedAgent) -> str:
    return f"{node} ({agent.name} {agent.version})"


def pin_report(stack: StackFile, stack_path: Path, agents: dict[str, ResolvedAgent], model,
               lock: LockFile | None, repin: bool = False) -> PinReport:
    """What `runtime check` says of the world's robot and the agents bound to it; `lock` is the current
    lock (or None); `repin` (`runtime lock --repin`) accepts every agent's changed description."""
    report = PinReport()
    if model is None:
        return report
    robot = model.name
    current = canonical_description(model)
    digest = form_digest(current)
    locked = lock.robots.get(robot) if lock is not None else None
    mode = getattr(getattr(stack, "requirements", None), "robot_changes", "refuse")
    accepted: list[str] = []
    bound, unpinned, forms = [], [], {}
    relock = f"`runtime lock {stack_path} --repin`"
    for node, agent in agents.items():
        try:
            body = load_manifest(Path(agent.path) / MANIFEST_FILE).embodiment
        except AgentpkgError:
            continue  # the archive check reports a manifest that no longer loads
        if body is None or body.robot != robot:
            continue  # an agent for another robot is refused by check_embodiment
        bound.append(node)
        if body.description_sha256 is None:
            unpinned.append(node)
            report.notes.append(f"note: {_who(node, agent)} records no digest of the robot description it was trained "
                                f"on (packaged before descriptions were pinned): {robot}'s description is not "
                                "compared with it")
            continue
        form, why = trained_form(agent, body)
        if form is not None:
            forms[body.description_sha256] = form
        if body.description_sha256 == digest:
            continue
        changes = description_changes(form, current) if form is not None else []
        what = _listed(changes) if changes else \
            f"its digest {body.description_sha256[:12]}... is now {digest[:12]}... ({why})"
        was = f"robot {robot} changed since {agent.name} {agent.version} was trained"
        if repin or (locked is not None and locked.sha256 == digest and body.description_sha256 in locked.accepted):
            accepted.append(body.description_sha256)
            report.notes.append(f"note: {node}: {was}, accepted for this stack by `runtime lock --repin` "
                                f"(at your own risk): {what}")
        elif changes and all(c.harmless for c in changes) and mode == "warn":
            report.notes.append(f"warning: {node}: {was}, in harmless ways only (robot_changes = \"warn\"): {what}")
        else:
            harmless = changes and all(c.harmless for c in changes)
            fix = ("these changes are all harmless ones: set [requirements] robot_changes = \"warn\" in the stack to "
                   "run with a warning, or re-pin with " + relock) if harmless else \
                f"retrain the agent on this description, restore the one it was trained on, or accept the risk " \
                f"for this stack with {relock}"
            report.problems.append(Problem(Where(node=node, label=node), f"{was}: {what}: {fix}"))
    if locked is not None and locked.sha256 != digest:
        before = forms.get(locked.sha256)
        what = _listed(description_changes(before, current)) if before is not None else \
            f"its digest {locked.sha256[:12]}... is now {digest[:12]}..."
        if unpinned and repin:
            report.notes.append(f"note: robot {robot} changed since {stack_path.with_suffix('.lock').name} was written "
                                f"({what}), accepted for {', '.join(unpinned)} by `runtime lock --repin`")
        elif unpinned:
            report.problems.append(Problem(
                Where(node=WORLD, field=("world", "robot"), label=WORLD),
                f"robot {robot} changed since {stack_path.with_suffix('.lock').name} was written, and "
                f"{', '.join(unpinned)} records no digest of its own, so the lock is its only pin: {what}: restore the "
                f"description, or accept it with {relock}"))
        elif not bound:
            report.notes.append(f"note: robot {robot} differs from the one {stack_path.with_suffix('.lock').name} recorded "
                                f"(no agent is bound to it): {what}; `runtime lock` records it")
    source = str(model.source or "")
    report.robots[robot] = LockedRobot(sha256=digest, file=source if len(source) <= FILE_SHOWN_MAX else "",
                                       accepted=sorted(set(accepted)))
    return report
